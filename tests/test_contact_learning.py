"""The learners of ImpedanceServo-v0: the configs, the contact policy's input layer against numpy, the residual on
the tuned law, and a tiny run trained, shipped and loaded back."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym import contact_evaluation as ce
from ibvs_gym.benchmark.contact import CONTACT_BUDGET_STEPS, contact_part, contact_versus
from ibvs_gym.envs.impedance_servo import ImpedanceServoVectorEnv
from ibvs_gym.envs.impedance_task import DESIRED_FORCE, PREV_ACTION, VISIBLE, WRENCH, XY, XY_STAR, Z_STAR, Z
from ibvs_gym.rl.config import config_from_dict, load_config
from ibvs_gym.rl.contact import CONTACT_FEATURES, ContactErrorExtractor
from ibvs_gym.rl.description import describe, parameter_count
from ibvs_gym.rl.residual import CONTACT_BASE, CONTACT_BASE_TIER, ResidualPolicy

ROOT = Path(__file__).resolve().parents[1]
ENV = "ibvs_gym/ImpedanceServo-v0"
SMALL = {"policy": "contact", "n_envs": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 1, "net_arch": [16],
         "error_scale": 200.0}  # fmt: skip


def _obs(seed=3, rows=5):
    venv = ImpedanceServoVectorEnv(rows, tier="noisy")
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(40):  # down to the plate, so that the wrench is not zero
        obs, *_ = venv.step(np.c_[rng.uniform(-0.2, 0.2, (rows, 6)), np.full(rows, 0.5)].astype(np.float32))
    venv.close()
    return obs


def test_the_shipped_contact_configs_load_and_others_are_refused_by_name():
    for name, residual in (("ppo_impedance.yaml", False), ("residual_ppo_impedance.yaml", True)):
        cfg = load_config(ROOT / "configs" / name, ENV)
        assert cfg.ppo.policy == "contact" and cfg.residual == residual
        assert set(cfg.tiers) == {"nominal", "noisy", "compliant", "compliant_noisy"}
        assert cfg.total_timesteps == CONTACT_BUDGET_STEPS  # the part's budget rule
    for bad, match in (
        ({"ppo": {**SMALL, "policy": "mlp"}}, "ppo.policy must be 'contact'"),
        ({"ppo": SMALL, "validation_tier": "large_rotation"}, "tier 'large_rotation'"),
        ({"ppo": SMALL, "residual": True}, "residual_base"),
        ({"ppo": SMALL, "env_kwargs": {"tier": "noisy"}, "tiers": {"noisy": 1}}, "not both"),
        ({"ppo": {**SMALL, "frames": 2}}, "one observation"),
    ):
        with pytest.raises(ValueError, match=match):
            config_from_dict(ENV, bad)
    with pytest.raises(ValueError, match="'contact' reads"):
        config_from_dict("ibvs_gym/PointServo-v0", {"ppo": SMALL})


def test_the_contact_extractor_is_the_observation_re_expressed_as_stated():
    """Each block against numpy on observations in contact (the docstring's formulas, written apart)."""
    obs = _obs()
    space = gym.spaces.Box(-np.inf, np.inf, (obs.shape[1],), np.float32)
    got = ContactErrorExtractor(space, error_scale=200.0)(torch.as_tensor(obs)).numpy()
    o = obs.astype(np.float64)
    e = (o[:, XY:XY_STAR] - o[:, XY_STAR:Z]) * 200.0
    fd = o[:, DESIRED_FORCE : DESIRED_FORCE + 1]
    fn = -o[:, WRENCH + 2 : WRENCH + 3]
    want = np.c_[
        np.sign(e) * np.log1p(np.abs(e)),
        e / 100,
        o[:, Z:Z_STAR] / o[:, Z_STAR:VISIBLE] - 1,
        o[:, VISIBLE:PREV_ACTION],
        o[:, PREV_ACTION:WRENCH],
        o[:, WRENCH : WRENCH + 3] / fd,
        o[:, WRENCH + 3 : DESIRED_FORCE] / (0.1 * fd),
        np.sign(fn - fd) * np.log1p(10 * np.abs(fn - fd) / fd),
    ]
    assert got.shape == (5, CONTACT_FEATURES)
    assert np.abs(fn).max() > 0.5  # some row in contact: the force blocks are exercised
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="Box"):
        ContactErrorExtractor(gym.spaces.Box(-1, 1, (34,), np.float32))


def test_the_residual_base_is_the_law_tuned_on_noisy_and_a_zero_residual_leaves_it():
    obs = _obs(seed=8)
    law = ce.tuned_law(ce.env_limits(), CONTACT_BASE_TIER)

    class Zero:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(observation), 7), dtype=np.float32), state

    start = np.ones(len(obs), dtype=bool)
    residual = ResidualPolicy(Zero(), 0.3, {}, CONTACT_BASE)
    np.testing.assert_array_equal(
        residual.predict(obs, episode_start=start)[0], law.predict(obs, episode_start=start)[0]
    )
    params = ce.tuned_table()["tiers"]["noisy"]["params"]
    assert residual.base.gain == params["gain"] and residual.base.force_gain == params["force_gain"]


@pytest.mark.slow  # about 25 s: the default run was at 593 s of its 10-minute budget with it
def test_a_tiny_contact_run_trains_ships_and_loads_as_the_trained_model(tmp_path):
    """train() on the contact mixture with the residual, its validation rows from evaluate_contact, shipped as
    tensors and JSON, loaded back: the same actions as the run's model; the description's parameter count is the
    built network's."""
    from ibvs_gym.rl.shipped import load_policies, read_manifest
    from ibvs_gym.rl.train import load_run, predictor, train

    sys.path.insert(0, str(ROOT / "agents"))
    import ship_checkpoints

    cfg = config_from_dict(
        ENV,
        {"total_timesteps": 128, "eval_every": 128, "eval_episodes": 4, "checkpoint_every": 128, "residual": True,
         "residual_base": CONTACT_BASE, "tiers": {"nominal": 1, "compliant_noisy": 1}, "validation_tier": "noisy",
         "ppo": SMALL},
    )  # fmt: skip
    run = train(cfg, 2, tmp_path / "runs", progress_bar=False, tensorboard=False)
    rows = (run / "learning_curve.csv").read_text().strip().splitlines()
    assert rows[0].startswith("timesteps,") and len(rows) == 2  # one evaluation, at 128 steps, with the law beside
    law_success = float(rows[1].split(",")[-1])
    want = np.mean([r.success for r in ce.evaluate_contact(ce.tuned_law(ce.env_limits(), "noisy"), "x", "noisy", 4,
                                                           2 * 10**6)])  # fmt: skip
    assert law_success == pytest.approx(want)
    results = tmp_path / "results.json"
    results.write_text(json.dumps([{"config": "residual_ppo_impedance.yaml", "seed": 2, "run": str(run),
                                    "success": 0.0}]))  # fmt: skip
    (run / "git_commit.txt").write_text("0123456789ab\n")
    assert ship_checkpoints.main(["--results", str(results), "--dest", str(tmp_path / "ck")]) == 0
    entry = read_manifest(tmp_path / "ck")[0]
    assert entry["env_id"] == ENV and entry["residual_base"] == CONTACT_BASE
    ((algo, [(seed, shipped)]),) = load_policies(tmp_path / "ck").items()
    assert algo == "Residual PPO on the vision-impedance law" and seed == 2
    model, cfg = load_run(run)
    obs = _obs(seed=4)
    start = np.ones(len(obs), dtype=bool)
    np.testing.assert_array_equal(
        shipped.predict(obs, episode_start=start)[0], predictor(model, cfg).predict(obs, episode_start=start)[0]
    )
    d = describe(model.policy)
    assert parameter_count(d) == sum(p.numel() for p in model.policy.state_dict().values())
    # the contact part runs it on every tier beside the law, says it is not ahead, and that it breaks the budget
    report = contact_part(2, 0, tmp_path / "bench", tmp_path / "ck")
    learner = [r for r in report.splitlines() if r.startswith("| ") and "Residual PPO on the vision-impedance law" in r]
    assert len([r for r in learner if " seed 2 " in r]) == 4  # its row on each tier
    versus = contact_versus(report)
    assert versus.count("not ahead") == 4 and "1 x 2" in versus
    assert "**not met**" in report  # one seed of 128 env-steps, not the rule's five of CONTACT_BUDGET_STEPS
    assert (tmp_path / "bench" / "contact" / "plots" / "learning_curve.png").stat().st_size > 0
