"""The paired Monte Carlo study: schema, pairing, worker-count invariance, CLI errors."""
import json

import numpy as np
import pytest

from gne_racing_env.cli import main
from gne_racing_env.racing.track import make_track
from gne_racing_env.study.montecarlo import STRATEGIES, StudyConfig, run_study, sample_starts

CONFIG = StudyConfig(runs=3, seed=7, steps=4)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    one = run_study(CONFIG, tmp_path_factory.mktemp("w1"), workers=1, progress=False)
    out = tmp_path_factory.mktemp("w2")
    two = run_study(CONFIG, out, workers=2, progress=False)
    return one, two, out


def test_schema_and_files(study):
    _, results, out = study
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["runs"] == 3 and on_disk["seed"] == 7 and on_disk["track"] == "L" and on_disk["complete"]
    assert (out / "starts.png").stat().st_size > 10_000
    for strategy, alpha in zip(STRATEGIES, (1.0, 0.05)):
        r = on_disk["strategies"][strategy]
        assert r["alpha"] == alpha
        lo, hi = r["win_ci95"]
        assert 0.0 <= lo <= r["win_rate"] <= hi <= 1.0
        wins = sum(race[strategy]["win"] for race in on_disk["races"])
        assert r["win_rate"] == pytest.approx(wins / 3)
        for key in ("crash_rate", "offtrack_rate", "mean_final_gap", "solver_failure_rate"):
            assert np.isfinite(r[key])
    paired = on_disk["paired"]
    assert paired["both_win"] + paired["only_non_normalized"] + paired["only_normalized"] + paired["neither"] == 3
    assert 0.0 <= paired["p_value"] <= 1.0


def test_pairing_uses_the_same_start(study):
    _, results, _ = study
    track = make_track("L")
    for race, start in zip(results["races"], sample_starts(CONFIG)):
        assert np.allclose(race["start"]["car_0"], start["car_0"])
        gap0 = track.signed_gap(start["car_0"][2], start["car_1"][2])
        for strategy in STRATEGIES:  # both strategies start from exactly this gap
            assert race[strategy]["initial_gap"] == pytest.approx(gap0, abs=1e-9)
        assert -1.75 - 1e-9 <= gap0 <= -1.5 + 1e-9


def test_worker_count_does_not_change_results(study):
    one, two, _ = study
    assert one["races"] == two["races"]
    assert one["strategies"] == two["strategies"]


@pytest.mark.parametrize("argv, text", [
    (["montecarlo", "--runs", "0"], "runs must be a positive integer"),
    (["montecarlo", "--track", "nurburgring"], "unknown track"),
    (["montecarlo", "--ego-alpha", "-1"], "ego-alpha must be a positive number"),
])
def test_cli_bad_input_is_one_line(argv, text, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert text in err.lower() and "\n" not in err and "Traceback" not in err


def test_ray_backend_gives_the_local_results_and_exits_cleanly(study, tmp_path):
    """In a subprocess, as a user runs it: at exit pymunk's spaces were freed during interpreter
    finalization (1,431 cffi "def_extern() was not called" lines, then SIGSEGV, exit 139)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("ray")
    root = Path(__file__).parents[1]
    code = "import sys; from gne_racing_env.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run([sys.executable, "-c", code, "montecarlo", "--backend", "ray", "--runs", "2", "--seed", "7",
                           "--steps", "4", "--workers", "2", "--out", str(tmp_path)], capture_output=True, text=True,
                          cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.replace("\r", "\n").splitlines() if line.strip()]
    assert lines and all(line.startswith("races:") for line in lines), lines[:5]  # the progress bar only
    local, _, _ = study
    assert json.loads((tmp_path / "results.json").read_text())["races"] == local["races"][:2]
