"""The permutation-invariant policy over KeypointServo-v0's correspondences (ibvs_gym.rl.sets)."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from ibvs_gym.rl.policy_io import describe, load_policy_files, save_policy
from ibvs_gym.rl.sets import CorrespondenceExtractor, SetGainPolicy

M = 16
SPACE = gym.spaces.Box(-10, 10, (7 * M + 2,), np.float32)
ACT = gym.spaces.Box(-1, 1, (6,), np.float32)


def policy(net_arch=(32, 32)):
    torch.manual_seed(0)
    return SetGainPolicy(
        SPACE,
        ACT,
        lambda _: 3e-4,
        net_arch=list(net_arch),
        features_extractor_class=CorrespondenceExtractor,
        features_extractor_kwargs={"error_scale": 138.6},
        ortho_init=False,  # random gains of a useful size: the checks below compare non-zero actions
    )


def observations(rng, b=8, valid=11):
    """(B, 7 M + 2): ``valid`` rows of random correspondences (a few outliers), the rest padding."""
    rows = np.zeros((b, M, 7))
    rows[:, :valid, :4] = rng.uniform(-0.4, 0.4, (b, valid, 4))
    rows[:, :valid, 4] = rng.uniform(0, 1, (b, valid))
    rows[:, :valid, 5] = rng.random((b, valid)) < 0.8
    rows[:, :valid, 6] = 1.0
    return np.concatenate([rows.reshape(b, -1), np.full((b, 1), valid / M), np.full((b, 1), 0.75)], axis=1)


def act_and_value(p, obs):
    """(the actor's [mean action, worst pixel error], the critic's latent) of the network in float64 (the
    weighted IBVS term's 6 x 6 solve of random rows is ill-conditioned enough for float32's rounding to
    depend on the order of the sum; SB3's own path casts observations to float32)."""
    net = copy.deepcopy(p.mlp_extractor).double()
    with torch.no_grad():
        t = torch.as_tensor(obs, dtype=torch.float64)
        return net.forward_actor(t).numpy(), net.forward_critic(t).numpy()


def distribution(p, obs):
    """(mean, std) of the policy's action distribution, SB3's float32 path."""
    with torch.no_grad():
        d = p.get_distribution(torch.as_tensor(obs, dtype=torch.float32)).distribution
        return d.mean.numpy(), d.stddev.numpy()


def shuffled(obs, rng):
    out = obs.copy()
    for i in range(len(obs)):
        rows = out[i, : 7 * M].reshape(M, 7)
        out[i, : 7 * M] = rows[rng.permutation(M)].reshape(-1)
    return out


def test_the_rows_order_and_the_padding_change_nothing():
    rng = np.random.default_rng(0)
    p = policy()
    obs = observations(rng)
    actor, critic = act_and_value(p, obs)
    assert np.abs(actor[:, :6]).max() > 1e-3 and np.ptp(critic) > 1e-4  # the outputs depend on the rows
    for got, want in zip(act_and_value(p, shuffled(obs, rng)), (actor, critic), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
    padded = obs.copy()
    rows = padded[:, : 7 * M].reshape(len(obs), M, 7)
    rows[:, 11:, :6] = rng.uniform(-1, 1, (len(obs), M - 11, 6))  # what an invalid row holds is ignored
    for got, want in zip(act_and_value(p, padded), (actor, critic), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
    moved = obs.copy()
    moved[:, 0:2] += 0.05  # a valid row's current point: the action changes
    assert np.abs(act_and_value(p, moved)[0] - actor).max() > 1e-4


def test_the_action_is_zero_at_the_goal_and_the_noise_shrinks_there():
    rng = np.random.default_rng(1)
    p = policy()
    obs = observations(rng)
    at_goal = obs.copy()
    rows = at_goal[:, : 7 * M].reshape(len(obs), M, 7)
    rows[..., 0:2] = rows[..., 2:4]
    mean, std = distribution(p, at_goal)
    assert not mean.any()
    far_std = distribution(p, obs)[1]
    np.testing.assert_allclose(std, np.exp(-0.0) * 0.02, rtol=1e-5)  # log_std_init 0, NOISE_FLOOR at e = 0
    assert (far_std > 10 * std).all()


def test_the_set_policy_saves_as_tensors_and_its_size_is_the_descriptions(tmp_path):
    from ibvs_gym.rl.description import check_description, parameter_count

    for arch in ((32, 32), (16,), (64, 32, 16)):
        p = policy(arch)
        d = check_description(describe(p))
        assert d["class"] == "SetGainPolicy" and d["features_extractor"] == "CorrespondenceExtractor"
        assert parameter_count(d) == sum(t.numel() for t in p.state_dict().values()), arch
    p = policy()
    save_policy(p, tmp_path / "p.safetensors", tmp_path / "p.json")
    loaded = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    obs = observations(np.random.default_rng(2))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], p.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"features_extractor": "FeatureErrorExtractor"}, "SetGainPolicy takes CorrespondenceExtractor"),
        ({"net_arch": {"pi": [8], "vf": [8]}}, "a non-empty list"),
        ({"observation_space": {"shape": [7 * 5 + 3], "low": [0.0] * 38, "high": [1.0] * 38}}, "7 M \\+ 2"),
    ],
)
def test_a_set_description_out_of_its_form_is_refused(change, match):
    from ibvs_gym.rl.description import check_description

    d = {**describe(policy()), **change}
    with pytest.raises(ValueError, match=match):
        check_description(d)


def test_the_extractor_refuses_another_observation():
    with pytest.raises(ValueError, match="7 M \\+ 2"):
        CorrespondenceExtractor(gym.spaces.Box(-1, 1, (40,), np.float32))
    with pytest.raises(ValueError, match="error_scale"):
        CorrespondenceExtractor(SPACE, error_scale=0.0)


def test_the_weighted_ibvs_term_is_ibvs_on_the_inliers():
    """With the inliers' weights 1 and the others' 0, the blend at 0 (L at the current points) and lambda the
    gain, the term is KeypointIBVSPolicy's twist (IBVS current at the prior depth, the law's pseudo-inverse),
    within the ridge's effect; at the blend 1 it is IBVS desired."""
    from ibvs_gym.policies.keypoints import KeypointIBVSPolicy
    from ibvs_gym.rl.sets import weighted_ibvs

    rng = np.random.default_rng(3)
    obs = observations(rng, b=16, valid=12)
    rows = torch.as_tensor(obs[:, : 7 * M].reshape(16, M, 7))
    z = torch.full((16, M), 0.75, dtype=torch.float64)
    w = rows[..., 5] * rows[..., 6]
    for blend, interaction in ((0.0, "current"), (1.0, "desired")):
        law = KeypointIBVSPolicy(SPACE, ACT, M, 100.0, 100.0, gain=1.7, interaction=interaction)
        got = weighted_ibvs(rows, z, w, torch.tensor(blend, dtype=torch.float64), torch.full((16, 1), 1.7))
        np.testing.assert_allclose(got.numpy(), law.twist(obs), rtol=2e-3, atol=1e-6, err_msg=interaction)


def test_the_configs_train_the_set_policy_on_keypointservo_alone():
    from ibvs_gym.rl.config import config_from_dict

    ppo = {"n_envs": 4, "n_steps": 8, "batch_size": 32}
    with pytest.raises(ValueError, match="needs it"):
        config_from_dict("ibvs_gym/KeypointServo-v0", {"ppo": ppo})
    with pytest.raises(ValueError, match="trains on ibvs_gym/KeypointServo-v0"):
        config_from_dict("ibvs_gym/PointServo-v0", {"ppo": {**ppo, "policy": "set"}})
    with pytest.raises(ValueError, match="does not act on"):
        config_from_dict(
            "ibvs_gym/KeypointServo-v0", {"ppo": {**ppo, "policy": "set"}, "imitation": {"teacher": "IBVS mean"}}
        )
    with pytest.raises(ValueError, match="frames 1"):
        config_from_dict("ibvs_gym/KeypointServo-v0", {"ppo": {**ppo, "policy": "set", "frames": 2}})


def test_dagger_then_ppo_trains_the_set_policy_on_keypointservo(tmp_path, monkeypatch):
    """A small run end to end: the keypoint law labels the observations, PPO goes on from the clone, the run's
    checkpoint loads as a SetGainPolicy whose learning curve has the keypoint IBVS reference; shipped, it acts
    as the trained model, and the features part runs it on KeypointServo's tiers beside the baselines."""
    from vector_check import ship_one

    from ibvs_gym.benchmark import features
    from ibvs_gym.rl.config import config_from_dict
    from ibvs_gym.rl.train import load_run, train

    cfg = config_from_dict(
        "ibvs_gym/KeypointServo-v0",
        {
            "total_timesteps": 512,
            "eval_every": 10**6,
            "eval_episodes": 2,
            "checkpoint_every": 10**6,
            "imitation": {
                "teacher": "keypoint IBVS current (depth prior)",
                "teacher_gain": 2.0,
                "timesteps": 256,
                "rounds": 2,
                "epochs": 2,
                "batch_size": 64,
            },
            "ppo": {"n_envs": 8, "n_steps": 32, "batch_size": 64, "n_epochs": 1, "net_arch": [16], "policy": "set"},
        },
    )
    run = train(cfg, 1, tmp_path, progress_bar=False, tensorboard=False)
    model, loaded = load_run(run)
    assert isinstance(model.policy, SetGainPolicy) and model.num_timesteps == 512 and loaded.ppo.policy == "set"
    curve = (run / "learning_curve.csv").read_text().splitlines()
    assert curve[0].startswith("timesteps") and len(curve) == 2
    dest = tmp_path / "checkpoints" / "KeypointServo-v0"
    dest.parent.mkdir()
    entry, shipped = ship_one(run, "dagger_keypoints.yaml", dest)
    assert entry["env_id"] == "ibvs_gym/KeypointServo-v0" and entry["policy_class"] == "SetGainPolicy"
    obs = observations(np.random.default_rng(4))
    obs = np.concatenate([obs[:, :-2].reshape(8, M, 7), np.zeros((8, 32 - M, 7))], axis=1)  # the env's M = 32
    obs = np.concatenate([obs.reshape(8, -1), np.full((8, 1), 11 / 32), np.full((8, 1), 0.75)], axis=1)
    mine, theirs = shipped.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(mine, theirs)
    monkeypatch.setattr(features, "LEARNED_CHECKPOINTS", {"ibvs_gym/KeypointServo-v0": dest})
    monkeypatch.setattr(features, "FEATURE_ENVS", {"ibvs_gym/KeypointServo-v0": ("nominal",)})
    monkeypatch.setattr(features, "reference_cases", list)
    report = features.features_part(2, 0, tmp_path / "out")
    main = report.split("## Learned against the best tuned baseline", 1)[0]
    rows = [line for line in main.splitlines() if line.startswith("| KeypointServo-v0 ")]
    from ibvs_gym.baselines import benchmarked

    laws = benchmarked("ibvs_gym/KeypointServo-v0", "features")
    assert len(rows) == len(laws) + 1
    assert "DAgger set policy on keypoints seed 5 (trained on KeypointServo-v0)" in rows[-1]
    # against the best tuned law of the tier (the shipped table's choice on nominal), by the paired test
    versus = report.split("## Learned against the best tuned baseline", 1)[1].split("##", 1)[0]
    row = next(line for line in versus.splitlines() if "DAgger set policy on keypoints" in line)
    assert "keypoint IBVS mean (homography depths) (100 % tuning)" in row and "1 x 2" in row, row


def test_the_learned_rows_meet_the_best_tuned_baseline_by_paired_tests(monkeypatch):
    """learned_versus_best picks the baseline the tuning ranks first (success, then fewer steps), pairs each seed's
    episodes with its episodes, and says "ahead" only with +10 points and every seed's one-sided p < 0.01."""
    from types import SimpleNamespace

    from ibvs_gym import baselines
    from ibvs_gym.benchmark.features import learned_versus_best

    scores = {"A": (0.9, 50.0), "B": (0.9, 40.0), "C": (0.5, 10.0)}  # B: as good as A, faster
    monkeypatch.setattr(baselines, "has_tuned", lambda n, t, e: True)
    monkeypatch.setattr(baselines, "tuned_row", lambda n, t, e: {"success": scores[n][0], "steps_mean": scores[n][1]})

    def recs(success):
        return [SimpleNamespace(success=bool(x), seed=1000 + i) for i, x in enumerate(success)]

    rng = np.random.default_rng(0)
    base = rng.random(200) < 0.5
    strong = [base | (rng.random(200) < 0.6) for _ in range(3)]  # every seed well ahead
    mixed = [strong[0], strong[1], base.copy()]  # one seed level with the baseline
    outcomes = {
        ("ibvs_gym/KeypointServo-v0", "nominal"): {
            ("baseline", "A"): [recs(np.ones(200))],  # A would win on the test episodes: it is not chosen on them
            ("baseline", "B"): [recs(base)],
            ("baseline", "C"): [recs(np.zeros(200))],
            ("learned", "strong"): [recs(s) for s in strong],
            ("learned", "mixed"): [recs(s) for s in mixed],
        }
    }
    table = learned_versus_best(outcomes)
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines()[2:]]
    rows = {c[2]: c for c in cells}
    assert rows["strong"][3] == "B (90 % tuning)" and rows["strong"][-1] == "ahead"
    assert rows["mixed"][3] == "B (90 % tuning)" and rows["mixed"][-1] == "not ahead"
    shifted = dict(outcomes[("ibvs_gym/KeypointServo-v0", "nominal")])
    shifted[("learned", "strong")] = [
        [SimpleNamespace(success=r.success, seed=r.seed + 1) for r in recs(s)] for s in strong
    ]
    with pytest.raises(RuntimeError, match="not the baseline's"):
        learned_versus_best({("ibvs_gym/KeypointServo-v0", "nominal"): shifted})
