"""Property-based fuzz: random settings and actions never produce a non-finite observation."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ibvs_gym.envs import TIERS, PointServoVectorEnv

ENVS, STEPS, EXAMPLES = 128, 40, 25  # 25 x 128 x 40 = 128 000 steps


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tier=st.sampled_from(sorted(TIERS)),
    pixel_noise=st.floats(0.0, 20.0),
    depth_bias=st.floats(0.0, 0.9),
    depth_noise=st.floats(0.0, 0.5),
    intrinsics_error=st.floats(0.0, 0.45),
    action_latency=st.integers(0, 5),
    feature_dropout=st.floats(0.0, 0.9),
    scale=st.sampled_from([0.1, 1.0, 10.0, 1e6]),
    seed=st.integers(0, 2**31 - 1),
)
def test_observations_stay_finite_and_in_bounds(tier, scale, seed, **noise):
    venv = PointServoVectorEnv(ENVS, max_episode_steps=25, tier=tier, **noise)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    space = venv.single_observation_space
    for _ in range(STEPS):
        assert np.isfinite(obs).all()
        assert (obs >= space.low).all() and (obs <= space.high).all()
        obs, rewards, *_ = venv.step(rng.normal(0, scale, (ENVS, 6)))
        assert np.isfinite(rewards).all()
