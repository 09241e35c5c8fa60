"""The tuned baselines: the shipped table covers every tier and baseline and its choices follow the rule."""

import json
from types import SimpleNamespace

import pytest

from ibvs_gym import baselines
from ibvs_gym.controllers import AdaptiveGain
from ibvs_gym.controllers.gains import gain_from_json, gain_to_json
from ibvs_gym.envs import TIERS, PointServoVectorEnv
from ibvs_gym.envs.scenarios import ASSUMPTION_TIERS
from ibvs_gym.tuning import GRIDS, TUNING_SEED, grid, score, tune


def test_score_counts_failures_at_the_limit():
    recs = [SimpleNamespace(success=True, steps=10), SimpleNamespace(success=False, steps=3)]
    assert score(recs, 250) == (0.5, 130.0)  # not the survivor-biased 10


def test_grids():
    assert list(grid(baselines.get("IBVS current"))) == GRIDS["gain"]
    assert list(grid(baselines.get("PBVS camera"))) == GRIDS["pbvs_gain"]
    adaptive = list(grid(baselines.get("IBVS current adaptive")))
    assert all(isinstance(g, AdaptiveGain) and g.gain_at_inf <= g.gain_at_zero for g in adaptive)
    assert len(adaptive) == sum(
        1 for a in GRIDS["adaptive"]["gain_at_zero"] for b in GRIDS["adaptive"]["gain_at_inf"] if b <= a
    ) * len(GRIDS["adaptive"]["slope_at_zero"])
    for g in [2.0, AdaptiveGain(8.0, 1.0, 30.0)]:
        assert gain_from_json(json.loads(json.dumps(gain_to_json(g)))) == g


def test_the_shipped_table_covers_every_tier_and_follows_its_rule():
    table = json.loads(baselines.TUNED_PATH.read_text())
    assert table["seed"] == TUNING_SEED and table["episodes"] >= 200
    env_names = baselines.benchmarked()
    assert set(table["tiers"]) == {*TIERS, *ASSUMPTION_TIERS}
    for tier, res in table["tiers"].items():
        assert set(res) == set(env_names), tier
        for name, r in res.items():
            rows = r["grid"]
            assert [x["gain"] for x in rows] == [gain_to_json(g) for g in grid(baselines.get(name))]
            size = lambda g: g["gain_at_zero"] if isinstance(g, dict) else g  # noqa: E731
            best = max(rows, key=lambda x: (x["success"], -x["steps_mean"], -size(x["gain"])))
            assert r["gain"] == best["gain"] and r["success"] == best["success"], (tier, name)
            assert baselines.tuned_gain(name, tier) == gain_from_json(r["gain"])
    with pytest.raises(ValueError, match=r"^tier"):
        baselines.tuned_gain("IBVS current", "hard")


def test_tuning_reproduces_a_shipped_choice():
    """Re-running one tier's tuning for one baseline gives the table's scores (it is deterministic)."""
    table = json.loads(baselines.TUNED_PATH.read_text())
    shipped = table["tiers"]["nominal"]["IBVS mean"]
    again = tune("nominal", ["IBVS mean"], episodes=table["episodes"])["IBVS mean"]
    assert again["grid"] == shipped["grid"]
    policy = baselines.tuned_policy("IBVS mean", PointServoVectorEnv(1), "nominal")
    assert policy.controller.gain == gain_from_json(shipped["gain"])


def test_a_merged_run_replaces_only_its_rows_and_says_which_run_tuned_them():
    from ibvs_gym import tuning

    def row(gain):
        return {"gain": gain, "success": 1.0, "steps_mean": 10.0, "grid": []}

    base = tuning.table({"nominal": {"A": row(1.0), "B": row(2.0)}, "noisy": {"A": row(3.0)}}, 200, None, "base", "c0")
    new = tuning.table({"noisy": {"A": row(8.0), "C": row(4.0)}}, 200, None, "again", "c1", depends_on=["x.py"])
    out = tuning.merge(base, new)
    assert out["tiers"]["nominal"] == base["tiers"]["nominal"]  # untouched
    assert out["tiers"]["noisy"]["A"] == {**row(8.0), "run": 1} and out["tiers"]["noisy"]["C"]["run"] == 1
    assert (out["commit"], out["command"]) == ("c0", "base")  # the table's own provenance is the base run's
    assert out["runs"] == [{"commit": "c1", "command": "again", "tuned": {"noisy": ["A", "C"]}, "depends_on": ["x.py"]}]
    assert base["tiers"]["noisy"]["A"]["gain"] == 3.0  # the inputs are not changed
    again = tuning.merge(out, tuning.table({"nominal": {"B": row(5.0)}}, 200, None, "third", "c2"))
    assert again["tiers"]["nominal"]["B"]["run"] == 2 and len(again["runs"]) == 2
    with pytest.raises(ValueError, match="differ in 'episodes'"):
        tuning.merge(base, tuning.table({"noisy": {"A": row(1.0)}}, 100, None, "few", "c3"))
