"""gne-race evaluate: held-out cases, the summary arithmetic, the hindsight oracle, the CLI outputs."""
import json

import gymnasium
import numpy as np
import pytest

from gne_racing_env.cli import main
from gne_racing_env.study.evaluate import EvalConfig, markdown_table, sample_cases, summarize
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


def test_config_rejects_bad_input(model_path):
    for kwargs in ({"episodes": 0}, {"alphas": (1.0, -2.0)}, {"alphas": ()}, {"population": "robots"},
                   {"track": "moon"}, {"k": 1.5}):
        with pytest.raises(ValueError):
            EvalConfig(model=str(model_path), **kwargs)
    with pytest.raises(ValueError):
        EvalConfig(model="/nonexistent.zip")


def _race(win, crash=False, gap=0.0):
    return {"win": win, "crash": crash, "offtrack": False, "final_gap": gap}


def test_summary_rates_oracle_and_pairing(model_path):
    config = EvalConfig(model=str(model_path), alphas=(0.1, 10.0))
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
    assert (p["both_win"], p["only_meta"], p["only_fixed"], p["neither"]) == (0, 3, 1, 0)
    assert res["meta_geometric_mean_alpha"]["blind"] == pytest.approx(2.0)
    table = markdown_table(res)
    assert "| meta | 75.0% |" in table and "| best_fixed | 75.0% |" in table


def test_cli_end_to_end_and_workers_agree(model_path, tmp_path):
    args = ["evaluate", "--model", str(model_path), "--episodes", "2", "--alphas", "1", "--steps", "3",
            "--population", "blind,switching"]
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
    for figure in ("win_rate_by_opponent.png", "meta_alpha_over_time.png"):
        assert (tmp_path / "one" / figure).read_bytes()[:4] == b"\x89PNG"
    assert "| meta |" in (tmp_path / "one" / "table.md").read_text()
    with pytest.raises(SystemExit) as bad_workers:  # argparse: "argument --workers: must be a positive integer"
        main(["evaluate", "--model", str(model_path), "--workers", "0", "--out", str(tmp_path)])
    assert bad_workers.value.code == 2


def test_oracle_breaks_win_ties_by_mean_gap(model_path):
    config = EvalConfig(model=str(model_path), alphas=(0.1, 10.0))
    records = [{"index": i, "opponent": {"kind": "blind"}, "meta": {**_race(False, gap=-1.0), "alphas": [1.0]},
                "alpha=0.1": _race(False, gap=-0.9 + 0.1 * i), "alpha=10": _race(False, gap=-0.5)} for i in range(2)]
    res = summarize(config, records)
    assert res["best_fixed_alpha"] == {"blind": 10.0}
    assert res["strategies"]["best_fixed"]["overall"]["mean_final_gap"] == pytest.approx(-0.5)
