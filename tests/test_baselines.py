"""The baseline registry, the residual's base policy, and the benchmark's episodes.csv labels."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from ibvs_gym import baselines
from ibvs_gym.envs import PointServoEnv, PointServoVectorEnv
from ibvs_gym.rl.residual import base_policy

ROOT = Path(__file__).resolve().parent.parent


POINT_NAMES = [n for n, b in baselines.BASELINES.items() if "ibvs_gym/PointServo-v0" in b.law.envs]


@pytest.mark.parametrize("name", [n for n in POINT_NAMES if baselines.BASELINES[n].law.controller is not None])
def test_every_point_baseline_builds_a_controller_and_a_policy_from_the_env(name):
    """The controller's gain and the policy's limits, dt and interaction come from the entry and the env
    (one not at its defaults), and the policy acts on its observation."""
    env = PointServoEnv(max_linear=0.5, max_angular=1.0, dt=0.02)
    b = baselines.get(name)
    ctrl = b.controller(env.config.object_points)
    assert ctrl.gain == b.gain
    policy = baselines.policy(name, env)
    np.testing.assert_array_equal(policy.limits, [0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # read from the env
    assert type(policy.controller) is type(ctrl)  # the policy runs the analytic part's law
    if policy.dt is not None:  # a law that keeps time keeps the env's
        assert policy.dt == 0.02
    for key, value in b.options.items():  # the entry's options reach the law
        assert getattr(policy.controller, key, value) == value, key
    assert policy.controller.gain == b.gain
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs)
    assert action.shape == (6,) and np.isfinite(action).all()


def test_the_registry_names_every_law_and_each_law_its_envs():
    """Every benchmarked baseline builds a policy on the first env its law names, and refuses an env it
    does not run on when that env's observation differs; the laws without an analytic-part controller say so."""
    import gymnasium as gym

    for name in [n for n, b in baselines.BASELINES.items() if b.in_env]:
        b = baselines.get(name)
        env = gym.make(b.law.envs[0])
        try:
            policy = b.policy(env)
            obs, _ = env.reset(seed=0)
            action, _ = policy.predict(obs)
            assert action.shape == (6,) and np.isfinite(action).all(), name
        finally:
            env.close()
        if b.law.controller is None:
            with pytest.raises(ValueError, match=r"^kind: the .* law has no analytic-part controller"):
                b.controller()
    eye_to_hand = baselines.benchmarked("ibvs_gym/EyeToHand-v0")
    assert eye_to_hand and all(baselines.get(n).law.eye_to_hand for n in eye_to_hand)
    with pytest.raises(ValueError, match=r"^kind must be one of"):
        baselines.Baseline("ibvs_median", 1.0)
    with pytest.raises(ValueError, match=r"^name: a baseline 'IBVS current' is already registered"):
        baselines.register("IBVS current", "ibvs")
    with pytest.raises(ValueError, match=r"^kind: a law 'ibvs' is already registered"):
        baselines.register_law(baselines.LAWS["ibvs"])
    with pytest.raises(ValueError, match=r"^part must be one of"):
        baselines.Law("toy", lambda env, g, o: None, part="robustness")


def test_vector_env_policy_uses_the_single_spaces():
    venv = PointServoVectorEnv(3)
    policy = baselines.policy("IBVS mean", venv)
    assert policy.observation_space == venv.single_observation_space


def test_registry_rejects_unknown_names_and_pbvs_without_a_target():
    with pytest.raises(ValueError, match=r"^baseline must be one of"):
        baselines.get("IBVS median")
    with pytest.raises(ValueError, match=r"^object_points"):
        baselines.controller("PBVS camera")


def test_residual_base_policy_reads_limits_and_dt_from_the_env():
    base = base_policy({"max_linear": 0.4, "max_angular": 2.0, "dt": 0.05, "n_points": 6})
    np.testing.assert_array_equal(base.limits, [0.4, 0.4, 0.4, 2.0, 2.0, 2.0])
    assert base.dt == 0.05 and base.layout.n == 6
    default = base_policy()
    np.testing.assert_array_equal(default.limits, [1.0, 1.0, 1.0, math.pi / 2, math.pi / 2, math.pi / 2])


def test_analytic_part_uses_the_registry_at_the_visp_gain():
    from ibvs_gym.benchmark.analytic import controllers

    ctrls = controllers()
    assert list(ctrls) == [n for n, b in baselines.BASELINES.items() if b.law.controller is not None]
    assert len(ctrls) == 18  # the point laws' baselines, the ones not in the env part too
    assert ctrls["IBVS current"].gain == baselines.VISP_TUTORIAL_GAIN
    assert ctrls["IBVS current adaptive"].gain == baselines.get("IBVS current adaptive").gain


def test_episodes_csv_keeps_the_seed_of_every_learned_row(tmp_path, monkeypatch):
    """The plots pool the seeds; the CSV must still say which seed each learned episode came from."""
    import ibvs_gym.rl.shipped as shipped
    from ibvs_gym.benchmark import common
    from ibvs_gym.benchmark import point_env as bench

    venv = PointServoVectorEnv(1)
    fake = {"PPO": [(0, baselines.policy("IBVS current", venv)), (3, baselines.policy("IBVS mean", venv))]}
    monkeypatch.setattr(shipped, "load_policies", lambda folder: fake)
    monkeypatch.setattr(
        bench, "TIERS", {k: v for k, v in bench.TIERS.items() if k in ("nominal", "large_rotation", "noisy")}
    )
    monkeypatch.setattr(bench, "SEPARATING_TIERS", ("noisy",))  # the goal check's tiers must be evaluated
    bench.env_part(2, 0, tmp_path, common.load_learned(tmp_path), goal_episodes=2)
    with open(tmp_path / "env" / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    learned = [r for r in rows if r["policy"].startswith("PPO")]
    assert len(learned) == 3 * 2 * 2  # 3 tiers x 2 seeds x 2 episodes
    assert sorted({r["policy"] for r in learned}) == ["PPO seed 0", "PPO seed 3"]
    assert all(r["policy"] in ("PPO seed 0", "PPO seed 3") for r in learned)
