"""The gne-race command line: output paths checked before any work, option messages, --help."""
import pytest

from gne_racing_env.cli import build_parser, main


@pytest.mark.parametrize("argv, message", [
    (["montecarlo", "--out", "/proc/x"], "--out /proc/x: cannot create the directory (No such file or directory)"),
    (["sweep", "--out", "/proc/x"], "--out /proc/x: cannot create the directory (No such file or directory)"),
    (["evaluate", "--out", "/proc/x"], "--out /proc/x: cannot create the directory (No such file or directory)"),
    (["race", "--gif", "/proc/x/race.gif"], "--gif /proc/x/race.gif: cannot create its directory (No such file or "
                                            "directory)"),
    (["demo", "--gif", "/proc/x/race.gif"], "--gif /proc/x/race.gif: cannot create its directory (No such file or "
                                            "directory)"),
    (["examples", "--json", "/proc/x/o.json"], "--json /proc/x/o.json: cannot create its directory (No such file or "
                                               "directory)"),
])
def test_a_bad_output_path_fails_first_in_one_line(argv, message, capsys, monkeypatch):
    import gne_racing_env.commands.examples as examples
    import gne_racing_env.commands.montecarlo as montecarlo
    import gne_racing_env.commands.race as race
    import gne_racing_env.commands.sweep as sweep

    def no_work(*args, **kwargs):
        raise AssertionError("the work started before the output path was checked")

    for module, name in ((montecarlo, "run_study"), (sweep, "alpha_sweep"), (race, "run_race"),
                         (examples, "example_records")):
        monkeypatch.setattr(module, name, no_work)
    assert main(argv) == 2
    out = capsys.readouterr()
    assert out.err == f"gne-race {argv[0]}: error: {message}\n" and out.out == ""


def test_an_out_that_is_a_file_fails_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "results"
    blocker.write_text("")
    assert main(["montecarlo", "--runs", "1", "--out", str(blocker)]) == 2
    assert capsys.readouterr().err == (f"gne-race montecarlo: error: --out {blocker}: a file is in the way "
                                       "(it must be a directory)\n")
    assert main(["examples", "--json", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"gne-race examples: error: --json {tmp_path}: is a directory (it must be a file)\n"


@pytest.mark.parametrize("argv, message", [
    (["race", "--ego-alpha", "abc"], "argument --ego-alpha: must be a positive number, got 'abc'"),
    (["race", "--opponent-alpha", "-2"], "argument --opponent-alpha: must be a positive number, got '-2'"),
    (["race", "--seed", "-1"], "argument --seed: must be a non-negative integer, got '-1'"),
    (["race", "--steps", "0"], "argument --steps: must be a positive integer, got '0'"),
    (["montecarlo", "--workers", "0"], "argument --workers: must be a positive integer, got '0'"),
])
def test_option_errors_name_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == f"gne-race {argv[0]}: error: {message}"


def test_help_shows_every_default_and_no_markup():
    parser = build_parser()
    top = parser.format_help()
    assert "``" not in top and top.count("gne-race") >= 2
    subparsers = parser._subparsers._group_actions[0].choices
    for name, sub in subparsers.items():
        text = sub.format_help()
        for action in sub._actions:
            if action.option_strings and action.dest != "help" and not action.required:
                assert f"(default: {action.default})" in " ".join(text.split()), (name, action.dest)


def test_a_curve_race_starts_before_the_turn():
    import numpy as np

    from gne_racing_env.racing import make_track
    from gne_racing_env.racing.scenarios import open_track_start_range, sample_paper_mc

    curve = make_track("curve")  # 3 m straight, then the turn
    assert open_track_start_range(curve) == (1.75, 3.0) and open_track_start_range(make_track("L")) is None
    for seed in range(20):
        start = sample_paper_mc(curve, np.random.default_rng(seed), open_track_start_range(curve))
        assert 1.75 <= start["car_1"][2] <= 3.0 and 0.0 <= start["car_0"][2] < start["car_1"][2]


def test_race_prints_the_alpha_each_agent_played():
    from types import SimpleNamespace

    from gne_racing_env.commands.race import _played

    meta = SimpleNamespace(alphas=[0.02, 0.08, 0.04])
    assert _played(("meta", 0.05), meta) == "meta alpha 0.02-0.08 (geometric mean 0.04, picked by the policy)"
    assert _played(("gne", 0.05), object()) == "gne alpha=0.05"
    assert _played(("rl", 0.05), object()) == "rl" and _played(("blind", 1.0), object()) == "blind"


def test_race_meta_model_must_exist(capsys):
    assert main(["race", "--ego-agent", "meta", "--model", "/nonexistent.zip", "--no-gif", "--steps", "1"]) == 2
    assert capsys.readouterr().err == "gne-race race: error: no trained alpha policy at /nonexistent.zip\n"
