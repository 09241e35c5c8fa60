"""A law added from outside the package: registered here, tuned and benchmarked with no other file touched.

The toy law is IBVS with the desired interaction matrix, written here in numpy apart from the package's
kernels (twist = -gain L*^+ e, the action scaled into the env's limits by one common factor), so that its
rows can also be checked against an independent rollout.
"""

import csv
import json

import numpy as np
import pytest

from ibvs_gym import baselines, tuning
from ibvs_gym.benchmark import arm, point_env
from ibvs_gym.benchmark.common import EVAL_SEED_BASE
from ibvs_gym.envs import PointServoVectorEnv


class ToyPolicy:
    """IBVS with L* (the desired points' interaction matrix), on PointServo's observation."""

    def __init__(self, env, gain, options):
        cfg = env.unwrapped.config if hasattr(env, "unwrapped") else env.config
        self.n = len(cfg.object_points)
        self.gain = gain
        self.limits = np.r_[np.full(3, cfg.max_linear), np.full(3, cfg.max_angular)]

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.atleast_2d(np.asarray(observation, np.float64))
        n = self.n  # layout: xy (2n), z (n), xy* (2n), z* (n), last action (6)
        xy, xy_s, z_s = obs[:, : 2 * n], obs[:, 3 * n : 5 * n], obs[:, 5 * n : 6 * n]
        actions = []
        for e, s, zs in zip(xy - xy_s, xy_s.reshape(-1, n, 2), z_s, strict=True):
            rows = []
            for (x, y), Z in zip(s, zs, strict=True):
                rows += [[-1 / Z, 0, x / Z, x * y, -(1 + x * x), y], [0, -1 / Z, y / Z, 1 + y * y, -x * y, -x]]
            twist = -self.gain * np.linalg.pinv(np.array(rows)) @ e
            a = twist / self.limits
            actions.append(a / max(1.0, np.abs(a).max()))
        out = np.array(actions, np.float32)
        return (out[0] if np.ndim(observation) == 1 else out), state


@pytest.fixture
def toy_law(monkeypatch):
    with baselines.registered():
        monkeypatch.setitem(tuning.GRIDS, "toy_gain", [2.0, 8.0])
        baselines.register_law(baselines.Law("toy", ToyPolicy, doc="IBVS with L*, in the test", grid="toy_gain"))
        baselines.register("toy IBVS", "toy", 1.0)
        yield
    assert "toy IBVS" not in baselines.BASELINES and "toy" not in baselines.LAWS  # unregistered at the end


def test_a_law_registered_in_a_test_is_tuned_and_benchmarked(toy_law, tmp_path, monkeypatch):
    """Tuned on nominal only, over its own grid; the env part shows it tuned on nominal and untuned, at its
    registry gain, on noisy (said in the report), its episodes in env/episodes.csv, and its tuned row the
    same episodes as the policy rolled out by hand at the tuned gain."""
    assert "toy IBVS" in baselines.benchmarked()
    tuned = tuning.tune("nominal", ["toy IBVS"], episodes=10)
    assert [r["gain"] for r in tuned["toy IBVS"]["grid"]] == [2.0, 8.0]
    table = json.loads(baselines.TUNED_PATH.read_text())
    table["tiers"]["nominal"].update(tuned)
    path = tmp_path / "tuned_baselines.json"
    path.write_text(json.dumps(tuning.table(table["tiers"], 10, None, "test", "test")))
    monkeypatch.setattr(baselines, "TUNED_PATH", path)
    assert baselines.has_tuned("toy IBVS", "nominal") and not baselines.has_tuned("toy IBVS", "noisy")
    assert baselines.tuned_gain("toy IBVS", "nominal") == tuned["toy IBVS"]["gain"]

    report, _ = point_env.env_part(3, 0, tmp_path, {}, tiers=["nominal", "noisy"], goal_episodes=3)
    lines = [line for line in report.splitlines() if line.startswith("| ") and "toy IBVS" in line]
    cells = {tuple(c.strip() for c in line.split("|")[1:3]) for line in lines}
    assert cells == {
        ("nominal", "toy IBVS (untuned)"),
        ("nominal", "toy IBVS (tuned)"),
        ("noisy", "toy IBVS (untuned)"),
    }
    assert (
        "Not tuned yet (`agents/tune_baselines.py`), so shown at its registry gain only: toy IBVS on noisy." in report
    )
    with open(tmp_path / "env" / "episodes.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["policy"].startswith("toy IBVS")]
    assert len(rows) == 3 * 3
    # the tuned row against the same policy rolled out here on the same seeds (the benchmark's records)
    from ibvs_gym.evaluation import evaluate

    mine = evaluate(
        ToyPolicy(PointServoVectorEnv(1), tuned["toy IBVS"]["gain"], {}), "toy", "nominal", 3, EVAL_SEED_BASE
    )
    theirs = sorted((r for r in rows if r["policy"] == "toy IBVS (tuned)"), key=lambda r: int(r["episode"]))
    assert [int(r["steps"]) for r in theirs] == [r.steps for r in mine]
    assert [r["success"] == "True" for r in theirs] == [r.success for r in mine]


def test_a_law_with_no_tuned_entry_is_benchmarked_untuned_on_the_arm(toy_law, tmp_path, monkeypatch):
    """The arm part takes the registry's baselines of ArmServo-v0: the toy law, tuned on no table, runs at its
    registry gain, labelled untuned, and the part does not crash."""
    monkeypatch.setattr(arm, "ARM_ENVS", {"ibvs_gym/ArmServo-v0": ("nominal",)})
    real = baselines.benchmarked
    assert "toy IBVS" in real("ibvs_gym/ArmServo-v0")
    keep = ("toy IBVS", "IBVS current")  # two rows are enough
    monkeypatch.setattr(arm, "benchmarked", lambda env, part="env": [n for n in real(env, part) if n in keep])
    report = arm.arm_part(2, 0, tmp_path, {}, None)
    rows = [[c.strip() for c in line.split("|")[1:4]] for line in report.splitlines() if line.startswith("| Arm")]
    assert ["ArmServo-v0", "nominal", "toy IBVS (untuned, 1.0)"] in rows
    assert any(r[2].startswith("IBVS current (tuned on the arm, ") for r in rows)
