"""Convert pickled SB3 policy zips that you trust into the tensor format (weights + JSON description).

With ``--manifest DIR`` every manifest entry that names a ``file`` (an SB3 ``.zip``) is converted in
place: ``NAME.safetensors`` and ``NAME.json`` are written, the converted policy is checked to give
bitwise the same actions as the zip on ``--episodes`` validation episodes of every tier, the entry is
updated and the zip removed. Unpickling runs code from the file: only convert files you made or trust.

Usage: .venv/bin/python agents/convert_policy.py --manifest checkpoints/PointServo-v0 --trust-pickle
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from ibvs_gym._io import resolve_inside, write_text
from ibvs_gym.envs import TIERS
from ibvs_gym.evaluation import evaluate
from ibvs_gym.rl.policy_io import load_policy_files, load_sb3_zip, save_policy
from ibvs_gym.rl.train import VALIDATION_SEED


class _Recorder:
    """Wraps a predictor and keeps every observation it was asked about."""

    def __init__(self, policy):
        self.policy, self.seen = policy, []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(observation))
        return self.policy.predict(observation, deterministic=True)


def same_actions(old, new, episodes: int) -> int:
    """The number of observations on which old and new were compared (raises if an action differs)."""
    count = 0
    for tier in TIERS:
        rec = _Recorder(old)
        evaluate(rec, "check", tier, episodes, VALIDATION_SEED)
        for obs in rec.seen:
            a, _ = old.predict(obs, deterministic=True)
            b, _ = new.predict(obs, deterministic=True)
            if not np.array_equal(a, b):
                raise SystemExit(f"converted policy differs on tier {tier}")
            count += len(obs)
    return count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--manifest", type=Path, required=True, help="a checkpoints folder with manifest.json")
    parser.add_argument("--trust-pickle", action="store_true", help="required: the zips are unpickled")
    parser.add_argument("--episodes", type=int, default=64, help="validation episodes per tier for the check")
    args = parser.parse_args(argv)
    if not args.trust_pickle:
        parser.error("--trust-pickle is required: converting unpickles the zips (only for files you trust)")
    path = args.manifest / "manifest.json"
    manifest = json.loads(path.read_text())
    for entry in manifest["checkpoints"]:
        if "file" not in entry:
            continue
        zip_path = resolve_inside(args.manifest, entry["file"], "file")
        stem = zip_path.stem
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            old = load_sb3_zip(zip_path, entry.get("policy_class", "ErrorGainPolicy"), trust_pickle=True)
        save_policy(old, args.manifest / f"{stem}.safetensors", args.manifest / f"{stem}.json")
        new = load_policy_files(args.manifest / f"{stem}.safetensors", args.manifest / f"{stem}.json")
        n = same_actions(old, new, args.episodes)
        print(f"{entry['file']}: converted, same actions on {n} validation observations", file=sys.stderr)
        del entry["file"]
        entry["weights"], entry["description"] = f"{stem}.safetensors", f"{stem}.json"
        write_text(path, json.dumps(manifest, indent=1) + "\n")  # after each: a kill loses no conversion
        zip_path.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
