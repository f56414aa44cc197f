"""gne-race evaluate: held-out cases, the summary arithmetic, the hindsight oracles, paired tests, the CLI."""
import json
import math
from dataclasses import replace
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from agents.adaptive import load_best_response, load_response_scores
from gne_racing_env.cli import main
from gne_racing_env.study.evaluate import (EvalConfig, best_alpha, fixed_name, markdown_table, paired_test,
                                           run_evaluation, sample_cases, summarize)
from gne_racing_env.study.stats import wilson_interval


class _Spaces(gymnasium.Env):
    """Only the spaces of AlphaSelect-v0, to save an untrained policy quickly."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (16,), np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("model") / "untrained.zip"
    PPO("MlpPolicy", _Spaces(), seed=0, device="cpu", policy_kwargs=dict(net_arch=[8])).save(path)
    return path


def test_cases_are_stratified_and_seeded(model_path):
    config = EvalConfig(model=str(model_path), episodes=7, seed=3, population="blind,yielding,aggressive")
    cases = sample_cases(config)
    assert [c.opponent.kind for c in cases] == ["blind", "yielding", "aggressive"] * 2 + ["blind"]
    again = sample_cases(config)
    for a, b in zip(cases, again):
        assert a.opponent == b.opponent
        np.testing.assert_array_equal(a.start["car_0"], b.start["car_0"])
    other = sample_cases(EvalConfig(model=str(model_path), episodes=7, seed=4, population="blind,yielding,aggressive"))
    assert other[0].start["car_1"][2] != cases[0].start["car_1"][2]
    corner = sample_cases(EvalConfig(model=str(model_path), episodes=7, seed=3, population="blind,yielding,aggressive",
                                     scenario="corner"))
    for case in corner:  # side by side at equal speeds (the paper's start has the ego faster)
        assert case.start["car_0"][0] == case.start["car_1"][0]
        assert abs(case.start["car_0"][2] - case.start["car_1"][2]) < 0.2


def test_config_rejects_bad_input(model_path):
    for kwargs in ({"episodes": 0}, {"alphas": (1.0, -2.0)}, {"alphas": ()}, {"alphas": (1.0, 1.0)},
                   {"population": "robots"}, {"track": "moon"}, {"k": 1.5}, {"strategies": ("meta", "robots")},
                   {"strategies": ("adaptive", "adaptive")}, {"scenario": "moon"}):
        with pytest.raises(ValueError):
            EvalConfig(model=str(model_path), **kwargs)
    with pytest.raises(ValueError, match="no trained alpha policy"):
        EvalConfig(model="/nonexistent.zip")
    assert EvalConfig(model="/nonexistent.zip", strategies=("adaptive",)).raced[0] == "adaptive"  # no model needed


def _race(win, crash=False, gap=0.0):
    return {"win": win, "crash": crash, "offtrack": False, "final_gap": gap}


def test_summary_rates_oracle_and_pairing(model_path):
    config = EvalConfig(model=str(model_path), strategies=("meta",), alphas=(0.1, 10.0))
    # blind: alpha 0.1 wins 2/2, alpha 10 wins 0/2; yielding: 0.1 wins 0/2, 10 wins 1/2; meta wins 3 of 4
    rows = [("blind", _race(True, gap=1.0), _race(True, gap=0.5), _race(False, True, -1.0)),
            ("blind", _race(True, gap=2.0), _race(True, gap=0.4), _race(False, gap=-0.2)),
            ("yielding", _race(False, gap=-1.0), _race(False, True, -2.0), _race(True, gap=0.3)),
            ("yielding", _race(True, gap=3.0), _race(False, gap=-0.1), _race(False, gap=-0.3))]
    records = [{"index": i, "opponent": {"kind": kind}, "meta": {**meta, "alphas": [1.0, 4.0]}, "alpha=0.1": low,
                "alpha=10": high} for i, (kind, meta, low, high) in enumerate(rows)]
    res = summarize(config, records)
    assert res["opponent_types"] == ["yielding", "blind"]  # population order
    assert res["best_fixed_alpha"] == {"blind": 0.1, "yielding": 10.0}
    s = res["strategies"]
    assert s["meta"]["overall"]["wins"] == 3 and s["meta"]["overall"]["win_ci95"] == list(wilson_interval(3, 4))
    assert s["meta"]["overall"]["mean_final_gap"] == pytest.approx(1.25)
    assert s["alpha=0.1"]["overall"]["crash_rate"] == 0.25
    assert s["alpha=10"]["by_opponent"]["blind"]["crashes"] == 1
    assert s["best_fixed"]["overall"]["wins"] == 3  # 2 blind with 0.1, 1 yielding with 10
    assert s["best_fixed"]["by_opponent"]["yielding"]["mean_final_gap"] == pytest.approx(0.0)
    p = res["paired_vs_meta"]["alpha=10"]
    assert (p["both_win"], p["only_strategy"], p["only_reference"], p["neither"]) == (0, 1, 3, 0)
    # the best single alpha in hindsight: 0.1 wins 2 of 4, 10 wins 1
    assert res["best_single_alpha"] == 0.1 and "alpha=0.1" not in res["paired_vs_best_single_alpha"]
    p = res["paired_vs_best_single_alpha"]["meta"]
    assert (p["both_win"], p["only_strategy"], p["only_reference"], p["neither"], p["p_value"]) == (2, 1, 0, 1, 1.0)
    # paired differences per case: 0, 0, +1, 0 -> mean 0.25, standard deviation 0.5
    assert p["win_difference"] == 0.25
    assert p["win_difference_ci95"] == pytest.approx([0.25 - 1.96 * 0.5 / 2, 0.25 + 1.96 * 0.5 / 2])
    assert res["geometric_mean_alpha"]["meta"]["blind"] == pytest.approx(2.0)
    table = markdown_table(res)
    assert "| meta | 75.0% |" in table and "| best_fixed | 75.0% |" in table and "McNemar p vs alpha=0.1" in table
    assert "| +25.0 [-24.0, +74.0] | 1 |" in table  # meta's wins minus alpha=0.1's, then McNemar p


def test_cli_end_to_end_and_workers_agree(model_path, tmp_path):
    args = ["evaluate", "--strategies", "meta", "--model", str(model_path), "--episodes", "2", "--alphas", "1",
            "--steps", "3", "--population", "blind,switching"]
    assert main(args + ["--workers", "1", "--out", str(tmp_path / "one")]) == 0
    assert main(args + ["--workers", "2", "--out", str(tmp_path / "two")]) == 0
    one = json.loads((tmp_path / "one" / "results.json").read_text())
    two = json.loads((tmp_path / "two" / "results.json").read_text())
    assert one["records"] == two["records"]
    assert [r["opponent"]["kind"] for r in one["records"]] == ["blind", "switching"]
    for r in one["records"]:
        assert r["meta"]["steps"] == len(r["meta"]["alphas"]) <= 3
        assert r["best_fixed"] == r["alpha=1"]
    wins = sum(r["meta"]["win"] for r in one["records"])
    assert one["strategies"]["meta"]["overall"]["wins"] == wins
    for figure in ("win_rate_by_opponent.png", "alpha_over_time.png"):
        assert (tmp_path / "one" / figure).read_bytes()[:4] == b"\x89PNG"
    assert "| meta |" in (tmp_path / "one" / "table.md").read_text()
    with pytest.raises(SystemExit) as bad_workers:  # argparse: "argument --workers: must be a positive integer"
        main(["evaluate", "--model", str(model_path), "--workers", "0", "--out", str(tmp_path)])
    assert bad_workers.value.code == 2


def test_priced_scores_by_hand(model_path):
    config = EvalConfig(model=str(model_path), strategies=("meta",), alphas=(0.1, 10.0), price=2.0)
    # blind: 0.1 scores +1, -1 (2 wins, 1 crash: mean 0), 10 scores 0, 0; yielding: 0.1 scores -2, +1
    # (mean -0.5), 10 scores +1, 0 (mean +0.5); meta +1, 0, +1, -2
    rows = [("blind", _race(True), _race(True), _race(False)),
            ("blind", _race(False), _race(True, True), _race(False)),
            ("yielding", _race(True), _race(False, True), _race(True)),
            ("yielding", _race(False, True), _race(True), _race(False))]
    records = [{"index": i, "opponent": {"kind": kind}, "meta": {**meta, "alphas": [1.0]}, "alpha=0.1": low,
                "alpha=10": high} for i, (kind, meta, low, high) in enumerate(rows)]
    priced = summarize(config, records)["priced"]
    assert priced["price"] == 2.0 and priced["best_fixed_alpha"] == {"yielding": 10.0, "blind": 0.1}
    assert priced["best_single_alpha"] == 10.0  # +0.25 against 0.1's -0.25
    scores = priced["scores"]
    assert scores["alpha=0.1"]["score"] == pytest.approx(-0.25) and scores["meta"]["score"] == pytest.approx(0.0)
    assert scores["best_priced"]["score"] == pytest.approx(0.25)  # +1, -1 with 0.1, +1, 0 with 10
    assert scores["meta"]["minus_best_single"] == pytest.approx(-0.25)
    assert scores["alpha=10"]["minus_best_single_ci95"] == [0.0, 0.0]
    assert records[2]["best_priced"] is records[2]["alpha=10"]
    assert "Score per race, win - 2 x contact" in markdown_table(summarize(config, records))


def test_best_response_config(model_path):
    answers = Path(__file__).parent.parent / "docs" / "respond_paper_mc_200" / "results.json"
    config = EvalConfig(model="/nonexistent.zip", strategies=("adaptive",), best_response=answers, price=1.0)
    assert config.answers() == load_best_response(answers, price=1.0) and config.best_response == str(answers)
    assert EvalConfig(model="/nonexistent.zip", strategies=("adaptive",)).answers() is None
    bayes = EvalConfig(model="/nonexistent.zip", strategies=("adaptive",), best_response=answers, price=1.0, bayes=True)
    np.testing.assert_array_equal(bayes.answers().scores, load_response_scores(answers, 1.0).scores)
    for kwargs, match in (({"best_response": answers}, "adaptive strategy"),
                          ({"strategies": ("adaptive",), "bayes": True}, "give best_response"),
                          ({"strategies": ("adaptive",), "best_response": answers, "price": 0.5}, "price 0.5"),
                          ({"strategies": ("adaptive",), "price": -1.0}, "contact price"),
                          ({"strategies": ("adaptive",), "price": math.nan}, "contact price")):
        with pytest.raises(ValueError, match=match):
            EvalConfig(model="/nonexistent.zip", **{"strategies": (), **kwargs})


def test_oracle_breaks_win_ties_by_mean_gap(model_path):
    config = EvalConfig(model=str(model_path), strategies=("meta",), alphas=(0.1, 10.0))
    records = [{"index": i, "opponent": {"kind": "blind"}, "meta": {**_race(False, gap=-1.0), "alphas": [1.0]},
                "alpha=0.1": _race(False, gap=-0.9 + 0.1 * i), "alpha=10": _race(False, gap=-0.5)} for i in range(2)]
    res = summarize(config, records)
    assert res["best_fixed_alpha"] == {"blind": 10.0}
    assert res["strategies"]["best_fixed"]["overall"]["mean_final_gap"] == pytest.approx(-0.5)


@pytest.fixture(scope="module", params=["corner", "paper_mc"])
def tiny(request, tmp_path_factory):
    """A tiny real evaluation without a policy: adaptive and two fixed alphas, 3 cases of 3 steps."""
    config = EvalConfig(model="/nonexistent.zip", episodes=3, seed=5, population="normalized,switching,blind",
                        strategies=("adaptive",), alphas=(0.05, 1.0), scenario=request.param, steps=3)
    out = tmp_path_factory.mktemp(f"evaluate_{request.param}")
    return config, run_evaluation(config, out, progress=False), out


def test_tiny_evaluation_schema_and_files(tiny):
    config, results, out = tiny
    assert json.loads((out / "results.json").read_text())["strategies"] == results["strategies"]
    assert results["complete"] and results["races"] == 3 and results["config"]["scenario"] == config.scenario
    names = ["adaptive", "alpha=0.05", "alpha=1", "best_fixed"]
    assert list(results["strategies"]) == names
    for name in names:
        assert results["strategies"][name]["overall"]["races"] == 3
        assert set(results["strategies"][name]["by_opponent"]) == {"normalized", "switching", "blind"}
    for r in results["records"]:
        for name in names:
            assert {"win", "crash", "offtrack", "final_gap", "initial_gap", "steps"} <= set(r[name])
        assert len(r["adaptive"]["alphas"]) == len(r["adaptive"]["alpha_hat"]) == r["adaptive"]["steps"] == 3
        assert "alphas" not in r["alpha=1"]
    assert "paired_vs_meta" not in results and set(results["geometric_mean_alpha"]) == {"adaptive"}
    for figure in ("win_rate_by_opponent.png", "alpha_over_time.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"
    assert "| adaptive |" in (out / "table.md").read_text()


def test_tiny_evaluation_races_every_strategy_from_the_same_start(tiny):
    config, results, _ = tiny
    for record, case in zip(results["records"], sample_cases(config)):
        for car, state in case.start.items():
            np.testing.assert_allclose(record["start"][car], state)
        assert record["opponent"]["kind"] == case.opponent.kind
        assert len({record[name]["initial_gap"] for name in config.raced}) == 1


def test_tiny_evaluation_mcnemar_matches_the_wins(tiny):
    config, results, _ = tiny
    records = results["records"]
    single = fixed_name(results["best_single_alpha"])
    assert results["best_single_alpha"] == best_alpha(config.alphas, records)
    assert set(results["paired_vs_best_single_alpha"]) == {"adaptive", "alpha=0.05", "alpha=1", "best_fixed"} - {single}
    for name, p in results["paired_vs_best_single_alpha"].items():
        assert 0.0 <= p["p_value"] <= 1.0
        assert p["both_win"] + p["only_strategy"] == results["strategies"][name]["overall"]["wins"]
        assert p["both_win"] + p["only_reference"] == results["strategies"][single]["overall"]["wins"]
        assert p["both_win"] + p["only_strategy"] + p["only_reference"] + p["neither"] == 3
    itself = paired_test(records, "adaptive", "adaptive")
    assert itself["p_value"] == 1.0 and itself["only_strategy"] == itself["only_reference"] == 0


def test_reuse_copies_the_same_races_and_races_the_rest(tiny, tmp_path):
    config, results, out = tiny
    # one more fixed alpha and one more case: alpha=0.05, alpha=1 and adaptive of cases 0-2 are copied
    more = EvalConfig(model="/nonexistent.zip", episodes=4, seed=5, population="normalized,switching,blind",
                      strategies=("adaptive",), alphas=(0.05, 1.0, 5.0), scenario=config.scenario, steps=3,
                      reuse=str(out / "results.json"))
    assert more.reused_names() == ("adaptive", "alpha=0.05", "alpha=1")
    reran = run_evaluation(more, tmp_path, progress=False)
    assert reran["config"]["reuse"] == str(out / "results.json")
    fresh = run_evaluation(replace(more, reuse=None), tmp_path / "fresh", progress=False)
    # races are deterministic: the copies equal what racing again gives, the new case is raced
    assert json.dumps(reran["records"]) == json.dumps(fresh["records"])
    assert len(reran["records"]) == 4 and "alpha=5" in reran["records"][0]


def test_reuse_refuses_other_cases(tiny, tmp_path):
    config, _, out = tiny
    kwargs = dict(model="/nonexistent.zip", episodes=3, population="normalized,switching,blind", alphas=(0.05,),
                  scenario=config.scenario, steps=3, strategies=(), reuse=str(out / "results.json"))
    with pytest.raises(ValueError, match="has seed = 5, not 6"):
        EvalConfig(seed=6, **kwargs)
    with pytest.raises(ValueError, match="has collision = 'exact', not 'linearized'"):
        EvalConfig(seed=5, collision="linearized", **kwargs)
    adaptive = {**kwargs, "strategies": ("adaptive",)}
    assert EvalConfig(seed=5, **adaptive).reused_names() == ("adaptive", "alpha=0.05")
    # another adaptive option (here the contact price) races adaptive again; the fixed alphas are still copied
    assert EvalConfig(seed=5, price=1.0, **adaptive).reused_names() == ("alpha=0.05",)
    answers = tmp_path / "map.json"
    with pytest.raises(ValueError, match="cannot read"):
        EvalConfig(seed=5, **{**kwargs, "reuse": str(answers)})
    answers.write_text("{}")
    with pytest.raises(ValueError, match="is not a gne-race evaluate results.json"):
        EvalConfig(seed=5, **{**kwargs, "reuse": str(answers)})
    # a case whose start differs is an error, not a silent copy
    tampered = json.loads((out / "results.json").read_text())
    tampered["records"][1]["start"]["car_0"][0] += 0.1
    (tmp_path / "tampered.json").write_text(json.dumps(tampered))
    with pytest.raises(ValueError, match="case 1 of .* has another opponent or start"):
        run_evaluation(EvalConfig(seed=5, **{**kwargs, "reuse": str(tmp_path / "tampered.json")}), tmp_path / "t",
                       progress=False)


def test_cli_needs_no_model_without_meta(tmp_path):
    assert main(["evaluate", "--strategies", "", "--model", "/nonexistent.zip", "--episodes", "1", "--alphas", "1",
                 "--steps", "2", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results["strategies"]) == ["alpha=1", "best_fixed"]
    assert not (tmp_path / "alpha_over_time.png").exists()


@pytest.mark.parametrize("argv, text", [
    (["--strategies", "meta,robots"], "unknown strategy 'robots'; use meta and/or adaptive"),
    (["--strategies", "meta", "--model", "/nonexistent.zip"], "no trained alpha policy at /nonexistent.zip"),
    (["--alphas", "1", "1"], "fixed alphas must not repeat a value"),
    (["--scenario", "moon"], "argument --scenario: invalid choice: 'moon'"),
    (["--alphas", "0"], "argument --alphas: must be a positive number"),
])
def test_cli_bad_input_is_one_line(argv, text, capsys, tmp_path):
    try:
        code = main(["evaluate", *argv, "--out", str(tmp_path)])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert text in err[-1] and err[-1].startswith("gne-race evaluate: error: ")


def test_return_variance_by_hand():
    from train.return_variance import race_return, report, returns

    race = {"final_gap": 0.5, "initial_gap": -1.0, "win": True, "crash": False}
    assert race_return(race, 2.0) == pytest.approx(2.5)  # 0.5 + 1.0 + 1
    assert race_return({**race, "win": False, "crash": True}, 2.0) == pytest.approx(-1.5)  # 1.5 - 1 - 2
    # two alphas whose returns are the same up to a constant: pairing removes all the variance
    recs = [{"alpha=1": {**race, "final_gap": g}, "alpha=5": {**race, "final_gap": g - 0.3}} for g in (0.0, 1.0, 2.0)]
    results = {"config": {"alphas": [1.0, 5.0]}, "records": recs}
    names, R = returns(results, 2.0)
    assert names == ["alpha=1", "alpha=5"] and R[:, 0] - R[:, 1] == pytest.approx([0.3] * 3)
    text = report(results, 2.0, ["alpha=1"])
    assert f"| alpha=5 | {np.var([0.0, 1.0, 2.0]):.2f} | 0.00, +1.00 |" in text
    assert "explained by the start: 1.00" in text
    with pytest.raises(ValueError, match="not a fixed alpha"):
        report(results, 2.0, ["alpha=3"])
