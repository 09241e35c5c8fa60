"""Policy evaluation on the scenario tiers, with paired seeds and per-episode records.

Every policy evaluated with the same ``seed`` sees the same episodes: episode i of a tier is the first
episode of sub-env i of a ``PointServoVectorEnv`` reset with ``seed`` (so seeded ``seed + i``). The
metrics are computed from the env's documented ``true_state()`` and ``info``, never from the reward
or the env's internals, so any env with ``true_state()`` and the same ``info`` keys can be evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from gymnasium.vector import AutoresetMode
from scipy.stats import binomtest

from ibvs_gym._checks import as_float, as_int
from ibvs_gym.envs.scenarios import get_tier
from ibvs_gym.envs.vector import PointServoVectorEnv, PointTrackingVectorEnv
from ibvs_gym.features import point_interaction_matrix
from ibvs_gym.geometry import so3, transform_points


class Predictor(Protocol):
    """SB3's PolicyPredictor: IBVSPolicy, PBVSPolicy, a PPO model, ..."""

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]: ...


@dataclass
class Episode:
    """One evaluated episode (all lengths in m, angles in deg, errors in px)."""

    policy: str
    tier: str
    episode: int
    seed: int
    success: bool
    outcome: str  # "success", "truncated", or the failure reason
    steps: int
    final_pixel_error: float
    initial_pixel_error: float
    initial_rotation_deg: float  # rotation about the optical axis between the start and the desired view
    initial_depth: float
    max_depth: float
    min_depth: float
    path_length: float
    straight_line: float
    effort: float  # sum over steps of ||action||^2 dt (normalized action units, s)
    rms_pixel_error: float = math.nan  # RMS over the episode's steps of the mean pixel error (inf if behind)
    time_in_tolerance: float = math.nan  # fraction of the episode's steps with every point within tolerance
    peak_action: float = math.nan  # largest |a_i| commanded (1: at a twist limit)
    saturated_fraction: float = math.nan  # fraction of steps with some |a_i| >= 0.999
    image_straightness: float = math.nan  # median over points of image path length / start-to-end distance
    min_border_px: float = math.nan  # closest approach of a point to the image border, px (true pixels)
    max_cond_L: float = math.nan  # largest condition number of the true interaction matrix on the path
    final_position_error_mm: float = math.nan  # camera position error at the end, mm
    final_rotation_error_deg: float = math.nan  # camera rotation error at the end, deg

    def as_dict(self) -> dict[str, Any]:
        # the fields one by one: dataclasses.asdict deep-copies, 20x slower on 40 000 records
        return {name: getattr(self, name) for name in _EPISODE_FIELDS}


_EPISODE_FIELDS = tuple(f.name for f in fields(Episode))


def vector_env(
    n: int,
    tier: str,
    max_episode_steps: int,
    env_kwargs: dict[str, Any] | None,
    autoreset: bool = True,
    env_id: str | None = None,
) -> PointServoVectorEnv:
    """n sub-envs of the tier; tracking ones do not terminate on success. ``autoreset=False``: the
    sub-envs are never reset by ``step`` (AutoresetMode.DISABLED), for a caller that records only
    each sub-env's first episode. ``env_id``: another registered ibvs_gym env with a native vector form
    (its ``vector_entry_point``, e.g. "ibvs_gym/ArmServo-v0"); default PointServo (PointTracking for
    a tracking tier)."""
    if env_id is None:
        cls: Any = PointTrackingVectorEnv if get_tier(tier).tracking else PointServoVectorEnv
    else:
        try:
            spec = gym.spec(env_id) if isinstance(env_id, str) else None
        except gym.error.Error:  # not registered: the same error as any other wrong id
            spec = None
        if spec is None or not str(spec.id).startswith("ibvs_gym/") or spec.vector_entry_point is None:
            raise ValueError(f"env_id: an ibvs_gym env with a native vector form, got {env_id!r}")
        cls = load_env_creator(spec.vector_entry_point)
    mode = AutoresetMode.NEXT_STEP if autoreset else AutoresetMode.DISABLED
    return cls(n, max_episode_steps=max_episode_steps, autoreset_mode=mode, tier=tier, **(env_kwargs or {}))


def evaluate(
    policy: Predictor,
    name: str,
    tier: str,
    episodes: int,
    seed: int,
    *,
    max_episode_steps: int = 250,
    env_kwargs: dict[str, Any] | None = None,
    env_id: str | None = None,
) -> list[Episode]:
    """Run one episode per sub-env of a native vector env and record it.

    Args:
        policy: anything with SB3's ``predict`` on batched observations.
        name: the policy's name in the records.
        tier: the scenario tier.
        episodes: number of episodes (sub-envs), >= 1.
        seed: sub-env i is seeded ``seed + i``; the same seed pairs the episodes across policies.
        max_episode_steps: the time limit, steps.
        env_kwargs: further PointServoEnv arguments (noise overrides, camera, ...).
        env_id: the env (``vector_env``'s); default PointServo.

    Returns:
        The episodes in order.
    """
    return evaluate_batch(
        policy, name, [(tier, env_kwargs)], episodes, seed, max_episode_steps=max_episode_steps, env_id=env_id
    )[0]


def evaluate_batch(
    policy: Predictor,
    name: str,
    runs: list[tuple[str, dict[str, Any] | None]],
    episodes: int | list[int],
    seed: int,
    *,
    max_episode_steps: int = 250,
    live_only: bool = False,
    env_id: str | None = None,
) -> list[list[Episode]]:
    """``evaluate`` of several (tier, env_kwargs) runs at once: one vector env per run, stepped in
    lockstep, and one ``policy.predict`` per step on all their observations together. The episodes are
    those of ``evaluate(policy, name, tier, episodes, seed, env_kwargs=...)`` of each run (same seeds);
    a network evaluates one large batch much faster than the runs one by one, which is what this is for
    (a network's floating-point result may depend on the batch size in the last bits).

    ``episodes``: one count for every run, or one per run.

    ``env_id``: the env of every run (``vector_env``'s; default PointServo).

    ``live_only=True`` calls ``predict`` on the rows whose episode is still running only: for a
    stateless predictor (a PPO network) the same actions for less work. A stateful one (SB3's
    ``state``, e.g. a recurrent policy) must see every row: keep the default.

    Returns:
        The episodes of each run, in the order of ``runs``.
    """
    if not isinstance(runs, list | tuple) or not runs:
        raise ValueError(f"runs must be a non-empty list of (tier, env_kwargs) pairs, got {runs!r}")
    for run in runs:
        if not (isinstance(run, tuple) and len(run) == 2 and (run[1] is None or isinstance(run[1], dict))):
            raise ValueError(f"runs: each run must be a (tier, env_kwargs or None) pair, got {run!r}")
        get_tier(run[0])
    counts = [episodes] * len(runs) if not isinstance(episodes, list | tuple) else list(episodes)
    if len(counts) != len(runs):
        raise ValueError(f"episodes must be one count or one per run ({len(runs)}), got {len(counts)}")
    counts = [as_int(n, "episodes", low=1, high=100_000) for n in counts]  # one sub-env each: ~2 kB a row
    seed = as_int(seed, "seed", low=0, high=2**62)
    max_episode_steps = as_int(max_episode_steps, "max_episode_steps", low=1)
    if not hasattr(policy, "predict"):
        raise TypeError(f"policy must have SB3's predict(), got {type(policy).__name__}")
    # no autoreset: only each sub-env's first episode is recorded, the resets would be thrown away
    venvs = [
        vector_env(n, tier, max_episode_steps, kwargs, autoreset=False, env_id=env_id)
        for n, (tier, kwargs) in zip(counts, runs, strict=True)
    ]
    try:
        recorders, obs = [], []
        for venv in venvs:
            o, info = venv.reset(seed=seed)
            recorders.append(_Recorder(venv, info))
            obs.append(o)
        bounds = np.cumsum([0, *counts])
        episode_start = np.ones(bounds[-1], dtype=bool)
        step = 0
        while not all(r.done.all() for r in recorders):
            live = ~np.concatenate([r.done for r in recorders]) if live_only else np.ones(bounds[-1], dtype=bool)
            batch = np.concatenate(obs)
            try:
                if live_only:
                    action = np.zeros((len(live), 6))
                    a, _ = policy.predict(batch[live], episode_start=episode_start[live], deterministic=True)
                    action[live] = np.asarray(a, dtype=np.float64).reshape(-1, 6)
                else:
                    action, _ = policy.predict(batch, episode_start=episode_start, deterministic=True)
            except Exception as exc:
                where = _culprit(policy, batch, live, episode_start, bounds, runs, seed) if live_only else None
                rows = where or ", ".join(
                    f"{tier!r} episodes 0-{n - 1} (seeds {seed}-{seed + n - 1})"
                    for (tier, _), n in zip(runs, counts, strict=True)
                )
                raise PolicyError(f"policy {name!r} raised at step {step} on {rows}: {exc!r}") from exc
            episode_start[:] = False
            action = np.asarray(action, dtype=np.float64).reshape(bounds[-1], 6)
            for k, (venv, rec) in enumerate(zip(venvs, recorders, strict=True)):
                # a run whose episodes have all ended steps on (in its ended episodes, not recorded), so
                # that every row keeps its place in the batch
                a_k = action[bounds[k] : bounds[k + 1]]
                try:
                    obs[k], _, te, tr, info = venv.step(a_k)
                except Exception as exc:
                    tier, kwargs = runs[k]
                    raise PolicyError(
                        f"the env of tier {tier!r} (env_kwargs {kwargs}) raised at step {step} on policy {name!r}'s "
                        f"actions, episodes 0-{counts[k] - 1} (seeds {seed}-{seed + counts[k] - 1}): {exc!r}"
                    ) from exc
                rec.step(a_k, te, tr, info)
            step += 1
        return [rec.episodes(name, tier, seed) for (tier, _), rec in zip(runs, recorders, strict=True)]
    finally:  # a renderer's context (a MuJoCo env's) is freed now, not at garbage collection
        for venv in venvs:
            venv.close()


def stateless(policy: object) -> bool:
    """Whether a policy may act on the running rows only (``evaluate_batch``'s live_only): its own say, True
    by default (the learned networks and the memoryless laws)."""
    return bool(getattr(policy, "stateless", True))


def evaluate_job(
    policy: Predictor,
    label: str,
    runs: list[tuple[str, dict[str, Any] | None]],
    episodes: int | list[int],
    seed: int,
    live_only: bool,
    env_id: str | None = None,
    max_episode_steps: int = 250,
) -> list[list[Episode]]:
    """``evaluate_batch`` with its arguments in order: a module-level function that a process pool or Ray
    can run as a job (the benchmark's Runner, the robustness sweep)."""
    return evaluate_batch(
        policy, label, runs, episodes, seed, max_episode_steps=max_episode_steps, live_only=live_only, env_id=env_id
    )


class PolicyError(RuntimeError):
    """A policy (or its env) raised during an evaluation; the message names the policy, the tier and, where
    it can be found, the episode and its seed."""


def _culprit(
    policy: Predictor,
    batch: np.ndarray,
    live: np.ndarray,
    episode_start: np.ndarray,
    bounds: np.ndarray,
    runs: list[tuple[str, dict[str, Any] | None]],
    seed: int,
) -> str | None:
    """The first running row on which a stateless ``policy.predict`` raises alone, as "tier T, episode i
    (seed s)"; None if none does (the batch as a whole failed)."""
    for row in np.flatnonzero(live):
        try:
            policy.predict(batch[row : row + 1], episode_start=episode_start[row : row + 1], deterministic=True)
        except Exception:
            k = int(np.searchsorted(bounds, row, side="right")) - 1
            i = int(row - bounds[k])
            return f"tier {runs[k][0]!r}, episode {i} (seed {seed + i})"
    return None


class _Recorder:
    """The per-episode metrics of one vector env's first episode per sub-env, step by step."""

    def __init__(self, venv: PointServoVectorEnv, info: dict[str, Any]) -> None:
        episodes = venv.num_envs
        self.venv = venv
        self.dt = venv.config.dt
        self.cam = venv.config.camera
        truth = venv.true_state()
        self.truth = truth
        self.start = truth.T_w_c[:, :3, 3].copy()
        self.prev = self.start.copy()
        self.path = np.zeros(episodes)
        self.effort = np.zeros(episodes)
        self.sq_error = np.zeros(episodes)
        self.in_tol = np.zeros(episodes)
        self.peak = np.zeros(episodes)
        self.saturated = np.zeros(episodes)
        self.uv_prev = truth.uv.copy()
        self.uv_start = truth.uv.copy()
        self.uv_end = truth.uv.copy()
        self.image_path = np.zeros(truth.uv.shape[:2])
        self.border = _border(truth.uv, self.cam)
        self.cond = _conditioning(truth.points_c)
        self.final_pose = truth.T_c_o.copy()
        self.dmax, self.dmin = info["depth"].copy(), info["depth"].copy()
        self.e0 = info["pixel_error"].copy()
        rel = truth.initial_T_c_o[:, :3, :3] @ truth.T_cd_o[:3, :3].T
        self.rot0 = np.degrees(np.abs(so3.log(rel)[:, 2]))
        self.depth0 = transform_points(truth.initial_T_c_o, truth.object_points)[..., 2].max(axis=1)
        self.done = np.zeros(episodes, dtype=bool)
        self.success = np.zeros(episodes, dtype=bool)
        self.outcome = np.empty(episodes, dtype=object)
        self.steps = np.zeros(episodes, dtype=np.int64)
        self.final_err = np.zeros(episodes)
        self.end_pos = self.start.copy()

    def step(self, action: np.ndarray, te: np.ndarray, tr: np.ndarray, info: dict[str, Any]) -> None:
        """Record the step that ``action`` (B, 6) made (``te``, ``tr``, ``info``: what it returned)."""
        live = ~self.done
        if not live.any():
            return
        now = self.venv.true_state()
        pos = now.T_w_c[:, :3, 3]
        self.path[live] += np.linalg.norm(pos[live] - self.prev[live], axis=1)
        a_max = np.abs(action).max(axis=1)
        self.peak[live] = np.maximum(self.peak[live], a_max[live])
        self.saturated[live] += a_max[live] >= 0.999
        visible = now.uv > -1e8  # points behind the camera are parked at -1e9
        step_len = np.where(visible.all(axis=2), np.linalg.norm(now.uv - self.uv_prev, axis=2), 0.0)
        self.image_path[live] += step_len[live]
        self.uv_prev = now.uv.copy()
        self.border[live] = np.minimum(self.border[live], _border(now.uv[live], self.cam))
        self.cond[live] = np.maximum(self.cond[live], _conditioning(now.points_c[live]))
        self.prev = pos.copy()
        self.effort[live] += (np.clip(action[live], -1, 1) ** 2).sum(axis=1) * self.dt
        self.sq_error[live] += info["pixel_error"][live] ** 2
        self.in_tol[live] += info["is_success"][live]
        self.dmax[live] = np.maximum(self.dmax[live], info["depth"][live])
        self.dmin[live] = np.minimum(self.dmin[live], info["depth"][live])
        new = (te | tr) & live
        if new.any():
            self.success[new] = info["is_success"][new]
            reasons = info["failure_reason"][new]
            self.outcome[new] = np.where(reasons != "", reasons, np.where(self.success[new], "success", "truncated"))
            self.steps[new] = info["step"][new]
            self.final_err[new] = info["pixel_error"][new]
            self.end_pos[new] = pos[new]
            self.uv_end[new] = now.uv[new]
            self.final_pose[new] = now.T_c_o[new]
            self.done |= new

    def episodes(self, name: str, tier: str, seed: int) -> list[Episode]:
        """The recorded episodes (call once every row is done)."""
        truth = self.truth
        straight = np.linalg.norm(self.end_pos - self.start, axis=1)
        chord = np.linalg.norm(self.uv_end - self.uv_start, axis=2)
        ratio = np.where(chord > 1.0, self.image_path / np.maximum(chord, 1e-12), np.nan)
        straightness = np.median(ratio, axis=1)
        # the camera's pose error: T_cd_c = T_cd_o T_c_o^-1 (identity at the goal)
        T_cd_c = truth.T_cd_o[None] @ np.linalg.inv(self.final_pose)
        pos_err = 1000 * np.linalg.norm(T_cd_c[:, :3, 3], axis=1)
        rot_err = np.degrees(np.linalg.norm(so3.log(_orthonormal(T_cd_c[:, :3, :3])), axis=1))
        n = np.maximum(self.steps, 1)
        return [
            Episode(
                policy=name,
                tier=tier,
                episode=i,
                seed=seed + i,
                success=bool(self.success[i]),
                outcome=str(self.outcome[i]),
                steps=int(self.steps[i]),
                final_pixel_error=float(self.final_err[i]),
                initial_pixel_error=float(self.e0[i]),
                initial_rotation_deg=float(self.rot0[i]),
                initial_depth=float(self.depth0[i]),
                max_depth=float(self.dmax[i]),
                min_depth=float(self.dmin[i]),
                path_length=float(self.path[i]),
                straight_line=float(straight[i]),
                effort=float(self.effort[i]),
                rms_pixel_error=float(math.sqrt(self.sq_error[i] / n[i])),
                time_in_tolerance=float(self.in_tol[i] / n[i]),
                peak_action=float(self.peak[i]),
                saturated_fraction=float(self.saturated[i] / n[i]),
                image_straightness=float(straightness[i]),
                min_border_px=float(self.border[i]),
                max_cond_L=float(self.cond[i]),
                final_position_error_mm=float(pos_err[i]),
                final_rotation_error_deg=float(rot_err[i]),
            )
            for i in range(len(self.done))
        ]


def _border(uv: np.ndarray, camera: Any) -> np.ndarray:
    """(B,) smallest distance of a point to the image border, px (negative outside the image)."""
    return camera.border_distance(uv).min(axis=1)


def _conditioning(points_c: np.ndarray) -> np.ndarray:
    """(B,) condition number of the true point interaction matrix of the camera-frame points (B, N, 3)
    (inf with a point behind the camera)."""
    P = points_c
    z = P[..., 2]
    ok = (z > 1e-6).all(axis=1)
    zs = np.where(ok[:, None], z, 1.0)  # rows with a point behind get a dummy, then inf
    L = point_interaction_matrix(P[..., :2] / zs[..., None], zs)
    ev = np.linalg.eigvalsh(np.swapaxes(L, 1, 2) @ L)  # squared singular values, ascending
    cond = np.sqrt(ev[:, -1] / np.maximum(ev[:, 0], 1e-300))
    return np.where(ok, cond, np.inf)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """The nearest rotations (SVD) of products that drifted from SO(3) by rounding."""
    u, _, vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None]
    return u @ vt


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (scipy's binomtest)."""
    n = as_int(n, "n", low=1)
    successes = as_int(successes, "successes", low=0, high=n)
    confidence = as_float(confidence, "confidence", low=0.0, high=1.0, low_open=True)
    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def summarize(records: list[Episode]) -> dict[str, Any]:
    """Success rate with its 95 % Wilson interval, steps (median, p95 over successes), final pixel error
    (p50, p95 over all finite), failure counts, median depth excursion, path ratio and effort."""
    n = len(records)
    ok = [r for r in records if r.success]
    lo, hi = wilson(len(ok), n)
    finite = [r.final_pixel_error for r in records if math.isfinite(r.final_pixel_error)]
    outcomes: dict[str, int] = {}
    for r in records:
        if not r.success:
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    pct = lambda xs, q: float(np.percentile(xs, q)) if xs else math.nan  # noqa: E731
    ratios = [r.path_length / r.straight_line for r in ok if r.straight_line > 1e-6]
    return {
        "n": n,
        "success": len(ok) / n,
        "wilson_low": lo,
        "wilson_high": hi,
        "steps_median": pct([r.steps for r in ok], 50),
        "steps_p95": pct([r.steps for r in ok], 95),
        "error_p50": pct(finite, 50),
        "error_p95": pct(finite, 95),
        "failures": outcomes,
        "depth_excursion_median": pct([r.max_depth / r.initial_depth for r in records], 50),
        "path_ratio_median": pct(ratios, 50),
        "effort_median": pct([r.effort for r in records], 50),
    }


@dataclass
class Trajectory:
    """One episode step by step: true pixels (T+1, N, 2), desired pixels (N, 2), mean pixel error
    (T+1,), camera centres in the world (T+1, 3), and the outcome."""

    uv: np.ndarray
    uv_star: np.ndarray
    pixel_error: np.ndarray
    camera: np.ndarray
    outcome: str


def rollout(
    policy: Predictor, tier: str, seed: int, *, env_kwargs: dict[str, Any] | None = None, max_episode_steps: int = 250
) -> Trajectory:
    """Run one episode (the episode ``evaluate(..., seed=seed)`` calls episode 0) and record it."""
    get_tier(tier)
    seed = as_int(seed, "seed", low=0, high=2**62)
    venv = vector_env(1, tier, max_episode_steps, env_kwargs)
    obs, info = venv.reset(seed=seed)
    truth = venv.true_state()
    uv, err, cam = [truth.uv[0]], [info["pixel_error"][0]], [truth.T_w_c[0, :3, 3]]
    start = np.ones(1, dtype=bool)
    while True:
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start[:] = False
        obs, _, te, tr, info = venv.step(np.asarray(action).reshape(1, 6))
        truth = venv.true_state()
        uv.append(truth.uv[0])
        err.append(info["pixel_error"][0])
        cam.append(truth.T_w_c[0, :3, 3])
        if te[0] or tr[0]:  # NEXT_STEP autoreset: the reset comes with the next step, not this one
            reason = info["failure_reason"][0]
            outcome = reason or ("success" if info["is_success"][0] else "truncated")
            break
    return Trajectory(np.array(uv), truth.uv_star, np.array(err), np.array(cam), outcome)
