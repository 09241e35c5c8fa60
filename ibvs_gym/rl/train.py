"""PPO, recurrent PPO and SAC training on the native vector env (what a run builds: ``ibvs_gym.rl.models``):
run folders, checkpoints, resume, evaluation against IBVS.

A run folder ``{env}__{algo}__{seed}__{time}`` holds ``config.yaml`` (the resolved config),
``command.txt``, ``git_commit.txt``, ``seed.txt``, ``learning_curve.csv`` (success on the fixed
validation set next to the IBVS baseline's, one row per evaluation step, ``wall_s`` cumulative over
resumes), TensorBoard logs in ``tb/``, and ``checkpoints/`` (``ibvs_gym.rl.checkpoint``: tensors and
JSON, nothing pickled). The folder appears whole (its metadata is written into a temporary folder
that is then renamed), only after the configuration has been checked by building the env and the
model. Checkpoints are restart points, so ``resume`` from a kill at any moment continues from the last
complete checkpoint and computes what the uninterrupted run computes: the same weights, the same
curve rows (the curve up to the checkpoint is restored from it, later rows recomputed).
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback

from ibvs_gym import baselines
from ibvs_gym._io import default_mode, git_commit, write_text
from ibvs_gym.evaluation import evaluate
from ibvs_gym.rl.checkpoint import latest, read_checkpoint, restart_point, restore, save_checkpoint
from ibvs_gym.rl.config import CONTACT_ENV, PIXEL_ENV, SET_ENV, TrainConfig, dump_config
from ibvs_gym.rl.imitation import Imitation
from ibvs_gym.rl.models import (  # what a run builds (build_model, predictor, ...: also reached from here)
    build_model,
    evaluation_env_id,
    make_training_env,
    predictor,
    vector_env_class,
)

#: The validation episodes of the evaluation callback: seeds VALIDATION_SEED + i. Training seeds stay
#: below 10**6 and the benchmark's test episodes use 10**6 + i, so the three sets never meet.
VALIDATION_SEED = 2 * 10**6
MAX_TRAIN_SEED = 10**6 - 10**5


def run_name(cfg: TrainConfig, seed: int) -> str:
    algo = ("residual_" if cfg.residual else "") + cfg.algo + ("_mixed" if cfg.tiers else "")
    if cfg.imitation is not None:  # DAgger alone, or DAgger then PPO
        rest = algo.removeprefix("recurrent_").removeprefix("ppo")
        algo = "dagger" + ("" if cfg.imitation.timesteps >= cfg.total_timesteps else "_ppo") + rest
        algo += "_recurrent" if cfg.algo == "recurrent_ppo" else ""
    algo += f"_frames{cfg.hyper.frames}" if cfg.hyper.frames > 1 else ""
    return f"{cfg.env_id.split('/')[-1]}__{algo}__{seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def publish_folder(stage: Path, path: Path) -> Path:
    """Rename the prepared folder ``stage`` to ``path``, or ``path-2``, ``path-3``, ... if taken."""
    for k in range(1, 1000):
        candidate = path if k == 1 else path.with_name(f"{path.name}-{k}")
        if candidate.exists():
            continue
        try:
            stage.rename(candidate)
            return candidate
        except OSError:
            if candidate.exists():
                continue
            raise
    raise FileExistsError(f"{path}: too many runs with this name")


class Checkpoints(BaseCallback):
    """A checkpoint (``ibvs_gym.rl.checkpoint``) at the first rollout boundary after every ``every``
    steps, then a restart point; the newest ``keep`` checkpoints are kept."""

    def __init__(self, folder: Path, every: int, seed: int, curve: EvalAgainstIBVS, keep: int = 3) -> None:
        super().__init__()
        self.folder, self.every, self.seed, self.curve, self.keep = folder, every, seed, curve, keep
        self._next = every

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next:
            self.save()
            restart_point(self.model, self.seed)
            self._next = (self.num_timesteps // self.every + 1) * self.every

    def save(self) -> Path:
        path = save_checkpoint(self.folder, self.model, self.curve.rows, self.curve.wall_s())
        steps = sorted(int(p.stem.split("_")[1]) for p in self.folder.glob("step_*.json"))
        for old in steps[: -self.keep]:
            for suffix in (".safetensors", ".json"):
                (self.folder / f"step_{old}{suffix}").unlink(missing_ok=True)
        return path


def validation(policy: Any, cfg: TrainConfig, episodes: int) -> list[Any]:
    """``policy``'s records on the config's validation episodes (seeds VALIDATION_SEED + i of its validation
    tier): ``evaluation.evaluate``'s, or ``contact_evaluation.evaluate_contact``'s on ImpedanceServo-v0."""
    if cfg.env_id == CONTACT_ENV:
        from ibvs_gym.contact_evaluation import evaluate_contact

        kwargs = {k: v for k, v in cfg.env_kwargs.items() if k != "tier"}
        return evaluate_contact(policy, "eval", cfg.validation_tier, episodes, VALIDATION_SEED, env_kwargs=kwargs)
    return evaluate(
        policy,
        "eval",
        cfg.validation_tier,
        episodes,
        VALIDATION_SEED,
        env_kwargs=cfg.env_kwargs,
        env_id=evaluation_env_id(cfg.env_id),
    )


def reference_policy(cfg: TrainConfig) -> Any:
    """The validation's reference law: IBVS current on the env's observation (on KeypointServo's RANSAC inliers),
    the photometric law on KeypointServoImages' images, the vision-impedance law tuned on the validation tier on
    ImpedanceServo-v0."""
    if cfg.env_id == CONTACT_ENV:
        from ibvs_gym import contact_evaluation

        return contact_evaluation.tuned_law(contact_evaluation.env_limits(cfg.env_kwargs), cfg.validation_tier)
    venv = vector_env_class(cfg.env_id)(1, **cfg.env_kwargs)
    reference = {SET_ENV: "keypoint IBVS current (depth prior)", PIXEL_ENV: "photometric VS (Levenberg-Marquardt)"}
    try:
        return baselines.policy(reference.get(cfg.env_id, "IBVS current"), venv)
    finally:
        venv.close()  # the policy keeps the env's spaces and limits, not the env (a renderer, for some)


class EvalAgainstIBVS(BaseCallback):
    """Every ``every`` steps: success on the fixed validation set (the config's validation tier), logged next to the
    IBVS baseline's success on the same episodes; the rows are kept (``rows``, restored on resume) and
    ``learning_curve.csv`` is rewritten whole at each one."""

    HEADER = "timesteps,wall_s,success,median_pixel_error,ibvs_success\n"

    def __init__(self, cfg: TrainConfig, curve: Path, every: int, episodes: int) -> None:
        super().__init__()
        self.cfg, self.curve, self.every, self.episodes = cfg, curve, every, episodes
        self._next = every
        self.ibvs_success = float("nan")
        self.rows: list[dict[str, Any]] = []
        self.wall_offset = 0.0
        self._t0 = time.perf_counter()

    def wall_s(self) -> float:
        """Training wall time so far, s, summed over the run's resumes."""
        return self.wall_offset + time.perf_counter() - self._t0

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every
        self.ibvs_success = self._success(reference_policy(self.cfg))
        self._t0 = time.perf_counter()
        self._write()

    def _success(self, policy: Any) -> float:
        recs = validation(policy, self.cfg, self.episodes)
        self._last_error = float(np.median([r.final_pixel_error for r in recs]))
        return float(np.mean([r.success for r in recs]))

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self.evaluate_now()
            self._next = (self.num_timesteps // self.every + 1) * self.every
        return True

    def evaluate_now(self) -> float:
        success = self._success(predictor(self.model, self.cfg))
        self.logger.record("eval/success_rate", success)
        self.logger.record("eval/median_pixel_error", self._last_error)
        self.logger.record("eval/ibvs_success_rate", self.ibvs_success)
        self.rows.append(
            {
                "timesteps": int(self.num_timesteps),
                "wall_s": round(self.wall_s(), 1),
                "success": round(success, 4),
                "median_pixel_error": round(self._last_error, 4),
                "ibvs_success": round(self.ibvs_success, 4),
            }
        )
        self._write()
        return success

    def _write(self) -> None:
        lines = [
            ",".join(
                f"{r[k]}" if k == "timesteps" else f"{r[k]:.{1 if k == 'wall_s' else 4}f}"
                for k in self.HEADER.strip().split(",")
            )
            for r in self.rows
        ]
        write_text(self.curve, self.HEADER + "".join(line + "\n" for line in lines))


class StopAtStep(BaseCallback):
    """Ctrl-C during ``learn`` stops it at the next env step: the SIGINT handler only takes note, and this
    callback raises the KeyboardInterrupt from its own Python code. Raised by the handler wherever the main
    thread was, the interrupt could land inside a compiled call that mangles it (numba's dispatcher, in
    ``se3.exp`` during a rollout, turned one into a SystemError), and a second Ctrl-C could break the
    checkpoint being written; here both are noted only. The imitation steps this callback too."""

    def __init__(self) -> None:
        super().__init__()
        self.pending = False

    def request(self, signum: int, frame: Any) -> None:
        self.pending = True

    def check(self) -> None:
        """Raise the noted interrupt here (between the steps that build a run)."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def _on_step(self) -> bool:
        self.check()
        return True


@contextlib.contextmanager
def _sigint_noted(stop: StopAtStep) -> Iterator[None]:
    """SIGINT only notes an interrupt in ``stop`` within the block (from the main thread: signal handlers can only
    be set there, and a Ray task or a thread keeps its own); the caller's handler is back afterwards."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, stop.request) if main else None
    try:
        yield
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


class ProgressBar(ProgressBarCallback):
    """SB3's progress bar, whose count stops at its total: PPO collects whole rollouts, so its last one passes
    the budget, and SB3's own bar then ends at, e.g., 311,296 / 300,000."""

    def _on_step(self) -> bool:
        self.pbar.update(max(0, min(self.training_env.num_envs, self.pbar.total - self.pbar.n)))
        return True


class ProgressLines(BaseCallback):
    """One line on stderr when training starts and then every ``every`` seconds: the run, the steps done
    of the total, the elapsed and the estimated remaining time, the last validation success. For jobs
    without a terminal of their own (sweep workers, Ray tasks), where a progress bar would garble."""

    def __init__(self, run: Path, total: int, every: float, curve: EvalAgainstIBVS) -> None:
        super().__init__()
        self.run, self.total, self.every, self.curve = run, total, every, curve
        self._t0 = self._last = 0.0
        self._start = 0

    def _write(self, text: str) -> None:
        sys.stderr.write(f"{self.run.name}: {text}\n")
        sys.stderr.flush()

    def _on_training_start(self) -> None:
        self._t0 = self._last = time.perf_counter()
        self._start = self.num_timesteps
        self._write(f"training from step {self.num_timesteps:,} to {self.total:,} (run folder {self.run})")

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if now - self._last >= self.every:
            self._last = now
            done, elapsed = self.num_timesteps - self._start, now - self._t0
            eta = elapsed * max(self.total - self.num_timesteps, 0) / max(done, 1)
            last = self.curve.rows[-1]["success"] if self.curve.rows else None
            self._write(
                f"{self.num_timesteps:,}/{self.total:,} steps ({100 * self.num_timesteps / self.total:.0f} %), "
                f"{elapsed:.0f} s, about {eta:.0f} s left"
                + ("" if last is None else f", last validation success {100 * last:.1f} %")
            )
        return True


def _remove_stale_temporaries(run: Path) -> None:
    """Temporary files of interrupted atomic writes (``.NAME.XXXX``) in the run and its checkpoints."""
    for folder in (run, run / "checkpoints"):
        if folder.is_dir():
            for p in folder.iterdir():
                if p.is_file() and p.name.startswith("."):
                    p.unlink(missing_ok=True)


def train(
    cfg: TrainConfig,
    seed: int,
    runs_dir: Path = Path("runs"),
    *,
    resume: Path | None = None,
    progress_bar: bool = True,
    progress_every: float | None = None,
    tensorboard: bool = True,
    argv: list[str] | None = None,
) -> Path:
    """Train (or resume) one run; returns its folder.

    Args:
        cfg: the training configuration.
        seed: the training seed (0 <= seed < MAX_TRAIN_SEED); sub-env i starts from seed + i.
        runs_dir: where new run folders go.
        resume: an existing run folder to continue from its last complete checkpoint (its own
            config.yaml and seed are then used; ``seed`` must match it). A folder without a complete
            checkpoint starts again from step 0.
        progress_bar: SB3's progress bar (tqdm and rich).
        progress_every: seconds between one-line progress reports on stderr (``ProgressLines``); None: none.
        tensorboard: TensorBoard logging into the run's ``tb/``.
        argv: the command line to record (default sys.argv).

    Ctrl-C (SIGINT, in the main thread) is taken where the run can stop: before anything is written or before
    learning begins, a KeyboardInterrupt; during learning, at the next env step, ``Interrupted`` with the run
    folder, which then holds a complete checkpoint unless the imitation was stopped (``Interrupted.checkpointed``;
    ``StopAtStep``).
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or not (0 <= seed < MAX_TRAIN_SEED):
        raise ValueError(
            f"seed must be an integer in [0, {MAX_TRAIN_SEED}) so training never meets evaluation seeds, got {seed!r}"
        )
    torch.set_num_threads(1)
    if resume is not None:
        resume = Path(resume)
        for name in ("config.yaml", "seed.txt"):
            if not (resume / name).is_file():
                raise ValueError(f"resume: {resume} is not a run folder (no {name})")
        recorded = read_seed(resume)
        if recorded != seed:
            raise ValueError(f"resume: the run {resume} was trained with seed {recorded}, not {seed}")
    # Ctrl-C from here on is noted, and raised where the build can stop (before anything is written, and before
    # learning) or at the next env step (StopAtStep)
    stop = StopAtStep()
    with _sigint_noted(stop):
        return _build_and_learn(cfg, seed, runs_dir, resume, progress_bar, progress_every, tensorboard, argv, stop)


def _build_and_learn(
    cfg: TrainConfig,
    seed: int,
    runs_dir: Path,
    resume: Path | None,
    progress_bar: bool,
    progress_every: float | None,
    tensorboard: bool,
    argv: list[str] | None,
    stop: StopAtStep,
) -> Path:
    """``train``'s work once its arguments are checked, ``stop`` taking the interrupts."""
    # everything is built, so every argument is checked, before anything is written
    venv = make_training_env(cfg)
    stop.check()
    if resume is None:
        runs_dir.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(dir=runs_dir, prefix=".new-run-"))
        write_text(stage / "config.yaml", dump_config(cfg))
        write_text(stage / "command.txt", shlex.join(argv if argv is not None else sys.argv) + "\n")
        write_text(stage / "git_commit.txt", git_commit() + "\n")
        write_text(stage / "seed.txt", f"{seed}\n")
        os.chmod(stage, default_mode(directory=True))
        run = publish_folder(stage, runs_dir / run_name(cfg, seed))
    else:
        run = resume
    ckpt_dir = run / "checkpoints"
    _remove_stale_temporaries(run)
    model = build_model(cfg, seed, venv, str(run / "tb") if tensorboard else None)
    evaluation = EvalAgainstIBVS(cfg, run / "learning_curve.csv", cfg.eval_every, cfg.eval_episodes)
    # a run stopped during its imitation has no checkpoint (the rounds' data are in none): it starts again
    # from step 0, which computes what the uninterrupted run does (the same seeds)
    found = latest(ckpt_dir) if resume is not None else None
    if found is not None:
        tensors, state = read_checkpoint(*found)
        restore(model, tensors, state)
        evaluation.rows = [dict(r) for r in state["curve"]]
        evaluation.wall_offset = float(state["wall_s"])
        restart_point(model, seed)
    checkpoints = Checkpoints(ckpt_dir, cfg.checkpoint_every, seed, evaluation)
    checkpoints.model = model
    evaluation.model = model
    remaining = cfg.total_timesteps - model.num_timesteps
    stop.check()  # the run folder holds no checkpoint yet (a resumed one: the one it had)
    callbacks: list[BaseCallback] = [stop, evaluation, checkpoints]
    if progress_every is not None:
        callbacks.append(ProgressLines(run, cfg.total_timesteps, progress_every, evaluation))
    elif progress_bar:  # a terminal: where the run goes, for TensorBoard, before the bar
        print(f"run folder {run} (tensorboard --logdir {run / 'tb'})", file=sys.stderr, flush=True)
    if progress_bar:
        callbacks.append(ProgressBar())
    imitating = None
    if cfg.imitation is not None:  # last: the others have started when it steps them
        frame_dim = int(np.prod(venv.observation_space.shape)) // cfg.ppo.frames
        during = [c for c in callbacks if not isinstance(c, Checkpoints)]  # PPO's checkpoints at its rollouts
        imitating = Imitation(cfg.imitation, cfg.env_kwargs, frame_dim, cfg.ppo.gamma, seed, during, cfg.env_id)
        callbacks.append(imitating)
    if remaining > 0:
        try:
            model.learn(remaining, callback=callbacks, reset_num_timesteps=False, tb_log_name=cfg.algo)
        except KeyboardInterrupt:
            # a complete checkpoint at the step reached (mid-rollout: a resume from it is valid but
            # not bitwise the uninterrupted run, whose next restart point comes later); none during the
            # imitation, which a resume starts again
            checkpointed = imitating is None or imitating.done
            if checkpointed:
                checkpoints.save()
            raise Interrupted(run, checkpointed) from None
    if not evaluation.rows or evaluation.rows[-1]["timesteps"] != model.num_timesteps:
        evaluation.evaluate_now()  # a final row: a run shorter than eval_every still has a curve
    if not (ckpt_dir / f"step_{model.num_timesteps}.json").exists():
        checkpoints.save()
    if stop.pending:  # Ctrl-C during the last evaluation or checkpoint: the run is whole, a resume returns it
        raise Interrupted(run)
    return run


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during ``train``'s learning: the run folder ``run`` to resume, which holds a complete checkpoint
    at the step reached (``checkpointed``), or none when the imitation was stopped (a resume starts the run
    again from step 0, as ``train`` says)."""

    def __init__(self, run: Path, checkpointed: bool = True) -> None:
        super().__init__(str(run))
        self.run, self.checkpointed = run, checkpointed


def load_run_config(run: Path) -> tuple[TrainConfig, int]:
    """The resolved config and the seed recorded in a run folder."""
    import yaml

    from ibvs_gym.rl.config import load_config

    if not (run / "config.yaml").is_file():
        raise ValueError(f"{run} is not a run folder (no config.yaml)")
    env_id = next(iter(yaml.safe_load((run / "config.yaml").read_text())))
    return load_config(run / "config.yaml", env_id), read_seed(run)


def read_seed(run: Path) -> int:
    """The training seed a run folder records in ``seed.txt``.

    Raises:
        ValueError: naming the file when it holds anything but an integer in [0, MAX_TRAIN_SEED).
    """
    text = (run / "seed.txt").read_text().strip()
    if not text.isdigit() or not 0 <= int(text) < MAX_TRAIN_SEED:
        raise ValueError(f"{run / 'seed.txt'}: the seed must be an integer in [0, {MAX_TRAIN_SEED}), got {text!r:.40}")
    return int(text)


def load_run(run: Path, step: int | None = None) -> tuple[PPO | SAC, TrainConfig]:
    """The model of a run's last (or given) checkpoint, with its config (no unpickling)."""
    cfg, seed = load_run_config(run)
    ckpt = run / "checkpoints"
    if step is None:
        found = latest(ckpt)
        if found is None:
            raise FileNotFoundError(f"{ckpt}: no complete checkpoint")
    else:
        found = (ckpt / f"step_{int(step)}.safetensors", ckpt / f"step_{int(step)}.json")
    tensors, state = read_checkpoint(*found)
    model = build_model(cfg, seed, make_training_env(cfg), None)
    restore(model, tensors, state)
    return model, cfg
