"""PhotometricServo-v0: the target plane's texture seen by the servo camera, the image as observation."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.policies import PhotometricVSPolicy

ENV = "ibvs_gym/PhotometricServo-v0"


def start(t, thetau_deg):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(thetau_deg)).as_matrix()
    T[:3, 3] = t
    return T


def test_checkers_determinism_and_the_rendered_observation():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make(ENV).unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(ENV).unwrapped)
    runs = []
    for _ in range(2):
        env = gym.make(ENV)
        out = [env.reset(seed=4)[0]]
        for a in np.random.default_rng(0).uniform(-0.1, 0.1, (10, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(*runs)
    u = env.unwrapped
    obs = runs[0][-1]
    render = u.renderer.render(u.core.T_c_o()[0])
    assert np.abs(obs[..., 0].astype(float) - render).max() <= 0.5  # the current image, rounded
    np.testing.assert_array_equal(obs[..., 1], u.desired_image)
    assert obs[..., 0].std() > 10  # a texture, not a blank


def test_photometric_servo_converges_from_small_offsets_and_visp_like_starts():
    """Gain 30 (lambda dt = 1.2, as ViSP's example): from 2 cm aside and 5 cm back in 9 steps, and from
    ViSP's start scaled to this env's 0.75 m goal (0.9 m, theta u (15, -5, 20) deg) within 250."""
    env = gym.make(ENV)
    policy = PhotometricVSPolicy.from_env(env, 30.0)
    for T0, limit in ((start([0.02, 0.0, 0.8], [0, 0, 0]), 20), (start([0.0, 0.0, 0.9], [15, -5, 20]), 250)):
        obs, _ = env.reset(seed=0, options={"T_c_o": T0})
        steps, term, trunc = 0, False, False
        while not (term or trunc) and steps < limit:
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            steps += 1
        assert info["is_success"], (steps, info["failure_reason"], info["pixel_error"])


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match=r"^image_width"):
        gym.make(ENV, image_width=8)
    with pytest.raises(TypeError, match=r"^env must be a PhotometricServo env"):
        PhotometricVSPolicy.from_env(gym.make("ibvs_gym/PointServo-v0"))
    policy = PhotometricVSPolicy.from_env(gym.make(ENV))
    with pytest.raises(ValueError, match=r"^observation must have shape"):
        policy.predict(np.zeros((84, 84, 3), dtype=np.uint8))
