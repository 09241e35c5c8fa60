"""PPO training on the native vector env: run folders, checkpoints, resume, evaluation against IBVS.

A run folder ``{env}__{algo}__{seed}__{time}`` holds ``config.yaml`` (the resolved config),
``command.txt``, ``git_commit.txt``, ``seed.txt``, ``learning_curve.csv`` (success on the fixed
validation set next to the IBVS baseline's), TensorBoard logs in ``tb/``, and ``checkpoints/`` with
``step_N.zip`` (model, optimizer and step count) and ``step_N_vecnormalize.pkl`` (reward
normalization statistics). Every file is written to a temporary name and renamed, and
``checkpoints/last.json`` names the newest complete checkpoint, so an interrupt never leaves half a
checkpoint behind and ``resume`` continues from the last complete one.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

from ibvs_gym import baselines
from ibvs_gym._io import git_commit, write_atomic, write_text
from ibvs_gym.envs.sb3 import SB3VecEnvAdapter
from ibvs_gym.envs.vector import PointServoVectorEnv, PointTrackingVectorEnv
from ibvs_gym.evaluation import evaluate
from ibvs_gym.rl.config import TrainConfig, dump_config
from ibvs_gym.rl.features import ErrorGainPolicy, FeatureErrorExtractor
from ibvs_gym.rl.mixture import ConcatVecEnv
from ibvs_gym.rl.residual import ResidualPolicy, ResidualVecEnv

#: The validation episodes of the evaluation callback: seeds VALIDATION_SEED + i. Training seeds stay
#: below 10**6 and the benchmark's test episodes use 10**6 + i, so the three sets never meet.
VALIDATION_SEED = 2 * 10**6
MAX_TRAIN_SEED = 10**6 - 10**5


def vector_env_class(env_id: str) -> type[PointServoVectorEnv]:
    classes = {"ibvs_gym/PointServo-v0": PointServoVectorEnv, "ibvs_gym/PointTracking-v0": PointTrackingVectorEnv}
    if env_id not in classes:
        raise ValueError(f"env_id must be one of {sorted(classes)} (the natively batched envs), got {env_id!r}")
    return classes[env_id]


def make_training_env(cfg: TrainConfig) -> VecNormalize:
    """The native vector env (or a mixture of tiers) as an SB3 VecEnv, monitored, residual if asked,
    reward-normalized."""
    cls = vector_env_class(cfg.env_id)
    if cfg.tiers:
        total = sum(cfg.tiers.values())
        counts = [max(1, round(cfg.ppo.n_envs * share / total)) for share in cfg.tiers.values()]
        counts[0] += cfg.ppo.n_envs - sum(counts)  # the first tier takes the rounding
        parts = [
            SB3VecEnvAdapter(cls(k, tier=tier, **cfg.env_kwargs)) for tier, k in zip(cfg.tiers, counts, strict=True)
        ]
        base: VecEnv = ConcatVecEnv(parts)
    else:
        base = SB3VecEnvAdapter(cls(cfg.ppo.n_envs, **cfg.env_kwargs))
    venv: VecEnv = VecMonitor(base)
    if cfg.residual:
        venv = ResidualVecEnv(venv, cfg.residual_scale, cfg.env_kwargs)
    return VecNormalize(
        venv, norm_obs=False, norm_reward=cfg.ppo.normalize_reward, gamma=cfg.ppo.gamma, clip_reward=10.0
    )


def learning_rate(p: Any) -> float | Callable[[float], float]:
    """The constant rate, or a linear decay to 0 over SB3's progress_remaining (1 -> 0)."""
    if p.learning_rate_schedule == "constant":
        return p.learning_rate
    lr = p.learning_rate
    return lambda progress_remaining: lr * progress_remaining


def predictor(model: PPO, cfg: TrainConfig) -> Any:
    """What the benchmark evaluates: the model itself, or IBVS plus the model's residual."""
    return ResidualPolicy(model, cfg.residual_scale, cfg.env_kwargs) if cfg.residual else model


def run_name(cfg: TrainConfig, seed: int) -> str:
    algo = ("residual_ppo" if cfg.residual else "ppo") + ("_mixed" if cfg.tiers else "")
    return f"{cfg.env_id.split('/')[-1]}__{algo}__{seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def new_folder(path: Path) -> Path:
    """Create ``path``, or ``path-2``, ``path-3``, ... if two runs start in the same second."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for k in range(1, 1000):
        candidate = path if k == 1 else path.with_name(f"{path.name}-{k}")
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            continue
    raise FileExistsError(f"{path}: too many runs with this name")


class Checkpoints(BaseCallback):
    """Every ``every`` steps (and at the end): the model and the VecNormalize statistics, atomically,
    then ``last.json``. Keeps the newest ``keep`` checkpoints."""

    def __init__(self, folder: Path, every: int, keep: int = 3) -> None:
        super().__init__()
        self.folder, self.every, self.keep = folder, every, keep
        self._next = every

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self.save()
            self._next += self.every
        return True

    def save(self) -> Path:
        step = self.model.num_timesteps
        model_path = self.folder / f"step_{step}.zip"
        stats_path = self.folder / f"step_{step}_vecnormalize.pkl"
        write_atomic(model_path, lambda tmp: self.model.save(tmp))
        env = self.model.get_env()
        assert isinstance(env, VecNormalize)
        write_atomic(stats_path, lambda tmp: env.save(tmp))
        write_text(self.folder / "last.json", json.dumps({"step": step, "model": model_path.name,
                                                          "vecnormalize": stats_path.name}))  # fmt: skip
        old = sorted(self.folder.glob("step_*.zip"), key=lambda p: int(p.stem.split("_")[1]))[: -self.keep]
        for p in old:
            p.unlink(missing_ok=True)
            (self.folder / f"{p.stem}_vecnormalize.pkl").unlink(missing_ok=True)
        return model_path


class EvalAgainstIBVS(BaseCallback):
    """Every ``every`` steps: success on the fixed validation set (nominal tier), logged next to the
    IBVS baseline's success on the same episodes, and appended to ``learning_curve.csv``."""

    def __init__(self, cfg: TrainConfig, curve: Path, every: int, episodes: int) -> None:
        super().__init__()
        self.cfg, self.curve, self.every, self.episodes = cfg, curve, every, episodes
        self._next = every
        self.ibvs_success = float("nan")

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every
        venv = vector_env_class(self.cfg.env_id)(1, **self.cfg.env_kwargs)
        ibvs = baselines.policy("IBVS current", venv)
        self.ibvs_success = self._success(ibvs)
        if not self.curve.exists():
            write_text(self.curve, "timesteps,wall_s,success,median_pixel_error,ibvs_success\n")
        self._t0 = time.perf_counter()

    def _success(self, policy: Any) -> float:
        recs = evaluate(policy, "eval", "nominal", self.episodes, VALIDATION_SEED, env_kwargs=self.cfg.env_kwargs)
        self._last_error = float(np.median([r.final_pixel_error for r in recs]))
        return float(np.mean([r.success for r in recs]))

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self.evaluate_now()
            self._next += self.every
        return True

    def evaluate_now(self) -> float:
        success = self._success(predictor(self.model, self.cfg))
        self.logger.record("eval/success_rate", success)
        self.logger.record("eval/median_pixel_error", self._last_error)
        self.logger.record("eval/ibvs_success_rate", self.ibvs_success)
        row = f"{self.num_timesteps},{time.perf_counter() - self._t0:.1f},{success:.4f},{self._last_error:.4f},"
        write_text(self.curve, self.curve.read_text() + row + f"{self.ibvs_success:.4f}\n")
        return success


def train(
    cfg: TrainConfig,
    seed: int,
    runs_dir: Path = Path("runs"),
    *,
    resume: Path | None = None,
    progress_bar: bool = True,
    tensorboard: bool = True,
    argv: list[str] | None = None,
) -> Path:
    """Train (or resume) one run; returns its folder.

    Args:
        cfg: the training configuration.
        seed: the training seed (0 <= seed < MAX_TRAIN_SEED); sub-env i starts from seed + i.
        runs_dir: where new run folders go.
        resume: an existing run folder to continue from its last complete checkpoint (its own
            config.yaml and seed are then used; ``cfg`` and ``seed`` must match them).
        progress_bar: SB3's progress bar (tqdm and rich).
        tensorboard: TensorBoard logging into the run's ``tb/``.
        argv: the command line to record (default sys.argv).
    """
    if not (0 <= seed < MAX_TRAIN_SEED):
        raise ValueError(f"seed must be in [0, {MAX_TRAIN_SEED}) so training never meets evaluation seeds, got {seed}")
    torch.set_num_threads(1)
    if resume is None:
        run = new_folder(runs_dir / run_name(cfg, seed))
        write_text(run / "config.yaml", dump_config(cfg))
        write_text(run / "command.txt", shlex.join(argv if argv is not None else sys.argv) + "\n")
        write_text(run / "git_commit.txt", git_commit() + "\n")
        write_text(run / "seed.txt", f"{seed}\n")
    else:
        run = Path(resume)
        recorded = int((run / "seed.txt").read_text())
        if recorded != seed:
            raise ValueError(f"resume: the run {run} was trained with seed {recorded}, not {seed}")
    ckpt_dir = run / "checkpoints"
    venv = make_training_env(cfg)
    if resume is not None and (ckpt_dir / "last.json").exists():
        last = json.loads((ckpt_dir / "last.json").read_text())
        venv = VecNormalize.load(str(ckpt_dir / last["vecnormalize"]), venv.venv)
        model = PPO.load(ckpt_dir / last["model"], env=venv, device="cpu")
        model.set_random_seed(seed + last["step"])
        if tensorboard:
            model.tensorboard_log = str(run / "tb")
    else:
        p = cfg.ppo
        model = PPO(
            ErrorGainPolicy if p.policy == "error_gain" else "MlpPolicy", venv, n_steps=p.n_steps,
            batch_size=p.batch_size, n_epochs=p.n_epochs,
            learning_rate=learning_rate(p), gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
            ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm, seed=seed, device="cpu",
            tensorboard_log=str(run / "tb") if tensorboard else None,
            policy_kwargs={
                "net_arch": list(p.net_arch), "log_std_init": p.log_std_init,
                "features_extractor_class": FeatureErrorExtractor,
                "features_extractor_kwargs": {"error_scale": p.error_scale},
            },
        )  # fmt: skip
    checkpoints = Checkpoints(ckpt_dir, cfg.checkpoint_every)
    evaluation = EvalAgainstIBVS(cfg, run / "learning_curve.csv", cfg.eval_every, cfg.eval_episodes)
    remaining = cfg.total_timesteps - model.num_timesteps
    checkpoints.model = model
    if remaining > 0:
        try:
            model.learn(remaining, callback=[checkpoints, evaluation], reset_num_timesteps=False,
                        progress_bar=progress_bar, tb_log_name="ppo")  # fmt: skip
        except KeyboardInterrupt:
            checkpoints.save()  # a complete checkpoint at the step reached; --resume goes on from it
            raise
    if not (ckpt_dir / f"step_{model.num_timesteps}.zip").exists():
        checkpoints.save()
    return run


def load_run_config(run: Path) -> tuple[TrainConfig, int]:
    """The resolved config and the seed recorded in a run folder."""
    import yaml

    from ibvs_gym.rl.config import load_config

    env_id = next(iter(yaml.safe_load((run / "config.yaml").read_text())))
    return load_config(run / "config.yaml", env_id), int((run / "seed.txt").read_text())


def load_run(run: Path, step: int | None = None) -> tuple[PPO, TrainConfig]:
    """The model of a run's last (or given) checkpoint, with its config."""
    cfg, _ = load_run_config(run)
    ckpt = run / "checkpoints"
    name = f"step_{step}.zip" if step is not None else json.loads((ckpt / "last.json").read_text())["model"]
    return PPO.load(ckpt / name, device="cpu"), cfg
