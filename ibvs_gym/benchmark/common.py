"""The benchmark parts' shared pieces: the evaluation seeds, tables, the learned policies' loading."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import Episode


def markdown(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


#: Evaluation seeds start here; training runs use seeds below it, so the two never share an episode.
EVAL_SEED_BASE = 10**6


class ZeroPolicy:
    """The do-nothing reference: action 0 (the camera holds still)."""

    stateless = True

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        return np.zeros((*obs.shape[:-1], 6), np.float32), state


def zero_policy(venv: PointServoVectorEnv) -> object:
    """The do-nothing reference of ``venv`` (its action has 6 entries)."""
    del venv
    return ZeroPolicy()


def load_learned(checkpoints: Path | None, max_seeds: int | None = None) -> dict[str, list[tuple[int, object]]]:
    """The shipped policies ({algo: [(seed, predictor), ...]}, at most ``max_seeds`` each), or none."""
    if checkpoints is None:
        return {}
    from ibvs_gym.rl.shipped import load_policies

    return {algo: seeds[:max_seeds] for algo, seeds in load_policies(checkpoints).items()}


def trained_tiers(checkpoints: Path | None) -> dict[str, set[str]]:
    """{algorithm: the tiers its config trained on} of a checkpoints folder's manifest (nominal's alone for a
    config without a mixture), so that a report can tell a zero-shot result from a trained one."""
    if checkpoints is None or not (Path(checkpoints) / "manifest.json").exists():
        return {}
    from ibvs_gym.rl.shipped import ALGOS, read_manifest

    out: dict[str, set[str]] = {}
    for e in read_manifest(checkpoints):
        tiers = set(e.get("tiers") or {}) or {e.get("env_kwargs", {}).get("tier", "nominal")}
        out.setdefault(ALGOS[e["algo"]], set()).update(tiers)
    return out


def episodes_csv(records: list[Episode]) -> str:
    """The records as CSV (the Episode fields in order)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(records[0].as_dict()) if records else ["policy"])
    w.writeheader()
    for r in records:
        w.writerow(r.as_dict())
    return buf.getvalue()


def pool_seeds(records: list[Episode], algos: list[str]) -> list[Episode]:
    """Copies of the records with "ALGO seed S" relabelled "ALGO", for plots that pool the seeds; the
    records themselves (and so episodes.csv) keep their seed labels."""
    out = []
    for r in records:
        algo = next((a for a in algos if r.policy.startswith(f"{a} seed ")), None)
        out.append(r if algo is None else replace(r, policy=algo))
    return out


def report_section(report: str, heading: str) -> str:
    """The body of a report's section ``heading`` (to the next section), or "" when the report has none."""
    if heading not in report:
        return ""
    return report.split(heading, 1)[1].split("\n## ", 1)[0].strip()


def fmt(x: float, spec: str = ".3g") -> str:
    return "-" if not math.isfinite(x) else format(x, spec)


def median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else math.nan
