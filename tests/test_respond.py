"""The alpha response map: every cell from the same starts, rates, best response, headroom, CLI."""
import json
from dataclasses import replace

import numpy as np
import pytest

from gne_racing_env.cli import main
from gne_racing_env.study.respond import (RespondConfig, cell_name, markdown_table, run_respond, sample_starts,
                                         summarize)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    config = RespondConfig(scenario="corner", starts=3, seed=4, steps=4, ego_alphas=(0.05, 1.0),
                           opponent_alphas=(1.0, 20.0))
    out = tmp_path_factory.mktemp("respond")
    return config, run_respond(config, out, progress=False), out


def test_every_cell_races_the_same_starts(small):
    config, results, out = small
    starts = sample_starts(config)
    assert results["starts"] == 3 and results["complete"]
    for record, start in zip(results["records"], starts):
        np.testing.assert_allclose(record["start"]["car_0"], start["car_0"])
        assert set(record["cells"]) == {cell_name(a, b) for a in (0.05, 1.0) for b in (1.0, 20.0)}
        gaps = {c["initial_gap"] for c in record["cells"].values()}
        assert len(gaps) == 1  # one start per record, whatever the cell
    assert json.loads((out / "results.json").read_text())["cells"].keys() == results["cells"].keys()
    assert (out / "response_map.png").stat().st_size > 10_000 and "| ego alpha" in (out / "table.md").read_text()


def test_rates_best_response_and_headroom_from_the_records(small):
    config, results, _ = small
    for name, cell in results["cells"].items():
        rows = [r["cells"][name] for r in results["records"]]
        assert cell["wins"] == sum(r["win"] for r in rows) and cell["races"] == 3
    # a synthetic map with known answers: the ego wins only with alpha 0.05 against 20, never crashes
    records = [{"cells": {cell_name(a, b): {"win": a == 0.05 and b == 20.0, "crash": False, "offtrack": False,
                                            "final_gap": 1.0 if (a == 0.05 and b == 20.0) else -1.0}
                          for a in (0.05, 1.0) for b in (1.0, 20.0)}} for _ in range(4)]
    synthetic = summarize(config, records)
    assert {r["opponent_alpha"]: r["ego_alpha"] for r in synthetic["best_response"]} == {1.0: 1.0, 20.0: 0.05}
    h = synthetic["headroom"]
    # oracle: wins 1 of 2 opponent types every start; best fixed (0.05) also wins 1 of 2: no headroom
    assert h["oracle_win_rate"] == pytest.approx(0.5) and h["best_fixed_win_rate"] == pytest.approx(0.5)
    assert h["headroom"] == pytest.approx(0.0) and h["best_fixed_alpha"] == 0.05


def test_a_crash_prone_alpha_is_not_a_best_response(small):
    config, _, _ = small
    records = [{"cells": {cell_name(a, b): {"win": a == 0.05, "crash": a == 0.05, "offtrack": False, "final_gap": 0.0}
                          for a in (0.05, 1.0) for b in (1.0, 20.0)}} for _ in range(3)]
    synthetic = summarize(config, records)
    assert all(r["ego_alpha"] == 1.0 for r in synthetic["best_response"])
    assert synthetic["headroom"]["best_fixed_alpha"] == 1.0 and synthetic["headroom"]["headroom"] == 0.0


def test_the_priced_headroom_answers_each_opponent_by_its_score(small):
    config, _, _ = small
    # two kinds of start, A (starts 0, 1) and B (2, 3). Against opponent 1 the aggressive ego
    # (0.05) wins A and collides in B, the normalized one wins A cleanly; against 20, 0.05 wins
    # both, 1.0 only A. Price 1: scores 0 / 0.5 against 1, 1 / 0.5 against 20 -> the oracle answers
    # 1 with 1.0 and 20 with 0.05 (0.75 per race); the best fixed alpha is 0.05 (0.5, tied with
    # 1.0: the first wins the tie): headroom 0.25.
    def cell(a, b, k):
        kind_a = k < 2
        if b == 20.0:
            return {"win": a == 0.05 or kind_a, "crash": False, "offtrack": False, "final_gap": 1.0}
        return {"win": kind_a, "crash": a == 0.05 and not kind_a, "offtrack": False, "final_gap": 0.0}
    records = [{"cells": {cell_name(a, b): cell(a, b, k) for a in (0.05, 1.0) for b in (1.0, 20.0)}} for k in range(4)]
    results = summarize(config, records)
    priced = {p["price"]: p for p in results["priced_headroom"]}
    one = priced[1.0]
    assert {r["opponent_alpha"]: r["ego_alpha"] for r in one["answers"]} == {1.0: 1.0, 20.0: 0.05}
    assert one["oracle_score"] == pytest.approx(0.75) and one["oracle_contact_rate"] == 0.0
    assert one["best_fixed_alpha"] == 0.05 and one["best_fixed_score"] == pytest.approx(0.5)
    assert one["best_fixed_contact_rate"] == pytest.approx(0.25)
    assert one["headroom"] == pytest.approx(0.25)
    lo, hi = one["headroom_ci95"]
    assert lo < 0.25 < hi
    # each half of the starts (even, odd) holds one start of each kind, so it chooses as the whole
    # map does and the held-out headroom is the same
    assert one["headroom_cv"] == pytest.approx(0.25)
    zero = priced[0.0]  # contact ignored: 0.05 wins at least as often against every opponent
    assert [r["ego_alpha"] for r in zero["answers"]] == [0.05, 0.05] and zero["headroom"] == pytest.approx(0.0)
    assert "Contact priced at 1 win(s)" in markdown_table(results)


@pytest.mark.parametrize("argv, text", [
    (["respond", "--scenario", "nowhere"], "invalid choice"),
    (["respond", "--alphas", "0.5", "2"], "must contain 1"),
    (["respond", "--starts", "0"], "must be a positive integer"),
])
def test_cli_bad_input_is_one_line(argv, text, capsys, tmp_path):
    try:
        code = main(argv + ["--out", str(tmp_path)])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert text in capsys.readouterr().err


def test_resume_keeps_the_finished_starts_and_races_the_rest(tmp_path):
    config = RespondConfig(scenario="corner", starts=2, seed=4, steps=3, ego_alphas=(0.05, 1.0), opponent_alphas=(1.0,))
    run_respond(config, tmp_path, progress=False)
    saved = json.loads((tmp_path / "results.json").read_text())
    saved["records"][0]["marker"] = "kept"  # a finished start is not raced again
    (tmp_path / "results.json").write_text(json.dumps(saved))
    more = replace(config, starts=3)
    results = run_respond(more, tmp_path, progress=False, resume=True)
    assert results["starts"] == 3 and results["complete"] and [r["index"] for r in results["records"]] == [0, 1, 2]
    assert results["records"][0]["marker"] == "kept"
    fresh = run_respond(more, tmp_path / "fresh", progress=False)
    assert [r["cells"] for r in fresh["records"]] == [r["cells"] for r in results["records"]]


def test_resume_refuses_another_map(tmp_path):
    config = RespondConfig(scenario="corner", starts=1, seed=4, steps=2, ego_alphas=(1.0,), opponent_alphas=(1.0,))
    run_respond(config, tmp_path, progress=False)
    with pytest.raises(ValueError, match="another seed"):
        run_respond(replace(config, seed=5), tmp_path, progress=False, resume=True)
    with pytest.raises(ValueError, match="another collision"):
        run_respond(replace(config, collision="linearized"), tmp_path, progress=False, resume=True)
    with pytest.raises(ValueError, match="cannot resume"):
        run_respond(config, tmp_path / "empty", progress=False, resume=True)
    saved = json.loads((tmp_path / "results.json").read_text())
    del saved["config"]["collision"]       # a map from before the option: made with the exact rows
    (tmp_path / "results.json").write_text(json.dumps(saved))
    assert run_respond(config, tmp_path, progress=False, resume=True)["complete"]
    with pytest.raises(ValueError, match="collision"):
        RespondConfig(collision="convex")
