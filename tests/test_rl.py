"""Agents: configs, training with checkpoints and resume, residual PPO, the sweep (rl-zoo3: test_zoo.py)."""

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import ibvs_gym
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.rl.config import PPOHyperparams, config_from_dict, dump_config, load_config
from ibvs_gym.rl.features import FeatureErrorExtractor
from ibvs_gym.rl.residual import ResidualPolicy, residual_action

ROOT = Path(__file__).parent.parent
SMALL = {"n_envs": 8, "n_steps": 32, "batch_size": 64, "n_epochs": 1, "net_arch": [32, 32]}


def small_config(tmp_path, total=512, residual=False):
    cfg = config_from_dict(
        "ibvs_gym/PointServo-v0",
        {
            "total_timesteps": total,
            "eval_every": 256,
            "eval_episodes": 8,
            "checkpoint_every": 256,
            "residual": residual,
            "ppo": SMALL,
        },
    )
    return cfg


def test_shipped_yaml_configs_load():
    import yaml

    for path in sorted((ROOT / "configs").glob("*.yaml")):
        env_id = next(iter(yaml.safe_load(path.read_text())))  # PointServo-v0, or the goal env (HER)
        cfg = load_config(path, env_id)
        assert cfg.total_timesteps <= 2_000_000
        assert cfg.ppo.n_envs * cfg.ppo.n_steps % cfg.ppo.batch_size == 0
        again = dump_config(cfg)
        (path.parent / ".roundtrip.yaml").write_text(again)
        try:
            assert load_config(path.parent / ".roundtrip.yaml", env_id) == cfg
        finally:
            (path.parent / ".roundtrip.yaml").unlink()


def test_config_rejects_a_residual_base_that_is_no_point_baseline():
    with pytest.raises(ValueError, match="residual_base"):
        config_from_dict("ibvs_gym/PointServo-v0", {"residual_base": "line IBVS current"})  # LineServo's law
    with pytest.raises(ValueError, match="residual_base"):
        config_from_dict("ibvs_gym/PointServo-v0", {"residual_base": "IBVS nonsense"})
    cfg = config_from_dict("ibvs_gym/PointServo-v0", {"residual_base": "IBVS tracking integral", "residual_gain": 4.0})
    assert cfg.residual_base == "IBVS tracking integral"  # a stateful point law is a base too
    with pytest.raises(ValueError, match="residual_gain"):
        config_from_dict("ibvs_gym/PointServo-v0", {"residual_gain": -1.0})
    with pytest.raises(ValueError, match="tier"):
        config_from_dict("ibvs_gym/PointServo-v0", {"validation_tier": "nope"})


def test_config_rejects_unknown_keys_and_bad_values(tmp_path):
    with pytest.raises(ValueError, match=r"unknown keys \['lr'\]"):
        config_from_dict("ibvs_gym/PointServo-v0", {"ppo": {"lr": 1.0}})
    with pytest.raises(ValueError, match=r"unknown keys \['epochs'\]"):
        config_from_dict("ibvs_gym/PointServo-v0", {"epochs": 3})
    with pytest.raises(ValueError, match=r"ppo.gamma"):
        PPOHyperparams(gamma=1.5)
    with pytest.raises(ValueError, match=r"ppo.batch_size"):
        PPOHyperparams(n_envs=3, n_steps=5, batch_size=4)
    p = tmp_path / "c.yaml"
    # PyYAML reads 3e-4 as a string (YAML 1.1 wants a dot); a float field takes it as the number
    p.write_text("ibvs_gym/PointServo-v0:\n  residual_gain: 8e0\n  ppo:\n    learning_rate: 3e-4\n")
    cfg = load_config(p, "ibvs_gym/PointServo-v0")
    assert cfg.ppo.learning_rate == 3e-4 and cfg.residual_gain == 8.0
    p.write_text("ibvs_gym/PointServo-v0:\n  ppo:\n    learning_rate: fast\n")  # other strings stay refused
    with pytest.raises(ValueError, match=r"ppo.learning_rate"):
        load_config(p, "ibvs_gym/PointServo-v0")
    p.write_text("ibvs_gym/PointServo-v0:\n  ppo:\n    n_envs: 5e2\n")  # not for an integer field
    with pytest.raises(ValueError, match=r"ppo.n_envs"):
        load_config(p, "ibvs_gym/PointServo-v0")
    with pytest.raises(ValueError, match=r"no entry for env id"):
        load_config(p, "ibvs_gym/PointTracking-v0")


def test_feature_extractor_exposes_the_error():
    venv = PointServoVectorEnv(4)
    obs, _ = venv.reset(seed=0)
    ext = FeatureErrorExtractor(venv.single_observation_space, error_scale=800.0)
    out = ext(torch.as_tensor(obs))
    assert out.shape == (4, ext.features_dim)
    e = (obs[:, :8] - obs[:, 8:16]) * 800.0
    np.testing.assert_allclose(out[:, :8].numpy(), np.sign(e) * np.log1p(np.abs(e)), rtol=1e-5)
    np.testing.assert_allclose(out[:, -26:].numpy(), obs[:, 8:], rtol=1e-6)


@pytest.mark.parametrize("frames", [1, 3])
def test_error_gain_policy_is_still_at_the_goal(frames):
    """The mean action is M(obs) phi(e): zero when the features are at their desired positions (in every
    stacked frame, with frames > 1: a past error alone may move the camera, that is the memory)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor

    from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
    from ibvs_gym.rl.features import ErrorGainPolicy

    venv = VecMonitor(SB3VecEnvAdapter(PointServoVectorEnv(4)))
    if frames > 1:
        venv = VecFrameStack(venv, frames, channels_order="last")
    model = PPO(
        ErrorGainPolicy,
        venv,
        n_steps=16,
        batch_size=64,
        seed=0,
        device="cpu",
        policy_kwargs={
            "features_extractor_class": FeatureErrorExtractor,
            "features_extractor_kwargs": {"frames": frames} if frames > 1 else {},
            "net_arch": [16, 16],
        },
    )
    obs = venv.reset()
    for k in range(frames - 1):  # every stacked frame a moved one
        obs = venv.step(np.full((4, 6), 0.2 * (k + 1), dtype=np.float32))[0]
    with torch.no_grad():  # make the gain large so that a non-zero error gives a clear action
        model.policy.action_net.weight.mul_(100.0)
    at_goal = obs.copy()
    d = obs.shape[1] // frames
    for f in range(frames):
        at_goal[:, f * d : f * d + 8] = at_goal[:, f * d + 8 : f * d + 16]
    np.testing.assert_array_equal(model.predict(at_goal, deterministic=True)[0], 0.0)
    assert np.abs(model.predict(obs, deterministic=True)[0]).max() > 1e-3
    model.learn(64)  # trains (evaluate_actions and the rollout go through the same head)


def test_residual_action_is_ibvs_plus_the_scaled_residual():
    base = np.array([[0.5, -0.9, 0, 0, 0, 0.2]], np.float32)
    agent = np.array([[1.0, -1.0, 3.0, 0, 0, -1.0]], np.float32)
    np.testing.assert_allclose(residual_action(base, agent, 0.3), [[0.8, -1.0, 0.3, 0, 0, -0.1]], atol=1e-7)

    class Zero:
        observation_space = PointServoVectorEnv(1).single_observation_space
        action_space = PointServoVectorEnv(1).single_action_space

        def predict(self, obs, state=None, episode_start=None, deterministic=True):  # SB3's signature
            return np.zeros((len(obs), 6), np.float32), None

    from ibvs_gym.policies import IBVSPolicy

    venv = PointServoVectorEnv(4)
    obs, _ = venv.reset(seed=1)
    ibvs = IBVSPolicy.from_env(venv)
    np.testing.assert_array_equal(ResidualPolicy(Zero(), 0.3).predict(obs)[0], ibvs.predict(obs)[0])
    # another base: IBVS mean at gain 8, the base of configs/residual_ppo_separating.yaml
    mean = IBVSPolicy.from_env(venv, "mean", 8.0)
    got = ResidualPolicy(Zero(), 0.3, None, "IBVS mean", 8.0).predict(obs)[0]
    np.testing.assert_array_equal(got, mean.predict(obs)[0])
    assert np.abs(got - ibvs.predict(obs)[0]).max() > 1e-3


def _vecnormalize_count(run):
    last = json.loads((run / "checkpoints" / "last.json").read_text())
    return json.loads((run / "checkpoints" / last["state"]).read_text())["ret_rms"]["count"]


@pytest.mark.slow
@pytest.mark.parametrize("residual", [False, True])
def test_train_checkpoints_and_resume_continue_where_they_stopped(tmp_path, residual):
    from ibvs_gym.rl.train import load_run, train

    cfg = small_config(tmp_path, total=512, residual=residual)
    run = train(cfg, 3, tmp_path, progress_bar=False, tensorboard=True, argv=["test"])
    for name in ("config.yaml", "command.txt", "git_commit.txt", "seed.txt", "learning_curve.csv"):
        assert (run / name).exists(), name
    assert load_config(run / "config.yaml", "ibvs_gym/PointServo-v0") == cfg
    assert any((run / "tb").rglob("events.out.tfevents.*"))
    model, _ = load_run(run)
    assert json.loads((run / "checkpoints" / "last.json").read_text())["step"] == model.num_timesteps >= 512
    adam = model.policy.optimizer.state_dict()["state"]
    assert adam and int(adam[0]["step"]) > 0  # the optimizer's state is in the checkpoint
    count = _vecnormalize_count(run)
    assert count > 0
    assert not list((run / "checkpoints").glob(".*"))  # no temporary (half-written) files left
    # resume: from the last complete checkpoint on to a larger budget
    resumed = train(replace(cfg, total_timesteps=1024), 3, tmp_path, resume=run, progress_bar=False, tensorboard=False)
    assert resumed == run
    model2, _ = load_run(run)
    assert model2.num_timesteps >= 1024
    adam2 = model2.policy.optimizer.state_dict()["state"]
    assert int(adam2[0]["step"]) > int(adam[0]["step"])  # the optimizer went on, it was not rebuilt
    assert _vecnormalize_count(run) > count + 256  # the normalization statistics went on too
    steps = [int(line.split(",")[0]) for line in (run / "learning_curve.csv").read_text().splitlines()[1:]]
    assert steps == sorted(steps) and steps[0] < 512 < steps[-1]  # one curve, continued, not restarted
    with pytest.raises(ValueError, match="seed"):
        train(cfg, 4, tmp_path, resume=run, progress_bar=False, tensorboard=False)


@pytest.mark.slow
def test_sweep_on_local_ray(tmp_path):
    from ibvs_gym.rl.sweep import Job, sweep

    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(dump_config(small_config(tmp_path, total=256)))
    jobs = [Job(str(cfg_path), "ibvs_gym/PointServo-v0", s, str(tmp_path / "runs"), None, 8) for s in (0, 1)]
    lines = []
    results = sweep(jobs, address="local", workers=2, report=lines.append)
    assert [r["seed"] for r in results] == [0, 1]
    assert all(0.0 <= r["success"] <= 1.0 and r["timesteps"] >= 256 for r in results)
    assert len({r["run"] for r in results}) == 2
    assert len(lines) == 3 and lines[1].startswith("[1/2]") and "validation success" in lines[2]


def test_sweep_reports_each_job_and_records_its_own_command(tmp_path, capfd):
    """Local processes: a line as each job starts (from the worker) and ends (results still in job
    order), TensorBoard in each run, each run's command.txt the train command that reproduces it alone
    (not the sweep's argv), and a short run (below eval_every) ends with a validation row at its last step."""
    import shlex

    from ibvs_gym.rl.sweep import Job, sweep

    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(dump_config(replace(small_config(tmp_path, total=256), eval_every=10**6)))
    jobs = [Job(str(cfg_path), "ibvs_gym/PointServo-v0", s, str(tmp_path / "runs"), 300, 8) for s in (2, 3)]
    lines = []
    results = sweep(jobs, workers=2, report=lines.append)
    assert [r["seed"] for r in results] == [2, 3]
    assert lines[0].startswith("sweep: 2 jobs") and sorted(line[:5] for line in lines[1:]) == ["[1/2]", "[2/2]"]
    for r in results:
        run = Path(r["run"])
        assert any((run / "tb").rglob("events.out.tfevents.*"))
        command = shlex.split((run / "command.txt").read_text())
        assert command[1:2] == ["agents/train_ppo.py"] and command[-4:] == [
            "--runs-dir",
            str(tmp_path / "runs"),
            "--total-timesteps",
            "300",
        ]
        assert command[command.index("--seed") + 1] == str(r["seed"])
        rows = (run / "learning_curve.csv").read_text().strip().splitlines()[1:]
        assert len(rows) == 1 and int(rows[0].split(",")[0]) == r["timesteps"]
    err = capfd.readouterr().err  # the workers' stderr
    for r in results:
        assert f"{Path(r['run']).name}: training from step 0 to 300 (run folder {r['run']})" in err


def test_progress_lines_report_steps_time_and_validation(tmp_path, capsys):
    from ibvs_gym.rl.train import train

    cfg = replace(small_config(tmp_path, total=1024), eval_every=512)
    run = train(cfg, 0, tmp_path, progress_bar=False, progress_every=0.0, tensorboard=False)
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith(run.name + ": ")]
    assert lines[0] == f"{run.name}: training from step 0 to 1,024 (run folder {run})"
    steps = [int(line.split(": ")[1].split("/")[0].replace(",", "")) for line in lines[1:]]
    assert len(steps) >= 1024 // 8 - 1 and steps == sorted(steps) and steps[-1] == 1024
    assert all(line.endswith("s left") for line in lines[1:64]) and "last validation success" in lines[-1]


def test_train_cli_checks_its_overrides_as_the_yaml():
    sys.path.insert(0, str(ROOT / "agents"))
    import train_ppo

    with pytest.raises(SystemExit) as exc:
        train_ppo.main(["--n-envs", "3", "--total-timesteps", "10"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        train_ppo.main(["--eval-episodes", "0"])


@pytest.mark.slow
def test_training_command_reproduces_the_shipped_checkpoint(tmp_path):
    """Re-run the manifest's command for PPO seed 0 and compare validation success (Wilson 95 %)."""
    from ibvs_gym.evaluation import evaluate, wilson
    from ibvs_gym.rl.shipped import load_policy, read_manifest
    from ibvs_gym.rl.train import VALIDATION_SEED, load_run, predictor, train

    folder = ROOT / "checkpoints" / "PointServo-v0"
    entry = next(e for e in read_manifest(folder) if e["algo"] == "ppo" and e["seed"] == 0)
    assert entry["command"].split()[-2:] == ["--seed", "0"]
    cfg = load_config(ROOT / entry["config"], entry["env_id"])
    run = train(cfg, 0, tmp_path, progress_bar=False, tensorboard=False)
    model, cfg = load_run(run)
    n = cfg.eval_episodes
    ours = np.mean([r.success for r in evaluate(predictor(model, cfg), "x", "nominal", n, VALIDATION_SEED)])
    shipped = np.mean([r.success for r in evaluate(load_policy(folder, entry), "y", "nominal", n, VALIDATION_SEED)])
    assert shipped == pytest.approx(entry["validation_success"], abs=1e-12)
    lo, hi = wilson(round(shipped * n), n)
    assert lo <= ours <= hi


@pytest.mark.parametrize("residual", [False, True])
def test_shipped_policy_acts_as_the_trained_model(tmp_path, residual):
    """ship_checkpoints writes weights only; loading them gives the same actions as the run's model."""
    from ibvs_gym.rl.shipped import load_policies, read_manifest
    from ibvs_gym.rl.train import load_run, predictor, train

    sys.path.insert(0, str(ROOT / "agents"))
    import ship_checkpoints

    cfg = replace(small_config(tmp_path, total=256, residual=residual), eval_every=10**6, checkpoint_every=10**6)
    run = train(cfg, 5, tmp_path / "runs", progress_bar=False, tensorboard=False)
    results = tmp_path / "results.json"
    name = "residual_ppo.yaml" if residual else "ppo.yaml"
    results.write_text(json.dumps([{"config": name, "seed": 5, "run": str(run), "success": 0.0}]))
    # a run made from a modified checkout is not shipped (the test's own checkout may be either)
    (run / "git_commit.txt").write_text("0123456789ab-dirty\n")
    with pytest.raises(ValueError, match="not a clean commit"):
        ship_checkpoints.main(["--results", str(results), "--dest", str(tmp_path / "ck")])
    assert not (tmp_path / "ck" / "manifest.json").exists()
    (run / "git_commit.txt").write_text("0123456789ab\n")
    assert ship_checkpoints.main(["--results", str(results), "--dest", str(tmp_path / "ck")]) == 0
    entry = read_manifest(tmp_path / "ck")[0]
    assert entry["policy_class"] == "ErrorGainPolicy" and entry["residual"] == residual
    assert entry["commit"] == "0123456789ab" and entry["residual_base"] == "IBVS current"
    ((algo, [(seed, shipped)]),) = load_policies(tmp_path / "ck").items()
    assert seed == 5 and algo == ("Residual PPO" if residual else "PPO")
    model, cfg = load_run(run)
    obs, _ = PointServoVectorEnv(16).reset(seed=9)
    np.testing.assert_array_equal(
        shipped.predict(obs, deterministic=True)[0], predictor(model, cfg).predict(obs, deterministic=True)[0]
    )
    # your own run, by its folder: the same actions, its env known, nothing built from a pickle
    own = ibvs_gym.load_policy(str(run), env=gym.make("ibvs_gym/PointServo-v0"))
    assert own.env_id == "ibvs_gym/PointServo-v0"
    np.testing.assert_array_equal(own.predict(obs, deterministic=True)[0], shipped.predict(obs, deterministic=True)[0])
    with pytest.raises(FileNotFoundError, match=r"is not a run folder \(no config.yaml\)"):
        ibvs_gym.load_policy(str(tmp_path))
    assert (tmp_path / "ck" / entry["weights"]).stat().st_size < (
        run / "checkpoints" / f"step_{model.num_timesteps}.safetensors"
    ).stat().st_size  # weights only, no optimizer state
    assert not list((tmp_path / "ck").glob("*.zip"))  # tensors and JSON, no pickle


def test_mixture_of_tiers_concatenates_native_envs():
    from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
    from ibvs_gym.rl.mixture import ConcatVecEnv
    from ibvs_gym.rl.train import make_training_env

    parts = [SB3VecEnvAdapter(PointServoVectorEnv(3, tier=t)) for t in ("nominal", "large_rotation")]
    mix = ConcatVecEnv(parts)
    alone = [SB3VecEnvAdapter(PointServoVectorEnv(3, tier=t)) for t in ("nominal", "large_rotation")]
    mix.seed(10)
    alone[0].seed(10)
    alone[1].seed(13)  # the second part continues the seed count
    np.testing.assert_array_equal(mix.reset(), np.concatenate([a.reset() for a in alone]))
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, (6, 6)).astype(np.float32)
    for _ in range(5):
        obs, rew, done, infos = mix.step(actions)
        ref = [a.step(actions[3 * k : 3 * k + 3]) for k, a in enumerate(alone)]
        np.testing.assert_array_equal(obs, np.concatenate([r[0] for r in ref]))
        np.testing.assert_array_equal(rew, np.concatenate([r[1] for r in ref]))
        np.testing.assert_array_equal(done, np.concatenate([r[2] for r in ref]))
        assert len(infos) == 6
    cfg = config_from_dict("ibvs_gym/PointServo-v0", {"tiers": {"nominal": 2, "noisy": 1}, "ppo": SMALL})
    venv = make_training_env(cfg)
    assert venv.num_envs == 8
    with pytest.raises(ValueError, match=r"^tier "):
        config_from_dict("ibvs_gym/PointServo-v0", {"tiers": {"hard": 1.0}})
    with pytest.raises(ValueError, match=r"either a 'tier' or a 'tiers'"):
        config_from_dict("ibvs_gym/PointServo-v0", {"tiers": {"nominal": 1.0}, "env_kwargs": {"tier": "noisy"}})


def _train_process(args, env=None):
    cmd = [sys.executable, str(ROOT / "agents" / "train_ppo.py"), "--no-progress", "--no-tensorboard", *args]
    return subprocess.Popen(cmd, env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _kill_when(proc, condition, timeout=300.0):
    """SIGKILL ``proc`` as soon as ``condition()`` holds (fails if the process ends first)."""
    import signal
    import time

    t0 = time.monotonic()
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before the kill point: {proc.communicate()[1].decode()[-2000:]}")
        assert time.monotonic() - t0 < timeout, "the kill point was never reached"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()  # reaps it and closes its stderr pipe


def _final_state(run):
    from safetensors.torch import load_file

    last = json.loads((run / "checkpoints" / "last.json").read_text())
    tensors = load_file(str(run / "checkpoints" / last["weights"]))
    state = json.loads((run / "checkpoints" / last["state"]).read_text())
    rows = [line.split(",") for line in (run / "learning_curve.csv").read_text().splitlines()]
    curve = [[c for i, c in enumerate(r) if i != 1] for r in rows]  # every column but wall_s
    return last["step"], tensors, state, curve


@pytest.mark.slow
def test_runs_killed_at_any_point_resume_to_the_uninterrupted_result(tmp_path):
    """SIGKILL right after the folder appears, inside a checkpoint write (an injected delay between
    the tensors and last.json) and between checkpoints; each resume goes on from the last complete
    checkpoint, and the final checkpoint and curve equal an uninterrupted run's."""
    import torch

    from ibvs_gym.rl.checkpoint import DELAY_ENV

    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(dump_config(small_config(tmp_path, total=1280)))
    base = ["--config", str(cfg_path), "--seed", "3"]
    ref = _train_process([*base, "--runs-dir", str(tmp_path / "ref")])
    err = ref.communicate()[1]
    assert ref.returncode == 0, err.decode()[-2000:]
    (ref_run,) = (tmp_path / "ref").iterdir()

    runs = tmp_path / "killed"
    run = lambda: next((p for p in runs.iterdir() if not p.name.startswith(".")), None) if runs.exists() else None  # noqa: E731

    def last_step():
        return (
            json.loads((run() / "checkpoints" / "last.json").read_text())["step"]
            if run() and (run() / "checkpoints" / "last.json").exists()
            else 0
        )

    # 1. right after the run folder appears, before any checkpoint
    _kill_when(_train_process([*base, "--runs-dir", str(runs)]), lambda: run() is not None)
    assert (run() / "config.yaml").exists() and last_step() == 0  # the folder appears whole
    # 2. inside the checkpoint write at 512: its tensors and state are on disk, last.json still says 256
    slow = {DELAY_ENV: "3"}
    _kill_when(
        _train_process(["--resume", str(run())], slow), lambda: (run() / "checkpoints" / "step_512.json").exists()
    )
    assert last_step() == 256
    # 3. between checkpoints, soon after the one at 768
    _kill_when(_train_process(["--resume", str(run())]), lambda: last_step() >= 768)
    # 4. to the end
    done = _train_process(["--resume", str(run())])
    err = done.communicate()[1]
    assert done.returncode == 0, err.decode()[-2000:]
    step, tensors, state, curve = _final_state(run())
    ref_step, ref_tensors, ref_state, ref_curve = _final_state(ref_run)
    assert step == ref_step >= 1280
    assert set(tensors) == set(ref_tensors)
    for k in tensors:
        assert torch.equal(tensors[k], ref_tensors[k]), k  # weights and Adam state, bitwise
    assert state["ret_rms"] == ref_state["ret_rms"]
    assert curve == ref_curve  # one row per evaluation step, same values
    steps = [int(r[0]) for r in curve[1:]]
    assert steps == sorted(set(steps)) and len(steps) == 5
    walls = [float(line.split(",")[1]) for line in (run() / "learning_curve.csv").read_text().splitlines()[1:]]
    assert walls == sorted(walls)  # cumulative over the resumes
    assert not [p for p in (run() / "checkpoints").iterdir() if p.name.startswith(".")]


def test_rejected_arguments_leave_no_run_folder(tmp_path):
    from ibvs_gym.rl.train import train

    runs = tmp_path / "runs"
    cfg = small_config(tmp_path)
    with pytest.raises(ValueError, match="env_id"):
        train(replace(cfg, env_id="ibvs_gym/PointServoGoal-v0"), 0, runs, progress_bar=False, tensorboard=False)
    with pytest.raises(ValueError, match="tier"):
        train(replace(cfg, env_kwargs={"tier": "hard"}), 0, runs, progress_bar=False, tensorboard=False)
    with pytest.raises(ValueError, match="seed"):
        train(cfg, -1, runs, progress_bar=False, tensorboard=False)
    with pytest.raises(ValueError, match="not a run folder"):
        train(cfg, 0, runs, resume=tmp_path, progress_bar=False, tensorboard=False)
    assert not runs.exists() or not list(runs.iterdir())


def _interruptible(cmd, cwd):
    """A child that takes SIGINT as a terminal's Ctrl-C would (even if this process ignores it)."""
    import signal

    return subprocess.Popen(
        cmd,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for(proc, condition, timeout=120.0):
    import time

    t0 = time.monotonic()
    while not condition():
        assert proc.poll() is None, f"ended before the interrupt: {proc.communicate()[1][-2000:]}"
        assert time.monotonic() - t0 < timeout, "the interrupt point was never reached"
        time.sleep(0.05)


def test_ctrl_c_stops_training_and_sweeps_at_a_checkpoint_with_the_resume_command(tmp_path):
    """SIGINT to train_ppo.py, and to sweep.py alone (not its workers): exit 130, no traceback, every
    running job at a complete checkpoint and named with its --resume command, queued jobs not started
    (not even the one ProcessPoolExecutor had already handed to a worker)."""
    import signal
    import time

    from ibvs_gym.rl.checkpoint import latest

    cfg_path = tmp_path / "long.yaml"
    cfg_path.write_text(
        dump_config(replace(small_config(tmp_path), total_timesteps=10**7, eval_every=10**7, checkpoint_every=10**7))
    )
    runs = tmp_path / "runs"
    train = _interruptible(
        [
            sys.executable,
            str(ROOT / "agents" / "train_ppo.py"),
            "--config",
            str(cfg_path),
            "--runs-dir",
            str(runs),
            "--no-tensorboard",
        ],
        tmp_path,
    )
    _wait_for(train, lambda: any(runs.glob("PointServo*/learning_curve.csv")))  # written as learn starts
    time.sleep(2.0)
    train.send_signal(signal.SIGINT)
    out, err = train.communicate(timeout=120)
    assert train.returncode == 130 and "Traceback" not in err and "Exception ignored" not in err, err[-2000:]
    (run,) = runs.glob("PointServo*")
    assert f"--resume {run}\n" in err
    assert latest(run / "checkpoints") is not None

    sweep_runs = tmp_path / "sweep"
    sweep = _interruptible(
        [
            sys.executable,
            str(ROOT / "agents" / "sweep.py"),
            "--configs",
            str(cfg_path),
            "--seeds",
            "0",
            "1",
            "2",
            "3",
            "--workers",
            "2",
            "--runs-dir",
            str(sweep_runs),
            "--out",
            str(tmp_path / "res.json"),
        ],
        tmp_path,
    )
    _wait_for(sweep, lambda: len(list(sweep_runs.glob("PointServo*/tb"))) == 2)  # made as learn starts
    time.sleep(2.0)
    sweep.send_signal(signal.SIGINT)
    out, err = sweep.communicate(timeout=120)
    assert sweep.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert out.count("resume with .venv/bin/python agents/train_ppo.py --resume") == 2
    assert "0 jobs finished, 2 stopped at a checkpoint, 2 not started" in out
    stopped = json.loads((tmp_path / "res.json").read_text())
    assert sorted(r["seed"] for r in stopped) == [0, 1] and all(r["interrupted"] for r in stopped)
    for r in stopped:
        assert latest(Path(r["run"]) / "checkpoints") is not None
    assert len(list(sweep_runs.glob("PointServo*"))) == 2


def test_a_sigint_during_learn_is_raised_at_the_next_step_not_where_it_lands(tmp_path, monkeypatch):
    """The SIGINT handler during learn only takes note: the code the signal interrupts (here the rest of
    a callback; in a run, a numba call, which once turned the interrupt into a SystemError) runs to its
    end, and train stops at the next step with a checkpoint, raising Interrupted; a second SIGINT while
    the checkpoint is written is noted only; the caller's handler is back afterwards."""
    import signal

    from ibvs_gym.rl import train as train_mod
    from ibvs_gym.rl.checkpoint import latest

    seen: list[str] = []
    original = train_mod.EvalAgainstIBVS._on_step
    calls = {"n": 0}

    def interrupting(self):
        calls["n"] += 1
        if calls["n"] == 20:
            os.kill(os.getpid(), signal.SIGINT)
            seen.append("after the signal")  # the default handler raises before this line
        return original(self)

    saves = {"n": 0}
    save = train_mod.Checkpoints.save

    def save_interrupted(self):
        saves["n"] += 1
        os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C while the checkpoint is written
        seen.append("saved")
        return save(self)

    monkeypatch.setattr(train_mod.EvalAgainstIBVS, "_on_step", interrupting)
    monkeypatch.setattr(train_mod.Checkpoints, "save", save_interrupted)
    before = signal.getsignal(signal.SIGINT)
    cfg = replace(small_config(tmp_path), total_timesteps=10**6, eval_every=10**6, checkpoint_every=10**6)
    with pytest.raises(train_mod.Interrupted) as stopped:
        train_mod.train(cfg, 0, tmp_path / "runs", progress_bar=False, tensorboard=False)
    assert seen == ["after the signal", "saved"]
    assert calls["n"] == 20  # stopped at the next step: the evaluation's callback was not stepped again
    assert saves["n"] == 1 and stopped.value.checkpointed and latest(stopped.value.run / "checkpoints") is not None
    assert signal.getsignal(signal.SIGINT) is before


def test_a_sigint_while_the_env_is_built_stops_before_anything_is_written(tmp_path, monkeypatch):
    """Ctrl-C while train builds the env (numba compiling, in a first run) is noted and raised once the env is
    built: the build runs to its end, no run folder is written, and it is a KeyboardInterrupt, not Interrupted
    (there is no checkpoint to resume from)."""
    import signal

    from ibvs_gym.rl import train as train_mod

    built = []
    make = train_mod.make_training_env

    def interrupted_build(cfg):
        os.kill(os.getpid(), signal.SIGINT)
        built.append(make(cfg))  # the default handler raises before the env is made
        return built[-1]

    monkeypatch.setattr(train_mod, "make_training_env", interrupted_build)
    runs = tmp_path / "runs"
    with pytest.raises(KeyboardInterrupt) as stopped:
        train_mod.train(small_config(tmp_path), 0, runs, progress_bar=False, tensorboard=False)
    assert not isinstance(stopped.value, train_mod.Interrupted)
    assert len(built) == 1 and not runs.exists()
    built[0].close()


def test_an_interrupt_before_training_counts_as_not_started(monkeypatch):
    """Ctrl-C while a worker still builds its env and model (before model.learn, where train turns it
    into Interrupted) leaves no checkpoint: the job is reported as not started, not as a traceback."""
    from ibvs_gym.rl import sweep as sweep_mod

    def early(job):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_mod, "_train_and_evaluate", early)
    job = sweep_mod.Job("configs/ppo.yaml", "ibvs_gym/PointServo-v0", 0, "runs")
    assert sweep_mod.run_job(job) == {"config": "configs/ppo.yaml", "seed": 0, "not_started": True}
    assert sweep_mod._busy is False


def test_restart_points_keep_every_training_reset_inside_the_training_band(tmp_path, monkeypatch):
    """After a checkpoint at step N the run reseeds its sub-envs; at N = 1, 2 and 30 million steps every
    sub-env's reset seed stays below the test band (10**6), where ``seed + N`` entered the test and
    validation bands. The seed depends on (seed, N) only, so a resumed run draws the same episodes."""
    from ibvs_gym.rl.checkpoint import TRAIN_SEED_BAND, restart_point, restart_seed
    from ibvs_gym.rl.train import VALIDATION_SEED, build_model, make_training_env

    assert TRAIN_SEED_BAND == 10**6 and VALIDATION_SEED == 2 * 10**6
    seen = []
    original = PointServoVectorEnv.reset

    def reset(self, *, seed=None, options=None):
        seen.append(seed)
        return original(self, seed=seed, options=options)

    monkeypatch.setattr(PointServoVectorEnv, "reset", reset)
    cfg = small_config(tmp_path)
    model = build_model(cfg, 899_999, make_training_env(cfg), None)
    for step in (10**6, 2 * 10**6, 3 * 10**7):
        seen.clear()
        model.num_timesteps = step
        restart_point(model, 899_999)
        (seeds,) = seen
        seeds = np.atleast_1d(seeds)
        assert len(seeds) == cfg.ppo.n_envs and 0 <= seeds.min() and seeds.max() < TRAIN_SEED_BAND, (step, seeds)
        assert seeds[0] == restart_seed(899_999, step, cfg.ppo.n_envs)
    draws = {restart_seed(0, step, 512) for step in range(0, 10**8, 10**5)}
    assert len(draws) == 1000 and max(draws) + 511 < TRAIN_SEED_BAND
    with pytest.raises(ValueError, match="step"):
        restart_seed(0, -1, 8)


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        (("ret_rms", "var"), [-1.0], "ret_rms['var']"),
        (("ret_rms", "count"), 0.0, "ret_rms['count']"),
        (("step",), 10**30, "step"),
        (("step",), "10", "step"),
        (("n_updates",), -1, "n_updates"),
        (("curve",), ["x"], "curve[0]"),
        (("curve",), [{"timesteps": 1}], "curve[0]"),
        (("wall_s",), float("nan"), "wall_s"),
        (("adam_state_keys",), {"0": ["exp_avg", "nope"]}, "'nope'"),
        (("policy", "net_arch"), [4096] * 400, "net_arch"),
    ],
)
def test_a_crafted_checkpoint_state_is_refused_naming_the_field(tmp_path, path, value, field):
    """read_checkpoint checks what restore and a resumed run use: a reward-normalisation variance of -1
    made the resumed run NaN later, a step of 10**30 failed inside seeding, a curve row "x" with
    "dictionary update sequence"."""
    import re

    from ibvs_gym.rl.checkpoint import latest, read_checkpoint, save_checkpoint
    from ibvs_gym.rl.train import build_model, make_training_env

    cfg = small_config(tmp_path)
    model = build_model(cfg, 0, make_training_env(cfg), None)
    model.learn(256)  # Adam has state now
    curve = [{"timesteps": 256, "wall_s": 1.0, "success": 0.5, "median_pixel_error": 3.0, "ibvs_success": 1.0}]
    save_checkpoint(tmp_path / "ck", model, curve, 1.0)
    weights, state_path = latest(tmp_path / "ck")
    _, state = read_checkpoint(weights, state_path)  # the good one reads
    assert state["step"] == model.num_timesteps
    target = state
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    state_path.write_text(json.dumps(state))
    with pytest.raises(ValueError, match=re.escape(field)):
        read_checkpoint(weights, state_path)


def test_a_policy_tensor_with_nan_in_a_checkpoint_is_refused(tmp_path):
    from safetensors.torch import load_file, save_file

    from ibvs_gym.rl.checkpoint import latest, read_checkpoint, save_checkpoint
    from ibvs_gym.rl.train import build_model, make_training_env

    cfg = small_config(tmp_path)
    model = build_model(cfg, 0, make_training_env(cfg), None)
    save_checkpoint(tmp_path / "ck", model, [], 0.0)
    weights, state_path = latest(tmp_path / "ck")
    tensors = load_file(weights)
    tensors["policy.log_std"][0] = float("nan")
    save_file(tensors, weights)
    with pytest.raises(ValueError, match=r"'policy\.log_std' holds NaN"):
        read_checkpoint(weights, state_path)


@pytest.mark.parametrize("text", ["abc", "-1", "", "1e3", "99999999"])
def test_a_run_folder_with_a_bad_seed_file_is_refused_naming_it(tmp_path, text):
    from ibvs_gym.rl.train import train

    (tmp_path / "config.yaml").write_text(dump_config(small_config(tmp_path)))
    (tmp_path / "seed.txt").write_text(text)
    with pytest.raises(ValueError, match=r"seed\.txt: the seed must be an integer"):
        train(small_config(tmp_path), 0, tmp_path, resume=tmp_path)


def _sweep_process(args, log):
    """agents/sweep.py in a process of its own, its output in the file ``log`` (not a pipe: an orphaned
    worker would hold a pipe open, and reading it would wait for that worker)."""
    cmd = [sys.executable, str(ROOT / "agents" / "sweep.py"), "--progress-every", "1000", *args]
    with open(log, "w") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def _children(pid):
    """The pids of a process's children (Linux /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _runs_of(folder):
    return sorted(p for p in folder.iterdir() if not p.name.startswith(".")) if folder.exists() else []


def _last_step(run):
    last = run / "checkpoints" / "last.json"
    return json.loads(last.read_text())["step"] if last.exists() else 0


@pytest.mark.slow
def test_a_sweep_killed_or_losing_a_worker_resumes_without_losing_or_duplicating_a_run(tmp_path):
    """SIGKILL the sweep (its workers die with it), and in a second sweep one worker: each time the same
    sweep run again with --resume finishes every job, reuses the finished ones, keeps one run folder per
    job, and ends with the weights and results of an uninterrupted sweep."""
    import signal
    import time

    import torch

    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(dump_config(small_config(tmp_path, total=1536)))
    common = ["--configs", str(cfg_path), "--seeds", "3", "4", "--workers", "2", "--eval-episodes", "8"]

    def run_sweep(name, *extra):
        log = tmp_path / f"{name}-{len(extra)}.log"
        proc = _sweep_process(
            [*common, "--runs-dir", str(tmp_path / name), "--out", str(tmp_path / f"{name}.json"), *extra], log
        )
        proc.wait(timeout=600)
        return proc.returncode, log.read_text(), log.read_text()

    code, _, err = run_sweep("ref")
    assert code == 0, err[-2000:]
    reference = {r["seed"]: r for r in json.loads((tmp_path / "ref.json").read_text())}

    def wait(condition, proc, what):
        t0 = time.monotonic()
        while not condition():
            assert proc.poll() is None, f"the sweep ended before {what}"
            assert time.monotonic() - t0 < 300, f"never reached: {what}"
            time.sleep(0.05)

    def check(name):
        runs = _runs_of(tmp_path / name)
        assert len(runs) == 2, runs  # one folder per job: nothing duplicated
        results = {r["seed"]: r for r in json.loads((tmp_path / f"{name}.json").read_text())}
        assert sorted(results) == [3, 4]  # nothing lost
        for seed, r in results.items():
            ref = reference[seed]
            assert (r["success"], r["timesteps"]) == (ref["success"], ref["timesteps"])
            mine, theirs = _final_state(Path(r["run"])), _final_state(Path(ref["run"]))
            assert mine[0] == theirs[0] and set(mine[1]) == set(theirs[1])
            for k in mine[1]:
                assert torch.equal(mine[1][k], theirs[1][k]), (seed, k)
        return results

    # 1. the sweep itself, once both runs hold a checkpoint
    proc = _sweep_process(
        [*common, "--runs-dir", str(tmp_path / "killed"), "--out", str(tmp_path / "killed.json")],
        tmp_path / "killed.log",
    )
    wait(
        lambda: len(runs := _runs_of(tmp_path / "killed")) == 2 and all(_last_step(r) >= 512 for r in runs),
        proc,
        "a checkpoint in both runs",
    )
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)
    alive = [
        w for w in workers if Path(f"/proc/{w}").exists() and "zombie" not in Path(f"/proc/{w}/status").read_text()
    ]
    for w in alive:  # kill them anyway, so that a failure here leaves no orphan behind
        os.kill(w, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived the killed sweep"
    steps = [_last_step(r) for r in _runs_of(tmp_path / "killed")]
    time.sleep(2.0)
    assert [_last_step(r) for r in _runs_of(tmp_path / "killed")] == steps  # no orphan trains on
    assert all(s < 1536 for s in steps) and not (tmp_path / "killed.json").exists()
    code, out, err = run_sweep("killed", "--resume")
    assert code == 0, err[-2000:]
    check("killed")

    # 2. one worker, after the other job has finished: the sweep says so and keeps the finished result
    proc = _sweep_process(
        [*common, "--runs-dir", str(tmp_path / "broken"), "--out", str(tmp_path / "broken.json"), "--workers", "1"],
        tmp_path / "broken.log",
    )
    wait(
        lambda: len(runs := _runs_of(tmp_path / "broken")) == 2 and _last_step(runs[-1]) >= 512,
        proc,
        "the second job's first checkpoint",
    )
    (worker,) = [w for w in _children(proc.pid) if "spawn_main" in Path(f"/proc/{w}/cmdline").read_text()]

    os.kill(worker, signal.SIGKILL)
    proc.wait(timeout=120)
    err = (tmp_path / "broken.log").read_text()
    assert proc.returncode == 1 and "run the same sweep again with --resume" in err, err[-2000:]
    partial = json.loads((tmp_path / "broken.json").read_text())
    assert [r["seed"] for r in partial] == [3]  # the finished job, kept
    finished = Path(partial[0]["run"])
    code, out, err = run_sweep("broken", "--resume")
    assert code == 0, err[-2000:]
    results = check("broken")
    assert results[3].get("reused") and Path(results[3]["run"]) == finished and "finished before, reused" in out


def test_a_tracking_tier_of_a_mixture_trains_without_ending_on_success():
    from ibvs_gym.envs import PointTrackingVectorEnv
    from ibvs_gym.rl.train import make_training_env

    cfg = config_from_dict(
        "ibvs_gym/PointServo-v0", {"tiers": {"nominal": 1, "tracking_noisy": 1, "relief_noisy": 1}, "ppo": SMALL}
    )
    parts = make_training_env(cfg).venv.venv.parts
    kinds = [type(p.venv) for p in parts]
    assert kinds == [PointServoVectorEnv, PointTrackingVectorEnv, PointServoVectorEnv]
    assert [p.venv.config.tier.name for p in parts] == ["nominal", "tracking_noisy", "relief_noisy"]
    assert sum(p.num_envs for p in parts) == SMALL["n_envs"]


def test_the_progress_bar_stops_at_its_total():
    """PPO's last rollout passes the budget (512 envs, 1,000 steps: 1,536 collected); the bar ends at 1,000."""
    import io
    from types import SimpleNamespace

    from tqdm import tqdm

    from ibvs_gym.rl.train import ProgressBar

    bar = ProgressBar()
    bar.pbar = tqdm(total=1000, file=io.StringIO())
    bar.model = SimpleNamespace(get_env=lambda: SimpleNamespace(num_envs=512))
    counts = []
    for _ in range(3):
        assert bar._on_step() is True
        counts.append(bar.pbar.n)
    assert counts == [512, 1000, 1000]
