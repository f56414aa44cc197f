"""``gne-race sweep`` and the alpha grid: files written, numbers consistent, bad input."""
import json

import numpy as np
import pytest

from gne_racing_env.cli import main
from gne_racing_env.study.sweep import PAPER_STARTS, alpha_grid, alpha_sweep, paper_start
from gne_racing_env.racing.track import make_track


def test_alpha_grid_is_log_spaced_and_contains_one():
    grid = alpha_grid(5, 0.01, 100)
    np.testing.assert_allclose(grid, [0.01, 0.1, 1.0, 10.0, 100.0])
    grid = alpha_grid(4, 0.01, 100)
    assert grid.size == 5 and np.isclose(grid, 1.0).sum() == 1 and np.all(np.diff(grid) > 0)
    for bad in ((1, 0.1, 10), (5, 1.0, 10), (5, 0.1, 1.0), (5, -1, 10), (5, 0.1, np.inf)):
        with pytest.raises(ValueError):
            alpha_grid(*bad)


def test_sweep_command_writes_figures_and_json(tmp_path, capsys):
    out = tmp_path / "straight"
    assert main(["sweep", "--track", "straight", "--out", str(out), "--n-alpha", "5"]) == 0
    for name in ("trajectories.png", "profiles.png", "costs.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((out / "sweep.json").read_text())
    assert data["alphas"] == pytest.approx([0.01, 0.1, 1.0, 10.0, 100.0])
    assert data["normalized_index"] == 2 and data["jumps"] == []
    points = data["points"]
    assert all(p["converged"] and p["certified"] for p in points)
    j0 = [p["costs"]["car_0"] for p in points]
    assert np.all(np.diff(j0) <= 1e-7)
    start = paper_start(make_track("straight"))
    for p in points:
        x0 = np.array(p["states"]["car_0"])
        assert x0.shape == (11, 6) and np.array(p["inputs"]["car_1"]).shape == (10, 2)
        np.testing.assert_allclose(x0[0], start["car_0"])
    table = capsys.readouterr().out
    assert "| 1 | solved | yes |" in table and "5/5 solved, 5 certified" in table


def test_sweep_rejects_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--track", "moon", "--out", str(tmp_path)])
    assert main(["sweep", "--track", "straight", "--out", str(tmp_path), "--alpha-min", "2"]) == 2
    assert "alpha_min" in capsys.readouterr().err
    with pytest.raises(ValueError):
        alpha_sweep("straight", alphas=[0.5, 2.0])  # no alpha = 1
    with pytest.raises(ValueError):
        alpha_sweep("straight", alphas=[2.0, 1.0])
    with pytest.raises(KeyError):
        paper_start(make_track("L"))
    assert set(PAPER_STARTS) == {"straight", "curve"}
