"""ImpedanceServo-v0's evaluation and the tuning of its analytic law, on paired seeds.

Episode i of a tier is the first episode of sub-env i of an ``ImpedanceServoVectorEnv`` reset with ``seed`` (so
seeded ``seed + i``): every policy evaluated with the same seed meets the same starts. The metrics come from the
env's documented ``info`` (the sensor's true normal force, before the tier's noise; the tip's lateral error; the
peak force over the 2 ms physics steps), never from the reward:

- ``success``, ``outcome`` ("success", "truncated" or the failure reason), ``steps``;
- ``time_to_contact``: the first contact, s (NaN if none);
- ``time_to_stable``: when the force entered the tolerance it then held until success, s: the success step less
  the hold (NaN on a failure);
- ``force_rms_error``: the RMS of F_n - F_d over the steps from the first contact to the end, N (NaN if none);
- ``peak_force``: the largest sensor force of the episode, N;
- ``final_position_error_mm``: the tip's distance to the spot across the surface at the end, mm;
- ``final_pixel_error``: the points' mean pixel error at the end, px.

The law (``policies.impedance.VisionImpedancePolicy``) is tuned per tier on ``TUNING_SEED`` + i (seeds no test,
validation or training episode uses), in two stated stages (``GRID``): the visual gain with the approach speed,
then the force loop's gain with the creep speed at the stage-one choice, and both again (``ROUNDS``). Each stage
keeps the best point by ``preference``: max success, then min mean steps (a failure counts the episode limit),
then min mean peak force.
``ibvs_gym/data/tuned_impedance.json`` keeps every tier's choice and both stages' grids with their provenance
(``agents/tune_baselines.py --part impedance`` writes it), ``tuned_law`` reads it.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ibvs_gym._checks import as_int
from ibvs_gym.tuning import TUNING_SEED

ENV_ID = "ibvs_gym/ImpedanceServo-v0"
#: The episode limit of the evaluation (the registration's).
MAX_STEPS = 400
#: The two tuning stages: (gain 1/s, approach_speed m/s), then (force_gain m/s per N, creep_speed m/s). The visual
#: gain at dt = 0.02 s moves a feature error to zero in one step at 50 1/s, and the grid goes to 32 (at first it
#: stopped at 8, which the nominal tier chose: a grid's edge); max_linear is 0.05 m/s, the approach's ceiling; the
#: force gains give the outer loop's time constant with the 1000 N/m impedance, 1 / (K force_gain): 0.5 s at 0.002
#: down to 20 ms at 0.05.
GRID: dict[str, dict[str, list[float]]] = {
    "visual": {"gain": [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0], "approach_speed": [0.01, 0.02, 0.03, 0.05]},
    "force": {"force_gain": [0.002, 0.005, 0.01, 0.02, 0.05], "creep_speed": [0.001, 0.002, 0.005, 0.01]},
}
#: Rounds of the two stages (coordinate descent): the first round's visual stage runs at the law's default force
#: loop, which the force stage then changes (on the noisy tier from 83 % to 100 % success, measured), so the visual
#: stage runs again at that choice.
ROUNDS = 2
TUNED_PATH = Path(__file__).resolve().parent / "data" / "tuned_impedance.json"
SELECTION = "max success, then min mean steps (failures count 400), then min mean peak force"


@dataclass
class ContactEpisode:
    """One evaluated ImpedanceServo episode (see the module docstring)."""

    policy: str
    tier: str
    episode: int
    seed: int
    success: bool
    outcome: str
    steps: int
    time_to_contact: float
    time_to_stable: float
    force_rms_error: float
    peak_force: float
    final_position_error_mm: float
    final_pixel_error: float

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def evaluate_contact(
    policy: Any,
    name: str,
    tier: str,
    episodes: int,
    seed: int,
    *,
    max_episode_steps: int = MAX_STEPS,
    env_kwargs: dict[str, Any] | None = None,
) -> list[ContactEpisode]:
    """Run one episode per sub-env of an ImpedanceServoVectorEnv (``policy.predict`` on the whole batch, with
    ``episode_start``) and record each (the module docstring's metrics)."""
    from gymnasium.vector import AutoresetMode

    from ibvs_gym.envs.impedance_servo import ImpedanceServoVectorEnv

    n = as_int(episodes, "episodes", low=1, high=100_000)
    seed = as_int(seed, "seed", low=0, high=2**62)
    limit = as_int(max_episode_steps, "max_episode_steps", low=1)
    if not hasattr(policy, "predict"):
        raise TypeError(f"policy must have SB3's predict(), got {type(policy).__name__}")
    venv = ImpedanceServoVectorEnv(
        n, max_episode_steps=limit, autoreset_mode=AutoresetMode.DISABLED, tier=tier, **(env_kwargs or {})
    )
    try:
        o = venv.core.o
        dt, fd, hold = o["dt"], o["desired_force"], max(1, round(o["hold_time"] / o["dt"]))
        obs, info = venv.reset(seed=seed)
        done = np.zeros(n, dtype=bool)
        outcome = np.full(n, "truncated", dtype=object)
        steps = np.zeros(n, dtype=np.int64)
        sq, count = np.zeros(n), np.zeros(n, dtype=np.int64)
        start = np.ones(n, dtype=bool)
        while not done.all():
            action, _ = policy.predict(obs, episode_start=start, deterministic=True)
            start[:] = False
            obs, _, terminated, truncated, info = venv.step(np.asarray(action, dtype=np.float32).reshape(n, 7))
            live = ~done
            touched = live & (info["time_to_contact"] >= 0)
            sq[touched] += (info["normal_force"][touched] - fd) ** 2
            count[touched] += 1
            new = live & (terminated | truncated)
            steps[new] = info["step"][new]
            for i in np.flatnonzero(new & terminated):
                outcome[i] = "success" if info["is_success"][i] else str(info["failure_reason"][i])
            done |= new
        ok = outcome == "success"
        contact = info["time_to_contact"]
        return [
            ContactEpisode(
                policy=name,
                tier=tier,
                episode=i,
                seed=seed + i,
                success=bool(ok[i]),
                outcome=str(outcome[i]),
                steps=int(steps[i]),
                time_to_contact=float(contact[i]) if contact[i] >= 0 else math.nan,
                time_to_stable=float((steps[i] - hold) * dt) if ok[i] else math.nan,
                force_rms_error=float(math.sqrt(sq[i] / count[i])) if count[i] else math.nan,
                peak_force=float(info["peak_force"][i]),
                final_position_error_mm=1000.0 * float(info["lateral_error"][i]),
                final_pixel_error=float(info["pixel_error"][i]),
            )
            for i in range(n)
        ]
    finally:
        venv.close()


def score(records: list[ContactEpisode], limit: int = MAX_STEPS) -> dict[str, float]:
    """A tuning point's score: success rate, mean steps (failures count ``limit``), mean peak force (N)."""
    ok = np.array([r.success for r in records])
    steps = np.array([r.steps if r.success else limit for r in records], dtype=np.float64)
    return {
        "success": float(ok.mean()),
        "steps_mean": float(steps.mean()),
        "peak_force_mean": float(np.mean([r.peak_force for r in records])),
    }


def preference(row: dict[str, Any]) -> tuple[float, float, float]:
    """The tuning rule as a key (larger is better): max success, then min mean steps, then min mean peak force."""
    return row["success"], -row["steps_mean"], -row["peak_force_mean"]


def law(env_or_limits: Any, **params: float) -> Any:
    """The vision-impedance law at ``params`` with the env's action scales (an ImpedanceServo env, or the
    ``(max_linear, max_angular, max_push)`` triple)."""
    from ibvs_gym.policies.impedance import VisionImpedancePolicy

    if isinstance(env_or_limits, tuple):
        return VisionImpedancePolicy(*env_or_limits, **params)
    return VisionImpedancePolicy.from_env(env_or_limits, **params)


def env_limits(env_kwargs: dict[str, Any] | None = None) -> tuple[float, float, float]:
    """The action scales (max_linear, max_angular, max_push) of the env made with ``env_kwargs``."""
    import inspect

    from ibvs_gym.envs.impedance_servo import ImpedanceServoEnv

    defaults = {k: p.default for k, p in inspect.signature(ImpedanceServoEnv).parameters.items()}
    kw = {**defaults, **(env_kwargs or {})}
    return float(kw["max_linear"]), float(kw["max_angular"]), float(kw["max_push"])


def tune(
    tier: str,
    episodes: int = 100,
    env_kwargs: dict[str, Any] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The law's parameters tuned on one tier on ``episodes`` tuning episodes: the module docstring's two stages,
    in ``ROUNDS`` rounds of coordinate descent (the second round's visual stage runs at the force stage's choice; a
    point already scored is not run again). {"params", "success", "steps_mean", "peak_force_mean", "stages":
    {"visual", "force", "visual 2", "force 2": [rows]}}."""
    import inspect

    from ibvs_gym.policies.impedance import VisionImpedancePolicy

    limits = env_limits(env_kwargs)
    defaults = {k: p.default for k, p in inspect.signature(VisionImpedancePolicy).parameters.items()}
    chosen: dict[str, Any] = {k: defaults[k] for grid in GRID.values() for k in grid}  # the law's own to start
    stages: dict[str, list[dict[str, Any]]] = {}
    scored: dict[tuple[tuple[str, float], ...], dict[str, float]] = {}
    best: dict[str, Any] = {}
    for k in range(ROUNDS):
        for stage, grid in GRID.items():
            rows: list[dict[str, Any]] = []
            for values in itertools.product(*grid.values()):
                point = dict(zip(grid, values, strict=True))
                params = {**chosen, **point}
                if params.get("creep_speed", 0.0) > params.get("approach_speed", math.inf):
                    continue  # the law refuses a creep faster than its approach
                key = tuple(sorted(params.items()))
                if key not in scored:
                    recs = evaluate_contact(law(limits, **params), "tuning", tier, episodes, TUNING_SEED,
                                            env_kwargs=env_kwargs)  # fmt: skip
                    scored[key] = score(recs)
                    if progress is not None:
                        r = scored[key]
                        progress(f"{tier} {stage} {json.dumps(params)}: success {100 * r['success']:.1f} %, "
                                 f"steps {r['steps_mean']:.1f}, peak {r['peak_force_mean']:.2f} N")  # fmt: skip
                rows.append({"params": point, **scored[key]})
            best = max(rows, key=preference)
            chosen.update(best["params"])
            stages[stage if k == 0 else f"{stage} {k + 1}"] = rows
    return {"params": chosen, **{k: best[k] for k in ("success", "steps_mean", "peak_force_mean")}, "stages": stages}


def table(
    results: dict[str, dict[str, Any]], episodes: int, command: str, commit: str, depends_on: list[str]
) -> dict[str, Any]:
    """The tuned table (``TUNED_PATH``) of ``tune``'s results per tier, with its provenance."""
    return {
        "commit": commit,
        "command": command,
        "env": ENV_ID,
        "episodes": episodes,
        "seed": TUNING_SEED,
        "selection": SELECTION,
        "grids": GRID,
        "tiers": results,
        "depends_on": list(depends_on),
    }


def tuned_table(path: Path = TUNED_PATH) -> dict[str, Any]:
    """The tuned table, as written by ``agents/tune_baselines.py --part impedance``.

    Raises:
        FileNotFoundError: when it has not been tuned yet (the message says how).
    """
    if not path.exists():
        raise FileNotFoundError(f"{path}: not tuned yet (agents/tune_baselines.py --part impedance)")
    return dict(json.loads(path.read_text()))


def tuned_law(env: Any, tier: str, path: Path = TUNED_PATH) -> Any:
    """The law at its parameters tuned on ``tier``, with ``env``'s action scales (an env, or the triple).

    Raises:
        KeyError: for a tier the table does not hold.
    """
    tiers = tuned_table(path)["tiers"]
    if tier not in tiers:
        raise KeyError(f"tier {tier!r} not in the tuned table {path} (it has {sorted(tiers)})")
    return law(env, **tiers[tier]["params"])


__all__ = [
    "GRID",
    "TUNED_PATH",
    "ContactEpisode",
    "env_limits",
    "evaluate_contact",
    "law",
    "preference",
    "score",
    "table",
    "tune",
    "tuned_law",
    "tuned_table",
]
