"""The pixel policy on KeypointServoImages-v0 (ibvs_gym.rl.pixels): a learned front end under IBVS mean."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from ibvs_gym.rl.pixels import (
    ImagePointsExtractor,
    PixelPointPolicy,
    PointsNetwork,
    mean_ibvs,
    points_parameter_count,
)
from ibvs_gym.rl.policy_io import describe, load_policy_files, save_policy

pytest.importorskip("cv2")  # the keypoint envs' module needs OpenCV (a test dependency: never skipped in CI)

SPACE = gym.spaces.Box(0, 255, (2, 120, 160), np.uint8)
ACT = gym.spaces.Box(-1, 1, (6,), np.float32)
LAW = {"gain": 25.0, "max_linear": 1.0, "max_angular": float(np.pi / 2), "focal": 138.56}


def policy(net_arch=(32,), **kwargs):
    torch.manual_seed(0)
    return PixelPointPolicy(
        SPACE,
        ACT,
        lambda _: 1e-3,
        net_arch=list(net_arch),
        features_extractor_class=ImagePointsExtractor,
        features_extractor_kwargs={**LAW, **kwargs},
    )


def images(rng, b=4):
    return rng.integers(0, 256, (b, 120, 160, 2), dtype=np.uint8)


def point_env():
    from ibvs_gym.envs.keypoint_servo import point_task_kwargs
    from ibvs_gym.envs.vector import PointServoVectorEnv

    return PointServoVectorEnv(1, **point_task_kwargs({}))


def test_the_law_is_pointservos_ibvs_mean_on_the_same_features():
    """mean_ibvs against the numpy law the analytic baseline runs (IBVS mean, ``policies.points``) on PointServo
    observations holding the same points and depths, with KeypointServo's camera and twist limits."""
    from ibvs_gym import baselines

    env = point_env()
    law = baselines.get("IBVS mean").policy(env, 25.0)
    c = env.config
    assert (c.max_linear, c.max_angular) == (LAW["max_linear"], LAW["max_angular"])
    rng = np.random.default_rng(3)
    b, n = 16, 4
    cur = np.concatenate([rng.uniform(-0.4, 0.4, (b, n, 2)), rng.uniform(0.5, 1.5, (b, n, 1))], axis=2)
    des = np.concatenate([rng.uniform(-0.4, 0.4, (b, n, 2)), rng.uniform(0.5, 1.5, (b, n, 1))], axis=2)
    cur[:4, :, :2] = des[:4, :, :2] + rng.normal(0, 1e-3, (4, n, 2))  # near the goal: below the saturation
    obs = np.concatenate(
        [cur[..., :2].reshape(b, -1), des[..., :2].reshape(b, -1), cur[..., 2], des[..., 2], np.ones((b, n)),
         np.zeros((b, 6))], axis=1,
    ).astype(np.float32)  # fmt: skip
    want, _ = law.predict(obs, deterministic=True)
    feats = np.concatenate([cur.copy(), des.copy()], axis=1)
    feats[..., 2] = np.log(feats[..., 2])
    limits = torch.tensor([c.max_linear] * 3 + [c.max_angular] * 3, dtype=torch.float64)
    got = mean_ibvs(torch.as_tensor(feats.reshape(b, -1)), n, torch.tensor(np.log(25.0), dtype=torch.float64), limits)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-4, atol=1e-6)
    assert (np.abs(want[:4]).max(axis=1) < 1).all() and np.isclose(np.abs(want[4:]).max(axis=1), 1).all()
    env.close()


def test_the_action_is_zero_when_the_current_image_is_the_desired_one():
    p = policy()
    obs = images(np.random.default_rng(0))
    obs[:2, ..., 0] = obs[:2, ..., 1]
    action, _ = p.predict(obs, deterministic=True)
    assert (action[:2] == 0).all() and (np.abs(action[2:]).max(axis=1) > 0).all()
    with torch.no_grad():  # and the exploration shrinks to its floor there
        d = p.get_distribution(p.obs_to_tensor(obs)[0]).distribution
    std = d.stddev.numpy()
    assert (std[:2] < 0.05 * std[2:].min()).all()


def test_the_pixel_policy_saves_as_tensors_and_its_size_is_the_descriptions(tmp_path):
    from ibvs_gym.rl.description import check_description, parameter_count

    p = policy(net_arch=(32, 16), channels=[8, 16], hidden=64, n_points=4)
    d = check_description(describe(p))
    assert d["class"] == "PixelPointPolicy" and d["features_extractor_kwargs"]["channels"] == [8, 16]
    assert parameter_count(d) == sum(t.numel() for t in p.parameters())
    net = PointsNetwork(5, 120, 160, [8, 16, 32], 40)
    assert points_parameter_count(5, 120, 160, [8, 16, 32], 40) == sum(t.numel() for t in net.parameters())
    save_policy(p, tmp_path / "p.safetensors", tmp_path / "p.json")
    q = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    obs = images(np.random.default_rng(1))
    np.testing.assert_array_equal(q.predict(obs, deterministic=True)[0], p.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (
            {"features_extractor": "NatureCNN", "features_extractor_kwargs": {}},
            "PixelPointPolicy takes ImagePointsExtractor",
        ),
        ({"share_features_extractor": False}, "shared extractor"),
        ({"observation_space": {"shape": [3, 120, 160], "dtype": "uint8"}}, r"\(2, H, W\) pair"),
        ({"observation_space": {"shape": [2, 8, 8], "dtype": "uint8"}}, "too small"),
    ],
)
def test_a_pixel_description_out_of_its_form_is_refused(change, match):
    from ibvs_gym.rl.description import check_description

    with pytest.raises(ValueError, match=match):
        check_description({**describe(policy()), **change})
    kwargs = {**describe(policy())["features_extractor_kwargs"], "channels": [8, "x"]}
    with pytest.raises(ValueError, match="channel"):
        check_description({**describe(policy()), "features_extractor_kwargs": kwargs})


def test_the_extractor_refuses_another_observation():
    with pytest.raises(ValueError, match=r"\(2, H, W\) uint8 image pair"):
        ImagePointsExtractor(gym.spaces.Box(0, 255, (3, 64, 64), np.uint8))
    with pytest.raises(ValueError, match="gain"):
        ImagePointsExtractor(SPACE, gain=0.0)


def test_the_supervised_loss_trains_f_and_the_critic_does_not():
    p = policy()
    obs = torch.as_tensor(images(np.random.default_rng(2))).permute(0, 3, 1, 2).contiguous()
    labels = torch.tensor([[[0.1, -0.1, 0.8]] * 4] * 4)
    f = p.features_extractor.points
    loss = p.supervised_loss(obs, labels)
    loss.backward()
    assert all(t.grad is not None and t.grad.abs().sum() > 0 for t in f.parameters())
    p.zero_grad()
    p.predict_values(obs).sum().backward()
    assert all(t.grad is None or t.grad.abs().sum() == 0 for t in f.parameters())
    assert p.mlp_extractor.critic[0].weight.grad.abs().sum() > 0
    # the loss is the pixel error's Huber loss plus the log-depth term: with f's outputs as labels, 0
    with torch.no_grad():
        out = p.estimated_points(obs)
    exact = torch.cat([out[..., :2], out[..., 2:].exp()], dim=-1)
    assert float(p.supervised_loss(obs, exact).detach()) < 1e-9


def test_the_privileged_rows_are_the_true_points_and_pointservos_observation():
    """true_points against the target's points projected in the test (numpy, from the true pose), and
    point_observation against PointServo-v0's own vector env run from the same seed with the same actions."""
    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv, point_task_kwargs
    from ibvs_gym.envs.vector import PointServoVectorEnv

    env = KeypointServoImagesVectorEnv(3, tier="nominal")
    ref = PointServoVectorEnv(3, tier="nominal", **point_task_kwargs({}))
    env.reset(seed=5)
    obs, _ = ref.reset(seed=5)
    np.testing.assert_array_equal(env.point_observation, obs)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-0.3, 0.3, (3, 6)).astype(np.float32)
        env.step(a)
        obs, *_ = ref.step(a)
        np.testing.assert_array_equal(env.point_observation, obs)
    T = env.core.T_c_o()
    P = np.einsum("bij,nj->bni", T[:, :3, :3], env.config.object_points) + T[:, None, :3, 3]
    got = env.true_points()
    np.testing.assert_allclose(got[..., :2], P[..., :2] / P[..., 2:], rtol=1e-12)
    np.testing.assert_allclose(got[..., 2], P[..., 2], rtol=1e-12)
    env.close()
    ref.close()


def test_native_rows_follow_a_tier_mixtures_rows():
    from stable_baselines3.common.vec_env import VecMonitor

    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv
    from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
    from ibvs_gym.rl.imitation import native_rows
    from ibvs_gym.rl.mixture import ConcatVecEnv

    parts = [KeypointServoImagesVectorEnv(k, tier=t) for k, t in ((2, "nominal"), (3, "near"))]
    venv = VecMonitor(ConcatVecEnv([SB3VecEnvAdapter(p) for p in parts]))
    venv.reset()
    want = np.concatenate([p.true_points() for p in parts])
    np.testing.assert_array_equal(native_rows(venv, "true_points"), want)
    assert native_rows(venv, "point_observation").shape == (5, 34)
    venv.close()


def test_the_configs_train_the_pixel_policy_on_the_image_env_alone():
    from ibvs_gym.rl.config import config_from_dict

    ppo = {"n_envs": 4, "n_steps": 8, "batch_size": 32}
    imitation = {"teacher": "IBVS mean", "timesteps": 32}
    with pytest.raises(ValueError, match="needs it"):
        config_from_dict("ibvs_gym/KeypointServoImages-v0", {"ppo": ppo, "imitation": imitation})
    with pytest.raises(ValueError, match="trains on ibvs_gym/KeypointServoImages-v0"):
        config_from_dict("ibvs_gym/PointServo-v0", {"ppo": {**ppo, "policy": "pixels"}, "imitation": imitation})
    with pytest.raises(ValueError, match="an imitation section"):
        config_from_dict("ibvs_gym/KeypointServoImages-v0", {"ppo": {**ppo, "policy": "pixels"}})
    with pytest.raises(ValueError, match="is no point law"):
        config_from_dict(
            "ibvs_gym/KeypointServoImages-v0",
            {
                "ppo": {**ppo, "policy": "pixels"},
                "imitation": {**imitation, "teacher": "photometric VS (Levenberg-Marquardt)"},
            },
        )


def test_dagger_trains_the_pixel_policy_from_the_privileged_teacher(tmp_path):
    """A small run end to end: the point law on the true points drives round 0, the front end fits the true points
    the run's checkpoint loads as a PixelPointPolicy whose learning curve has the photometric
    reference; shipped, it acts as the trained model."""
    from vector_check import ship_one

    from ibvs_gym.rl.config import config_from_dict
    from ibvs_gym.rl.train import load_run, train

    cfg = config_from_dict(
        "ibvs_gym/KeypointServoImages-v0",
        {
            "total_timesteps": 256,
            "eval_every": 10**6,
            "eval_episodes": 2,
            "checkpoint_every": 10**6,
            "imitation": {
                "teacher": "IBVS mean",
                "teacher_gain": 25.0,
                "timesteps": 256,
                "rounds": 2,
                "epochs": 3,
                "batch_size": 32,
            },
            "ppo": {"n_envs": 8, "n_steps": 8, "batch_size": 32, "n_epochs": 1, "net_arch": [16], "policy": "pixels"},
        },
    )
    run = train(cfg, 1, tmp_path, progress_bar=False, tensorboard=False)
    model, loaded = load_run(run)
    assert isinstance(model.policy, PixelPointPolicy) and model.num_timesteps == 256 and loaded.ppo.policy == "pixels"
    assert float(model.policy.mlp_extractor.log_gain.detach().exp()) == pytest.approx(25.0, rel=0.2)
    curve = (run / "learning_curve.csv").read_text().splitlines()
    assert curve[0].startswith("timesteps") and len(curve) == 2
    dest = tmp_path / "checkpoints" / "KeypointServoImages-v0"
    dest.parent.mkdir()
    entry, shipped = ship_one(run, "dagger_pixels.yaml", dest)
    assert entry["env_id"] == "ibvs_gym/KeypointServoImages-v0" and entry["policy_class"] == "PixelPointPolicy"
    obs = images(np.random.default_rng(4))
    np.testing.assert_array_equal(
        shipped.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_fit_on_privileged_labels_trains_the_front_end():
    """imitation.fit with labels minimises the policy's supervised loss (the points), not the action's error:
    eight images labelled with the same points, fitted, at a tenth of the first loss (the action loss, on zero
    actions, would leave the points where they are)."""
    from ibvs_gym.rl.config import ImitationConfig
    from ibvs_gym.rl.imitation import fit

    p = policy(channels=[8, 16], hidden=32)
    p.optimizer_class = torch.optim.Adam
    rng = np.random.default_rng(5)
    obs = images(rng, 8).transpose(0, 3, 1, 2).copy()
    labels = np.concatenate([rng.uniform(-0.3, 0.3, (1, 4, 2)), rng.uniform(0.6, 0.9, (1, 4, 1))], axis=2)
    labels = np.repeat(labels, 8, axis=0).astype(np.float32)
    with torch.no_grad():
        before = float(p.supervised_loss(torch.as_tensor(obs), torch.as_tensor(labels)))
    cfg = ImitationConfig(teacher="IBVS mean", timesteps=8, epochs=60, batch_size=8, learning_rate=3e-3)
    actions = np.zeros((8, 6), np.float32)  # what the action loss would fit: ignored with labels
    fit(p, obs, actions, np.zeros(8, np.float32), cfg, rng, labels)
    with torch.no_grad():
        after = float(p.supervised_loss(torch.as_tensor(obs), torch.as_tensor(labels)))
    assert after < 0.1 * before, (before, after)


def test_a_shipped_pixel_policy_is_checked_against_the_image_env(tmp_path):
    """``check_env`` accepts the image env (its channel-last images) for a pixel policy and refuses another env."""
    from ibvs_gym.rl.shipped import check_env, predictor

    net = predictor(policy(), {"env_id": "ibvs_gym/KeypointServoImages-v0"})
    assert net.observation_shape == (120, 160, 2)
    env = gym.make("ibvs_gym/KeypointServoImages-v0")
    check_env(net, env)
    env.close()
    with pytest.raises(ValueError, match="trained on ibvs_gym/KeypointServoImages-v0"):
        check_env(net, gym.make("ibvs_gym/PointServo-v0"))
