"""Policies with memory: the last observations stacked (``ppo.frames``), in training by SB3's VecFrameStack
and at evaluation by ``FrameStackPolicy``; the stacked extractor (ErrorGainPolicy on stacked frames:
``tests/test_rl.py``'s at-the-goal test)."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import VecFrameStack

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.evaluation import evaluate, stateless
from ibvs_gym.rl.config import config_from_dict
from ibvs_gym.rl.features import FeatureErrorExtractor
from ibvs_gym.rl.frames import FrameStackPolicy

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"n_envs": 8, "n_steps": 32, "batch_size": 64, "n_epochs": 1, "net_arch": [16, 16]}


class Recorder:
    """A predictor that records what it is given and answers with the next of fixed actions."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions, self.seen = actions, []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(observation))
        return self.actions[len(self.seen) - 1], state


def test_frame_stack_policy_gives_the_network_what_vec_frame_stack_gives_it():
    """The same episodes (resets included) through SB3's VecFrameStack and through FrameStackPolicy on the
    plain observations with SB3's episode starts: the network sees the same stacked input at every step."""
    rng = np.random.default_rng(0)
    steps, rows, frames = 40, 6, 3
    actions = rng.uniform(-1, 1, (steps, rows, 6)).astype(np.float32)  # large: episodes end, rows reset
    stacked = VecFrameStack(SB3VecEnvAdapter(PointServoVectorEnv(rows, tier="noisy")), frames, channels_order="last")
    stacked.seed(3)
    plain = SB3VecEnvAdapter(PointServoVectorEnv(rows, tier="noisy"))
    plain.seed(3)
    policy = FrameStackPolicy(Recorder(actions), frames)
    want, obs = [stacked.reset()], plain.reset()
    start = np.ones(rows, dtype=bool)
    resets = 0
    for k in range(steps):
        policy.predict(obs, episode_start=start)
        want.append(stacked.step(actions[k])[0])
        obs, _, dones, _ = plain.step(actions[k])
        start = dones
        resets += int(dones.sum())
    assert resets >= rows  # rows did start over, mid-stack
    for k, seen in enumerate(policy.model.seen):
        np.testing.assert_array_equal(seen, want[k], err_msg=f"step {k}")
    assert not stateless(policy)


def test_frame_stack_policy_rejects_bad_input():
    with pytest.raises(ValueError, match="frames"):
        FrameStackPolicy(Recorder(np.zeros((1, 1, 6))), 1)
    policy = FrameStackPolicy(Recorder(np.zeros((2, 3, 6))), 2)
    with pytest.raises(ValueError, match="episode_start"):
        policy.predict(np.zeros((3, 34)), episode_start=np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="observation"):
        policy.predict(np.zeros(34))


def test_stacked_extractor_gives_each_frames_features_with_the_error_blocks_first():
    """frames = 3: the features are the single-frame extractor's blocks of each frame, regrouped: every
    frame's log error, every frame's scaled error (the latest last), then every frame's rest."""
    venv = PointServoVectorEnv(5, tier="noisy")
    frames = [venv.reset(seed=0)[0]] + [venv.step(np.full((5, 6), 0.3 * k))[0] for k in range(1, 3)]
    one = FeatureErrorExtractor(venv.single_observation_space)
    space = type(venv.single_observation_space)(-np.inf, np.inf, (3 * venv.single_observation_space.shape[0],))
    three = FeatureErrorExtractor(space, frames=3)
    assert three.features_dim == 3 * one.features_dim
    got = three(torch.as_tensor(np.concatenate(frames, axis=1))).numpy()
    each = [one(torch.as_tensor(f)).numpy() for f in frames]
    e = 2 * one.n  # one error block of one frame
    want = np.concatenate(
        [f[:, :e] for f in each] + [f[:, e : 2 * e] for f in each] + [f[:, 2 * e :] for f in each], axis=1
    )
    np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="frames"):
        FeatureErrorExtractor(space, frames=4)  # 3 * 34 entries are not 4 frames


def test_config_frames_are_checked_naming_the_key():
    base = {"total_timesteps": 256, "ppo": dict(SMALL)}
    for bad in (0, 1.5, True, 65):
        with pytest.raises(ValueError, match=r"ppo\.frames"):
            config_from_dict("ibvs_gym/PointServo-v0", {**base, "ppo": {**SMALL, "frames": bad}})


def test_a_description_with_frames_is_checked_and_counted():
    """policy_io: the parameter count of a stacked network is the built one's; frames that do not divide
    the observation are refused, naming the key."""
    from ibvs_gym.rl.policy_io import build, check_description, describe, parameter_count

    cfg = config_from_dict("ibvs_gym/PointServo-v0", {"total_timesteps": 256, "ppo": {**SMALL, "frames": 4}})
    from ibvs_gym.rl.train import build_model, make_training_env

    model = build_model(cfg, 0, make_training_env(cfg), None)
    d = describe(model.policy)
    assert d["features_extractor_kwargs"]["frames"] == 4
    built = build(check_description(json.loads(json.dumps(d))))
    assert parameter_count(d) == sum(t.numel() for t in built.state_dict().values())  # no shared tensors here
    assert built.features_extractor.frames == 4
    broken = {**d, "features_extractor_kwargs": {**d["features_extractor_kwargs"], "frames": 5}}
    with pytest.raises(ValueError, match="frames"):
        check_description(broken)


@pytest.mark.parametrize("residual", [False, True])
def test_a_frame_stacking_run_ships_and_acts_as_the_trained_model(tmp_path, residual):
    """Trained with frames = 2 (residual or not), shipped (weights and JSON), loaded: a stateful predictor
    that acts as the run's own predictor step after step, and the evaluation steps its rows in place."""
    from ibvs_gym.rl.shipped import load_policies, read_manifest
    from ibvs_gym.rl.train import load_run, predictor, train

    sys.path.insert(0, str(ROOT / "agents"))
    import ship_checkpoints

    cfg = config_from_dict(
        "ibvs_gym/PointServo-v0",
        {"total_timesteps": 256, "residual": residual, "ppo": {**SMALL, "frames": 2}},
    )
    cfg = replace(cfg, eval_every=10**6, checkpoint_every=10**6, eval_episodes=8)
    run = train(cfg, 5, tmp_path / "runs", progress_bar=False, tensorboard=False)
    (run / "git_commit.txt").write_text("0123456789ab\n")
    results = tmp_path / "results.json"
    results.write_text(json.dumps([{"config": "ppo_history.yaml", "seed": 5, "run": str(run), "success": 0.0}]))
    assert ship_checkpoints.main(["--results", str(results), "--dest", str(tmp_path / "ck")]) == 0
    assert read_manifest(tmp_path / "ck")[0]["residual"] == residual
    ((algo, [(_, shipped)]),) = load_policies(tmp_path / "ck").items()
    assert algo == "PPO with history" and not stateless(shipped)
    model, cfg = load_run(run)
    ours = predictor(model, cfg)
    venv = PointServoVectorEnv(16)
    obs, _ = venv.reset(seed=9)
    start = np.ones(16, dtype=bool)
    for _ in range(3):
        a, _ = shipped.predict(obs, episode_start=start, deterministic=True)
        b, _ = ours.predict(obs, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(a, b)
        obs = venv.step(a)[0]
        start[:] = False
    recs = evaluate(shipped, "x", "nominal", 4, 100)
    assert len(recs) == 4 and all(r.steps >= 1 for r in recs)


def test_ship_checkpoints_appends_to_a_manifest_only_when_asked(tmp_path):
    """--append keeps the folder's other entries (a second algorithm shipped beside the first) and replaces
    an entry of the same name; without it the manifest lists exactly the runs given."""
    from ibvs_gym.rl.shipped import read_manifest
    from ibvs_gym.rl.train import train

    sys.path.insert(0, str(ROOT / "agents"))
    import ship_checkpoints

    cfg = config_from_dict("ibvs_gym/PointServo-v0", {"total_timesteps": 256, "ppo": {**SMALL, "frames": 2}})
    run = train(replace(cfg, eval_every=10**6, checkpoint_every=10**6, eval_episodes=8), 5, tmp_path / "runs",
                progress_bar=False, tensorboard=False)  # fmt: skip
    (run / "git_commit.txt").write_text("0123456789ab\n")

    def ship(config, *extra):
        results = tmp_path / f"{config}.json"
        results.write_text(json.dumps([{"config": config, "seed": 5, "run": str(run), "success": 0.5}]))
        assert ship_checkpoints.main(["--results", str(results), "--dest", str(tmp_path / "ck"), *extra]) == 0
        return sorted(e["weights"] for e in read_manifest(tmp_path / "ck"))

    assert ship("ppo_assumptions.yaml") == ["ppo_assumptions_seed5.safetensors"]
    both = ["ppo_assumptions_seed5.safetensors", "ppo_history_seed5.safetensors"]
    assert ship("ppo_history.yaml", "--append") == both
    assert ship("ppo_history.yaml", "--append") == both  # the same name replaced, not listed twice
    assert ship("ppo_history.yaml") == ["ppo_history_seed5.safetensors"]
