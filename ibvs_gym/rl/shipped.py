"""The shipped policies: weights as tensors with a JSON description, and a manifest of how each was made.

``checkpoints/<env>/manifest.json`` lists, for each policy, its ``weights`` (``.safetensors``) and
``description`` (``.json``, see ``ibvs_gym.rl.policy_io``), the algorithm, the seed, the config, the
exact training command, the commit it was trained at (a clean one: an entry trained at a modified
checkout is refused) and its validation success. ``load_policies``
turns them into SB3 predictors for the benchmark (residual ones wrapped with their base law underneath). Nothing
is unpickled, and every file the manifest names must lie inside its folder.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

from ibvs_gym._io import resolve_inside, shipped_path
from ibvs_gym.baselines import get_point
from ibvs_gym.rl.checkpoint import TRAIN_SEED_BAND
from ibvs_gym.rl.config import CONTACT_ENV
from ibvs_gym.rl.frames import with_frames
from ibvs_gym.rl.goal import GOAL_ENV, GoalPredictor
from ibvs_gym.rl.policy_io import load_policy_files
from ibvs_gym.rl.recurrent import RecurrentPredictor
from ibvs_gym.rl.residual import BASE, CONTACT_BASE, ResidualPolicy
from ibvs_gym.rl.sac import extractor_of

ALGOS = {
    "ppo": "PPO",
    "residual_ppo": "Residual PPO",
    "ppo_mixed": "PPO mixed tiers",
    "residual_ppo_mixed": "Residual PPO mixed tiers",
    "ppo_separating": "PPO separating tiers",
    "residual_ppo_separating": "Residual PPO separating tiers",
    "ppo_fast": "PPO fast config",
    "ppo_assumptions": "PPO assumption tiers",
    "ppo_history": "PPO with history",
    "residual_ppo_tracking": "Residual PPO on the tracking law",
    "residual_recurrent_ppo_tracking": "Recurrent residual PPO on the tracking law",
    "dagger_tracking": "DAgger of the tracking law",
    "dagger_recurrent_tracking": "DAgger of the tracking law into an LSTM",
    "dagger_ppo_recurrent_tracking": "DAgger into an LSTM, then recurrent PPO",
    "dagger_sluggish": "DAgger of 2.5D hybrid",
    "sac_assumptions": "SAC assumption tiers",
    "recurrent_ppo_tracking": "Recurrent PPO on the moving target",
    "sac_her": "SAC with HER",
    "dagger_keypoints": "DAgger set policy on keypoints",
    "dagger_keypoints_steps": "DAgger set policy on keypoints, trained on the steps",
    "dagger_pixels": "DAgger pixel front end under IBVS",
    "ppo_impedance": "PPO on the contact task",
    "residual_ppo_impedance": "Residual PPO on the vision-impedance law",
}


def check_clean_commit(commit: object, where: str) -> str:
    """The commit a shipped policy was trained at; a ``-dirty`` (or missing) one is refused: its
    training code is not in the history. Anything else than a commit (a hash, or git describe's
    ``tag-n-ghash``) is refused too."""
    if not isinstance(commit, str) or not commit or commit == "unknown" or commit.endswith("-dirty"):
        raise ValueError(f"{where}: commit {commit!r} is not a clean commit; retrain from a clean checkout")
    if not re.fullmatch(r"[0-9a-f]{7,40}|[\w.+/-]+-\d+-g[0-9a-f]{7,40}", commit):
        raise ValueError(f"{where}: {commit!r:.60} is not a git commit (a hash, or git describe's tag-n-ghash)")
    return commit


def _check_entry(e: dict[str, Any], where: str) -> None:
    """The fields of a manifest entry that the loaders and the benchmark read, each checked by name."""
    seed = e.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < TRAIN_SEED_BAND:
        raise ValueError(f"{where}['seed'] must be an integer in [0, {TRAIN_SEED_BAND}), got {seed!r:.40}")
    if not isinstance(e.get("residual", False), bool):
        raise ValueError(f"{where}['residual'] must be true or false, got {e.get('residual')!r:.40}")
    if e.get("residual"):
        scale = e.get("residual_scale")
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0 < scale <= 10:
            raise ValueError(f"{where}['residual_scale'] must be a number in (0, 10], got {scale!r:.40}")
        if e.get("env_id") == CONTACT_ENV:  # the contact task's residual is on its own law
            if e.get("residual_base") != CONTACT_BASE:
                raise ValueError(f"{where}['residual_base'] must be {CONTACT_BASE!r} on {CONTACT_ENV}")
        else:
            get_point(e.get("residual_base", BASE), f"{where}['residual_base']")
        gain = e.get("residual_gain")
        if gain is not None and (isinstance(gain, bool) or not isinstance(gain, int | float) or not 0 < gain <= 1e3):
            raise ValueError(f"{where}['residual_gain'] must be null or a number in (0, 1000], got {gain!r:.40}")
    if not isinstance(e.get("env_kwargs") or {}, dict):
        raise ValueError(f"{where}['env_kwargs'] must be an object")
    for key in ("wall_s", "validation_success"):
        v = e.get(key, 0.0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < math.inf:
            raise ValueError(f"{where}[{key!r}] must be a finite number >= 0, got {v!r:.40}")
    for key in ("validation_tier", "policy_class", "env_id", "command", "config"):
        if key in e and not isinstance(e[key], str):
            raise ValueError(f"{where}[{key!r}] must be a string, got {e[key]!r:.40}")


def read_manifest(folder: Path) -> list[dict[str, Any]]:
    """The manifest's entries, each checked: known algorithm, files inside the folder."""
    path = Path(folder) / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no shipped checkpoints (see agents/ship_checkpoints.py)")
    try:
        entries = json.loads(path.read_text())["checkpoints"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a manifest with a 'checkpoints' list ({exc})") from None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: 'checkpoints' must be a list")
    for i, e in enumerate(entries):
        where = f"{path}: checkpoints[{i}]"
        if not isinstance(e, dict):
            raise ValueError(f"{where} must be an object")
        if "file" in e and "weights" not in e:
            raise ValueError(f"{where}: {e['file']!r} is a pickled SB3 zip; convert it with agents/convert_policy.py")
        if e.get("algo") not in ALGOS:
            raise ValueError(f"{where}['algo'] must be one of {sorted(ALGOS)}, got {e.get('algo')!r}")
        for key in ("weights", "description", "learning_curve"):
            if key in e:
                resolve_inside(Path(folder), e[key], f"{where}[{key!r}]")
        check_clean_commit(e.get("commit"), f"{where}['commit']")
        _check_entry(e, where)
    return entries


def load_policy(folder: Path, entry: dict[str, Any]) -> Any:
    """An SB3 predictor for one manifest entry (tensors and JSON only; paths kept inside ``folder``)."""
    weights = resolve_inside(Path(folder), entry.get("weights"), "weights")
    description = resolve_inside(Path(folder), entry.get("description"), "description")
    policy = load_policy_files(weights, description)
    expected = entry.get("policy_class")
    if expected is not None and type(policy).__name__ != expected:
        raise ValueError(f"{entry['weights']}: expected a {expected}, got {type(policy).__name__}")
    return predictor(policy, entry)


def load_run_policy(run: Path) -> Any:
    """The predictor of a training run's last complete checkpoint (``agents/train_ppo.py``'s run folder:
    its ``config.yaml`` and ``checkpoints/``), as ``load_policy`` builds a shipped one: the network from
    the checkpoint's description and tensors (nothing unpickled), with its frames and, for a residual
    config, its base law at the config's gain; its ``env_id`` the config's.

    Raises:
        FileNotFoundError: the folder has no config.yaml or no complete checkpoint.
        ValueError: the checkpoint does not fit its description.
    """
    from ibvs_gym.rl.checkpoint import latest, read_checkpoint
    from ibvs_gym.rl.policy_io import policy_from_tensors
    from ibvs_gym.rl.train import load_run_config

    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise FileNotFoundError(f"name_or_path: {run} is not a run folder (no config.yaml)")
    cfg, _ = load_run_config(run)
    found = latest(run / "checkpoints")
    if found is None:
        raise FileNotFoundError(f"name_or_path: {run / 'checkpoints'} holds no complete checkpoint")
    tensors, state = read_checkpoint(*found)  # its description checked there
    net = {k.removeprefix("policy."): v for k, v in tensors.items() if k.startswith("policy.")}
    policy = policy_from_tensors(state["policy"], net, found[0])
    entry = {
        "residual": cfg.residual,
        "residual_scale": cfg.residual_scale,
        "residual_base": cfg.residual_base,
        "residual_gain": cfg.residual_gain,
        "env_kwargs": cfg.env_kwargs,
        "env_id": cfg.env_id,
        "tiers": cfg.tiers,
    }
    return predictor(policy, entry)


def predictor(policy: Any, entry: dict[str, Any]) -> Any:
    """A loaded network made a ready predictor as its manifest ``entry`` (or run config) says: its frames
    stacked, its residual base law added, its ``env_id``, the ``tiers`` it trained on and one observation's
    shape set."""
    frames = int(getattr(extractor_of(policy), "frames", 1))  # the observations it stacks
    space = policy.observation_space
    if isinstance(space, spaces.Dict):  # trained on PointServoGoal-v0: it reads PointServo's observation
        net: Any = GoalPredictor(policy)
        space = space.spaces["observation"]
    elif isinstance(policy, RecurrentActorCriticPolicy):
        net = RecurrentPredictor(policy)
    else:
        net = with_frames(policy, frames)
    if entry.get("residual"):
        base = entry.get("residual_base", BASE)  # manifests before residual_base had IBVS current
        net = ResidualPolicy(
            net, entry["residual_scale"], entry.get("env_kwargs") or {}, base, entry.get("residual_gain")
        )
    # what check_env reads: where it was trained (manifests without it: PointServo-v0), one observation's shape
    net.env_id = entry.get("env_id") or "ibvs_gym/PointServo-v0"
    if len(space.shape) == 3:  # images, channel-first as SB3 sees them: the env's are channel-last
        c, h, w = space.shape
        net.observation_shape = (h, w, c)
    else:
        net.observation_shape = (int(np.prod(space.shape)) // frames,)
    net.tiers = sorted(entry.get("tiers") or {}) or [(entry.get("env_kwargs") or {}).get("tier", "nominal")]
    return net


#: Where the shipped policies are: in the wheel (ibvs_gym/data/checkpoints/), or the checkout's checkpoints/.
SHIPPED = shipped_path("checkpoints", "PointServo-v0")


def shipped_folders() -> dict[str, Path]:
    """Every shipped checkpoints folder (one with a manifest) by the prefix of its policies' names: "" for
    ``SHIPPED`` (PointServo-v0's main folder), its sub-folders by their path inside it ("assumptions",
    "fast"), the other envs' by theirs inside the checkpoints folder ("ArmServo-v0")."""
    root = SHIPPED.parent
    out: dict[str, Path] = {}
    for manifest in sorted(root.rglob("manifest.json")):
        folder = manifest.parent
        prefix = folder.relative_to(SHIPPED if folder.is_relative_to(SHIPPED) else root).as_posix()
        out["" if prefix == "." else prefix] = folder
    return out


def shipped_names(folder: Path | None = None) -> list[str]:
    """The names ``load_shipped`` accepts: each manifest entry's weights file without its suffix, in
    ``folder``; without one, in every shipped folder, each name unique: prefixed with its folder but for
    PointServo-v0's main one (``"ppo_seed0"``, ``"assumptions/ppo_history_seed0"``, ``"ArmServo-v0/ppo_seed0"``)."""
    if folder is not None:
        return [Path(e["weights"]).stem for e in read_manifest(Path(folder))]
    names = []
    for prefix, where in shipped_folders().items():
        names += [f"{prefix}/{n}" if prefix else n for n in shipped_names(where)]
    return names


def acts_on(trained_on: str) -> tuple[str, ...]:
    """The env ids whose observation a policy trained on ``trained_on`` reads: PointServo's layout is shared by
    PointTracking-v0 and ArmServo-v0 (the benchmark runs PointServo's policies there zero-shot); any other env,
    its own observation only."""
    from ibvs_gym.baselines import POINT_ENVS

    return POINT_ENVS if trained_on in (*POINT_ENVS, GOAL_ENV) else (trained_on,)


def check_env(policy: Any, env: Any) -> None:
    """Refuse ``env`` unless ``policy`` (from ``load_policy``: its ``env_id`` and ``observation_shape``) reads its
    observation: the env id, and the
    observation's shape (the number of points). Two envs' observations may have the same size (PointServo-v0's
    and LineServo-v0's are 34 entries each), so the size alone cannot tell.

    Raises:
        ValueError: naming both envs, or both shapes.
    """
    spec = getattr(env, "spec", None) or getattr(getattr(env, "unwrapped", None), "spec", None)
    env_id = getattr(spec, "id", None)
    trained_on = policy.env_id
    if env_id not in acts_on(trained_on):
        raise ValueError(f"env: the policy was trained on {trained_on} and reads its observation, not {env_id}'s")
    space = getattr(env, "single_observation_space", None) or env.observation_space
    if tuple(space.shape) != policy.observation_shape:
        raise ValueError(
            f"env: the policy reads observations of shape {policy.observation_shape}, the env's are {space.shape}"
        )


def load_shipped(name_or_path: str | Path, folder: Path | None = None) -> Any:
    """A ready predictor (SB3's ``predict``) of a shipped policy, residual ones with their base law.

    Args:
        name_or_path: a manifest name (``"ppo_seed0"``, ``"residual_ppo_separating_seed3"``,
            ``"assumptions/ppo_history_seed0"``, ``"ArmServo-v0/ppo_seed0"``; see ``shipped_names()``), the
            path of a ``.safetensors`` file that its folder's manifest lists, or a training run's folder
            (``runs/PointServo-v0__ppo__0__<time>``: its last checkpoint, ``load_run_policy``).
        folder: the checkpoints folder for a name (default: the repository's
            ``checkpoints/PointServo-v0``).

    Raises:
        FileNotFoundError: no manifest where the policy should be.
        ValueError: the name is not in the manifest, or the file is not one of its entries (a bare
            network, whose residual base the manifest would have said, is loaded with
            ``ibvs_gym.rl.policy_io.load_policy_files``).
    """
    path = Path(name_or_path)
    if folder is None and path.is_dir():
        return load_run_policy(path)
    if path.suffix == ".safetensors":
        if not path.is_file():
            raise FileNotFoundError(f"name_or_path: {path} is not a file")
        folder, name = path.resolve().parent, path.stem
    elif folder is None and "/" in str(name_or_path):  # a prefixed name of shipped_names()
        prefix, name = str(name_or_path).rsplit("/", 1)
        folders = shipped_folders()
        if prefix not in folders:
            raise ValueError(f"name_or_path: no shipped folder {prefix!r}; the names are shipped_names()'s")
        folder = folders[prefix]
    else:
        folder = SHIPPED if folder is None else Path(folder)
        name = str(name_or_path)
    entries = {Path(e["weights"]).stem: e for e in read_manifest(folder)}
    if name not in entries:
        raise ValueError(f"name_or_path: {name!r} is not a shipped policy of {folder}; known: {sorted(entries)}")
    return load_policy(folder, entries[name])


def load_policies(folder: Path) -> dict[str, list[tuple[int, Any]]]:
    """{"PPO": [(seed, predictor), ...], "Residual PPO": [...]} from a checkpoints folder."""
    out: dict[str, list[tuple[int, Any]]] = {}
    for entry in read_manifest(folder):
        out.setdefault(ALGOS[entry["algo"]], []).append((int(entry["seed"]), load_policy(folder, entry)))
    return out
