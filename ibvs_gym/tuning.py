"""Tuning the analytic baselines per scenario tier, on seeds that no benchmark or training episode uses.

Each registered baseline that the env benchmark evaluates is run over a documented grid (``GRIDS``:
the gain; for the adaptive gain its three parameters) on ``episodes`` tuning episodes per tier (seeds
``TUNING_SEED + i``; training < 10**6 <= test < 2 * 10**6 <= validation < 3 * 10**6 <= notebooks <
TUNING_SEED), under the env's own twist limits and action scaling. The chosen setting maximises the
success rate, then minimises the mean time to success counting a failure as the episode limit (not
survivor-biased), then prefers the smaller gain. ``tune`` returns every grid point's score, so the
report can show the whole grid, and ``ibvs_gym/data/tuned_baselines.json`` keeps the choice with its
provenance; ``ibvs_gym.baselines.tuned_gain(name, tier)`` reads it. What is tuned, over which grid, comes
from the registry (``ibvs_gym.baselines``: each law's ``grid`` and ``option_grids``).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from ibvs_gym.baselines import BASELINES, Baseline, benchmarked
from ibvs_gym.controllers import AdaptiveGain
from ibvs_gym.controllers.gains import Gain, gain_to_json
from ibvs_gym.envs.scenarios import get_tier
from ibvs_gym.evaluation import evaluate, vector_env

TUNING_SEED = 4 * 10**6

#: The grids: constant gains (1/s) for every IBVS and PBVS entry; for the adaptive entry (l0, l_inf,
#: slope0) with l_inf <= l0. At dt = 0.04 s a gain of 25 moves a linear error to zero in one step and
#: 50 is the discrete-time stability limit, so the grids reach past the deadbeat gain (40) to show
#: where the optimum lies rather than stop at an edge.
#: Kp (1/s^2) of the second-order law, critically damped (Kd = 2 sqrt(Kp)): sqrt(Kp) = 1 .. 30 1/s, the
#: error's time constant 1 s .. 33 ms (a single step is 40 ms).
KP_GRID = [1.0, 4.0, 16.0, 36.0, 64.0, 100.0, 144.0, 225.0, 400.0, 625.0, 900.0]
GRIDS: dict[str, Any] = {
    "gain": [0.5, 1.0, 2.0, 4.0, 8.0, 12.0, 16.0, 20.0, 25.0, 32.0, 40.0],
    "pbvs_gain": [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 25.0, 40.0],
    "kp": KP_GRID,
    # the photometric law, tuned with its Levenberg-Marquardt damping mu (which shortens its steps): at
    # mu 0.01 its optimum lies near 40-50 and 64 fails, at mu 1 64 is best (tried up to 128 on the `near`
    # and nominal tiers' tuning episodes)
    "photometric_gain": [16.0, 25.0, 40.0, 64.0, 100.0],
    # the keypoint laws (KeypointServo-v0, whose front end costs ~3 ms a step): a coarser grid than the
    # point laws', each step of it doubling the gain; on [0.5 .. 8] every law but IBVS current solved both
    # tiers' tuning episodes at every gain from 1 on, fastest at 8, the grid's edge: it goes on to 32
    "keypoint_gain": [1.0, 2.0, 4.0, 8.0, 16.0, 32.0],
    "adaptive": {
        "gain_at_zero": [4.0, 8.0, 16.0, 25.0, 40.0],
        "gain_at_inf": [0.5, 1.0, 2.0, 4.0],
        "slope_at_zero": [10.0, 30.0, 100.0],
    },
}


def grid(baseline: Baseline) -> Iterator[Gain]:
    """The gains tried for a baseline: its law's grid (``Law.grid``), or AdaptiveGain's for an adaptive entry."""
    if isinstance(baseline.gain, AdaptiveGain):
        g = GRIDS["adaptive"]
        for l0, linf, slope in itertools.product(g["gain_at_zero"], g["gain_at_inf"], g["slope_at_zero"]):
            if linf <= l0:
                yield AdaptiveGain(l0, linf, slope)
    else:
        yield from GRIDS[baseline.law.grid]


def score(records: list[Any], limit: int) -> tuple[float, float]:
    """(success rate, mean steps to success with failures counted as ``limit``)."""
    ok = np.array([r.success for r in records])
    steps = np.array([r.steps if r.success else limit for r in records], dtype=np.float64)
    return float(ok.mean()), float(steps.mean())


def tune(
    tier: str,
    names: list[str] | None = None,
    episodes: int = 200,
    max_episode_steps: int = 250,
    progress: Callable[[str], None] | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    part: str = "env",
) -> dict[str, dict[str, Any]]:
    """Tune the baselines on one tier of ``env_id`` (default PointServo; made with ``env_kwargs``;
    ``names``: default every baseline of benchmark ``part`` whose law runs on it); {name: {"gain",
    "success", "steps_mean", "grid": [...]}}, and for a law with ``option_grids`` the chosen "options"
    and every option's tuned row ("option_rows"; ``tune_options``)."""
    get_tier(tier)
    template = vector_env(1, tier, max_episode_steps, env_kwargs, env_id=env_id)
    out: dict[str, dict[str, Any]] = {}
    for name in names or benchmarked(env_id or "ibvs_gym/PointServo-v0", part):
        b = BASELINES[name]
        if b.law.option_grids:
            out[name] = tune_options(lambda g, o, b=b: b.policy(template, g, **o), grid(b), b.law.option_grids, name,
                                     tier, episodes, max_episode_steps, progress, env_id, env_kwargs)  # fmt: skip
        else:
            out[name] = tune_gain(lambda g, b=b: b.policy(template, g), grid(b), name, tier, episodes,
                                  max_episode_steps, progress, env_id, env_kwargs)  # fmt: skip
    template.close()
    return out


def tune_options(
    make_policy: Callable[[Gain, dict[str, Any]], Any],
    gains: Iterable[Gain],
    option_grids: Any,
    name: str,
    tier: str,
    episodes: int = 200,
    max_episode_steps: int = 250,
    progress: Callable[[str], None] | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A gain and options tuned together: for each point of the options' grid ({option: values}), the gain
    tuned (``tune_gain``); then the best pair by the same rule (``preference``; ties: the first option
    point). The chosen row with its "options", and every option point's tuned row ("option_rows")."""
    gains = list(gains)
    rows = []
    for values in itertools.product(*option_grids.values()):
        options = dict(zip(option_grids, values, strict=True))
        tuned = tune_gain(lambda g, o=options: make_policy(g, o), gains, name, tier, episodes, max_episode_steps,
                          progress, env_id, env_kwargs)  # fmt: skip
        rows.append({**tuned, "options": options})
    best = max(rows, key=preference)
    return {**best, "option_rows": [{k: r[k] for k in ("options", "gain", "success", "steps_mean")} for r in rows]}


def tune_gain(
    make_policy: Callable[[Gain], Any],
    gains: Iterable[Gain],
    name: str,
    tier: str,
    episodes: int = 200,
    max_episode_steps: int = 250,
    progress: Callable[[str], None] | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One policy's gain from ``gains`` on ``episodes`` tuning episodes of a tier (seeds TUNING_SEED + i;
    the env ``env_id`` made with ``env_kwargs``): max success, then min mean steps (failures count
    ``max_episode_steps``), then the smaller gain; {"gain", "success", "steps_mean", "grid": [...]}."""
    rows = []
    for gain in gains:
        recs = evaluate(
            make_policy(gain),
            name,
            tier,
            episodes,
            TUNING_SEED,
            max_episode_steps=max_episode_steps,
            env_id=env_id,
            env_kwargs=env_kwargs,
        )
        success, steps = score(recs, max_episode_steps)
        rows.append({"gain": gain_to_json(gain), "success": success, "steps_mean": steps})
        if progress is not None:
            progress(f"{tier} {name} gain {gain_to_json(gain)}: success {100 * success:.1f} %, steps {steps:.1f}")
    best = max(rows, key=preference)
    return {**best, "grid": rows}


def preference(row: dict[str, Any]) -> tuple[float, float, float]:
    """The tuning rule as a key (larger is better) of a tuned row {"gain", "success", "steps_mean"}: max
    success, then min mean steps, then the smaller gain (an adaptive gain's gain_at_zero)."""
    gain = row["gain"]
    return row["success"], -row["steps_mean"], -(gain["gain_at_zero"] if isinstance(gain, dict) else gain)


def table(
    results: dict[str, dict[str, Any]],
    episodes: int,
    env_id: str | None,
    command: str,
    commit: str,
    depends_on: list[str] | None = None,
) -> dict:
    """The tuned-baselines table (``ibvs_gym/data/tuned_baselines*.json``) of ``tune``'s results per tier,
    with its provenance: what ``baselines.tuned_gain`` reads. ``depends_on``: the package's source files
    the tuning loaded (``_io.loaded_sources``), whose changes since ``commit`` make the table stale."""
    out = {
        "commit": commit,
        "command": command,
        "env": env_id or "ibvs_gym/PointServo-v0",
        "episodes": episodes,
        "seed": TUNING_SEED,
        "selection": "max success, then min mean steps (failures count 250), then the smaller gain",
        "grids": GRIDS,
        "tiers": results,
    }
    if depends_on is not None:
        out["depends_on"] = list(depends_on)
    return out


def merge(base: dict, new: dict) -> dict:
    """``base`` with ``new``'s tuned rows in place of (or beside) its own, for a run that tuned some baselines
    or tiers again (``agents/tune_baselines.py --merge``: a law added or fixed since ``base`` was tuned).
    Each replaced row records which run tuned it ("run": k, an index into the table's "runs", which keeps
    that run's commit, command, sources and what it tuned); ``base``'s own provenance stays the table's.

    Raises:
        ValueError: when the two tables are not comparable (another env, episode count, seed or grids).
    """
    for key in ("env", "episodes", "seed", "grids"):
        if base.get(key) != new.get(key):
            raise ValueError(f"--merge: the tables differ in {key!r} ({base.get(key)!r} vs {new.get(key)!r})")
    out = {**base, "tiers": {tier: dict(rows) for tier, rows in base["tiers"].items()}}
    runs = list(base.get("runs", []))
    run = {k: new[k] for k in ("commit", "command") if k in new}
    run["tuned"] = {tier: sorted(rows) for tier, rows in new["tiers"].items()}
    if "depends_on" in new:
        run["depends_on"] = new["depends_on"]
    runs.append(run)
    for tier, rows in new["tiers"].items():
        for name, row in rows.items():
            out["tiers"].setdefault(tier, {})[name] = {**row, "run": len(runs)}
    out["runs"] = runs
    return out
