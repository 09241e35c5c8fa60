"""Residual PPO on any point law, the stateful ones too: the base restarts where an episode starts, in
training (``ResidualVecEnv``) as at evaluation (``ResidualPolicy``)."""

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnvWrapper

from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.envs.vector import PointServoVectorEnv, PointTrackingVectorEnv
from ibvs_gym.rl.residual import ResidualPolicy, ResidualVecEnv, base_policy


class _Spy(VecEnvWrapper):
    """Records the actions the residual env applies."""

    def __init__(self, venv):
        super().__init__(venv)
        self.applied = []

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions):
        self.applied.append(np.array(actions))
        self.venv.step_async(actions)

    def step_wait(self):
        return self.venv.step_wait()


class _Zero:
    """A residual model that adds nothing (stateless, as SB3's networks)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 6), dtype=np.float32), state


def _fresh(base, gain, obs):
    """The base law's action on ``obs`` (B, D) with no memory: a new policy each call."""
    return base_policy(None, base, gain).predict(obs)[0]


def test_a_stateful_base_restarts_where_an_episode_starts_under_a_zero_residual():
    """IBVS tracking integral (gain 4, its tuned gain on tracking_noisy) under a zero residual, 4 rows of the
    tracking tier past its 250-step limit: on every episode's first step the applied action is what a base
    with no memory outputs for that observation, and inside an episode it is not (the estimate acts), so a
    base that kept its estimate across an episode's end, or never kept one, fails."""
    spy = _Spy(SB3VecEnvAdapter(PointTrackingVectorEnv(4, tier="tracking_noisy")))
    spy.seed(7)
    env = ResidualVecEnv(spy, 0.3, None, "IBVS tracking integral", 4.0)
    obs, starts, restarts, inside = env.reset(), np.ones(4, bool), 0, 0
    for _ in range(260):
        env.step_async(np.zeros((4, 6), np.float32))
        fresh = np.clip(_fresh("IBVS tracking integral", 4.0, obs), -1, 1)
        applied = spy.applied[-1]
        np.testing.assert_allclose(applied[starts], fresh[starts], rtol=0, atol=1e-6)
        differs = np.abs(applied - fresh).max(axis=1) > 1e-4
        inside += int(differs[~starts].sum())
        restarts += int(starts.sum())
        obs, _, dones, _ = env.step_wait()
        starts = dones.astype(bool)
    assert restarts >= 8  # the first episodes and the ones after the limit
    assert inside > 100  # the memory acts inside the episodes


def test_a_stateless_base_is_unchanged_by_the_episode_starts():
    """IBVS current under the residual: the same actions as the law alone (no state to restart)."""
    spy = _Spy(SB3VecEnvAdapter(PointServoVectorEnv(3, tier="noisy")))
    spy.seed(3)
    env = ResidualVecEnv(spy, 0.3)
    obs = env.reset()
    for _ in range(40):
        env.step_async(np.zeros((3, 6), np.float32))
        np.testing.assert_array_equal(spy.applied[-1], np.clip(_fresh("IBVS current", None, obs), -1, 1))
        obs, *_ = env.step_wait()


@pytest.mark.parametrize(("base", "stateless"), [("IBVS current", True), ("IBVS tracking integral", False)])
def test_a_residual_policy_keeps_its_rows_in_place_when_its_base_has_state(base, stateless):
    """The benchmark lets a stateless policy act on the running rows only: a residual on a stateful base
    must say it is not."""
    assert ResidualPolicy(_Zero(), 0.3, None, base, 4.0).stateless is stateless
