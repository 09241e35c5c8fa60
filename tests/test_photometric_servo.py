"""PhotometricServo-v0: the target plane's texture seen by the servo camera, the image as observation."""

import gymnasium as gym
import numpy as np
import pytest
from expm_reference import pose
from gymnasium.vector import AutoresetMode
from vector_check import assert_registered_vector_equals_singles, check_env_both, finish_episodes

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.envs import LOCAL_TIERS, TIERS
from ibvs_gym.evaluation import vector_env
from ibvs_gym.policies import PhotometricVSPolicy

ENV = "ibvs_gym/PhotometricServo-v0"


@pytest.mark.parametrize("kwargs", [{}, {"renderer": "mujoco", "image_noise": 3.0}])
def test_checkers_determinism_and_the_rendered_observation(kwargs):
    check_env_both(ENV, **kwargs)
    runs = []
    for _ in range(2):
        env = gym.make(ENV, **kwargs)
        out = [env.reset(seed=4)[0]]
        for a in np.random.default_rng(0).uniform(-0.1, 0.1, (10, 6)).astype(np.float32):
            out.append(env.step(a)[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(*runs)
    u = env.unwrapped
    obs = runs[0][-1]
    render = u.renderer.render(u.core.T_c_o()[0])
    noise = obs[..., 0].astype(float) - render
    if "image_noise" not in kwargs:
        assert np.abs(noise).max() <= 0.5  # the current image, rounded
    else:  # Gaussian of sigma 3 (clipped at 0 and 255, where the plane's image ends)
        inner = (render > 10) & (render < 245)
        assert 2.7 < noise[inner].std() < 3.3 and abs(noise[inner].mean()) < 0.2
    np.testing.assert_array_equal(obs[..., 1], u.desired_image)
    assert obs[..., 0].std() > 10  # a texture, not a blank
    env.close()


@pytest.mark.parametrize("kwargs", [{"image_noise": 3.0}, {"renderer": "mujoco", "image_noise": 2.0}])
def test_the_vector_form_equals_single_envs(kwargs):
    """Bitwise, through autoresets, the image noise included (its generator is drawn from each episode's)."""
    kw = {"image_width": 32, "image_height": 24, "max_episode_steps": 15, **kwargs}
    assert_registered_vector_equals_singles(ENV, 3, 5, 50, np.random.default_rng(0), 0.5, **kw)


def test_same_step_autoreset_puts_the_last_image_in_final_obs_and_partial_resets_keep_the_others():
    kw = {"image_width": 32, "image_height": 24, "image_noise": 2.0}
    venv = gym.make_vec(
        ENV,
        num_envs=2,
        vectorization_mode="vector_entry_point",
        max_episode_steps=3,
        autoreset_mode=AutoresetMode.SAME_STEP,
        **kw,
    )
    single = gym.make(ENV, max_episode_steps=3, **kw)
    venv.reset(seed=7)
    single.reset(seed=7)
    for _ in range(3):
        obs, _, _, trunc, info = venv.step(np.zeros((2, 6), dtype=np.float32))
        last = single.step(np.zeros(6, dtype=np.float32))[0]
    assert trunc.all()
    np.testing.assert_array_equal(info["final_obs"][0], last)
    np.testing.assert_array_equal(obs[0], single.reset()[0])  # the next episode's first image
    venv = gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="DISABLED", **kw)
    venv.reset(seed=1)
    stepped, *_ = venv.step(np.zeros((2, 6), dtype=np.float32))
    again, _ = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(again[1], stepped[1])  # not re-rendered: no extra noise draw
    assert not np.array_equal(again[0], stepped[0])


def test_the_near_tier_is_a_local_tier_and_the_policy_runs_batched():
    """`near` is not one of the point benchmark's tiers; the photometric law solves most of it (78-85 %
    measured at gain 30-40 on 100 episodes) and few nominal starts (13-17 %)."""
    assert "near" in LOCAL_TIERS and "near" not in TIERS
    env = vector_env(40, "near", 250, None, autoreset=False, env_id=ENV)
    policy = PhotometricVSPolicy.from_env(env, 40.0)
    obs, _ = env.reset(seed=4_000_000)
    done, success = finish_episodes(env, policy, obs)
    assert done.all() and success.mean() >= 0.6
    with pytest.raises(ValueError, match=r"^tier must be one of"):
        gym.make(ENV, tier="nearby")


def test_photometric_servo_converges_from_small_offsets_and_visp_like_starts():
    """Gain 30 (lambda dt = 1.2, as ViSP's example): from 2 cm aside and 5 cm back in 9 steps, and from
    ViSP's start scaled to this env's 0.75 m goal (0.9 m, theta u (15, -5, 20) deg) within 250."""
    env = gym.make(ENV)
    policy = PhotometricVSPolicy.from_env(env, 30.0)
    for T0, limit in ((pose(t=[0.02, 0.0, 0.8]), 20), (pose([15, -5, 20], [0.0, 0.0, 0.9]), 250)):
        obs, _ = env.reset(seed=0, options={"T_c_o": T0})
        steps, term, trunc = 0, False, False
        while not (term or trunc) and steps < limit:
            obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
            steps += 1
        assert info["is_success"], (steps, info["failure_reason"], info["pixel_error"])


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match=r"^image_width"):
        gym.make(ENV, image_width=8)
    with pytest.raises(ValueError, match=r"^renderer must be one of"):
        gym.make(ENV, renderer="opengl")
    with pytest.raises(ValueError, match=r"^image_noise"):
        gym.make(ENV, image_noise=-1.0)
    with pytest.raises(TypeError, match=r"^env must be a PhotometricServo env"):
        PhotometricVSPolicy.from_env(gym.make("ibvs_gym/PointServo-v0"))
    policy = PhotometricVSPolicy.from_env(gym.make(ENV))
    with pytest.raises(ValueError, match=r"^observation must have shape"):
        policy.predict(np.zeros((84, 84, 3), dtype=np.uint8))
