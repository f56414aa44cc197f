"""train/training_curve.py: block rates from a training log, by hand; the figure; bad input."""
import pytest

from gne_racing_env.study.stats import wilson_interval
from train.training_curve import FIGURE, curve, main, markdown, read_monitor


def _monitor(path, outcomes):
    rows = ['#{"t_start": 0, "env_id": "None"}', "r,l,t,win,crash,opponent"]
    rows += [f"{ret},12,{i}.5,{win},{crash},blind" for i, (ret, win, crash) in enumerate(outcomes)]
    path.write_text("\n".join(rows) + "\n")


def test_blocks_by_hand(tmp_path):
    # 7 races: blocks of 4 and 3 (np.array_split); 2 wins + 1 contact, then 0 wins + 3 contacts
    outcomes = [(1.0, True, False), (0.5, True, False), (-0.5, False, True), (0.0, False, False),
                (-10.0, False, True), (-11.0, False, True), (-12.0, False, True)]
    _monitor(tmp_path / "monitor.csv", outcomes)
    races = read_monitor(tmp_path / "monitor.csv")
    assert [r["win"] for r in races] == [o[1] for o in outcomes] and races[0]["opponent"] == "blind"
    first, second = curve(races, 2)
    assert (first["first"], first["last"], first["races"], second["first"], second["last"]) == (1, 4, 4, 5, 7)
    assert first["win_rate"] == 0.5 and first["crash_rate"] == 0.25 and first["mean_return"] == pytest.approx(0.25)
    assert second["win_rate"] == 0.0 and second["crash_rate"] == 1.0 and second["mean_return"] == pytest.approx(-11.0)
    assert first["win_ci"] == wilson_interval(2, 4) and second["crash_ci"] == wilson_interval(3, 3)
    assert "| 1-4 | +0.250 | 50.0% [" in markdown([first, second])
    assert main([str(tmp_path), "--blocks", "2"]) == 0
    assert (tmp_path / FIGURE).read_bytes()[:4] == b"\x89PNG"


def test_bad_input(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no training log at" in capsys.readouterr().err
    (tmp_path / "monitor.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not an alpha training log"):
        read_monitor(tmp_path / "monitor.csv")
    _monitor(tmp_path / "monitor.csv", [(0.0, False, False)] * 3)
    with pytest.raises(ValueError, match="3 races cannot make 4 blocks"):
        curve(read_monitor(tmp_path / "monitor.csv"), 4)
    with pytest.raises(ValueError, match="blocks"):
        curve(read_monitor(tmp_path / "monitor.csv"), 0)
