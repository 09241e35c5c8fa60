"""Shipped policies as tensors + JSON: round trips, and crafted files refused without running anything."""

import json
import os
import pickle
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from stable_baselines3.common.policies import ActorCriticPolicy

from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.rl.features import ErrorGainPolicy, FeatureErrorExtractor
from ibvs_gym.rl.policy_io import describe, load_policy_files, load_sb3_zip, save_policy
from ibvs_gym.rl.shipped import load_policies, load_policy, read_manifest

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "checkpoints" / "PointServo-v0"


def _policy(cls=ErrorGainPolicy, extractor=True, net_arch=(32, 16)):
    venv = PointServoVectorEnv(1)
    torch.manual_seed(0)
    kwargs = {"net_arch": list(net_arch), "log_std_init": -1.0}
    if extractor:
        kwargs["features_extractor_class"] = FeatureErrorExtractor
    return cls(venv.single_observation_space, venv.single_action_space, lambda _: 3e-4, **kwargs)


class _Payload:
    """Unpickling this creates the marker file: proof that code from a file ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


def _observations(n=64):
    venv = PointServoVectorEnv(n, tier="noisy")
    obs, _ = venv.reset(seed=9)
    return obs


@pytest.mark.parametrize(
    ("cls", "extractor"), [(ErrorGainPolicy, True), (ActorCriticPolicy, True), (ActorCriticPolicy, False)]
)
def test_round_trip_gives_bitwise_the_same_actions(tmp_path, cls, extractor):
    policy = _policy(cls, extractor)
    save_policy(policy, tmp_path / "p.safetensors", tmp_path / "p.json")
    loaded = load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    assert type(loaded) is type(policy)
    obs = _observations()
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], policy.predict(obs, deterministic=True)[0]
    )
    for k, v in policy.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    with pytest.raises(RuntimeError, match="inference"):  # acts, never trains silently
        loaded.optimizer.step()


def test_shipped_policies_load_from_tensors_and_act():
    entries = read_manifest(SHIPPED)
    assert entries and all(e["weights"].endswith(".safetensors") for e in entries)
    assert not list(SHIPPED.glob("*.zip")) and not list(SHIPPED.glob("*.pkl"))
    policies = load_policies(SHIPPED)
    obs = _observations(8)
    for algo, seeds in policies.items():
        assert len(seeds) == 5, algo
        action, _ = seeds[0][1].predict(obs, deterministic=True)
        assert action.shape == (8, 6) and np.isfinite(action).all()


def test_a_pickled_zip_is_refused_unless_trusted(tmp_path):
    marker = tmp_path / "pwned"
    zpath = tmp_path / "evil.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        z.writestr("data", pickle.dumps(_Payload(marker)))
    with pytest.raises(ValueError, match="trust_pickle"):
        load_sb3_zip(zpath)
    assert not marker.exists()
    folder = tmp_path / "ck"
    folder.mkdir()
    shutil.copy(zpath, folder / "evil.zip")
    (folder / "manifest.json").write_text(json.dumps({"checkpoints": [{"file": "evil.zip", "algo": "ppo", "seed": 0}]}))
    with pytest.raises(ValueError, match="convert_policy"):
        load_policies(folder)
    assert not marker.exists()


def test_a_pickle_disguised_as_weights_is_not_unpickled(tmp_path):
    marker = tmp_path / "pwned"
    policy = _policy()
    save_policy(policy, tmp_path / "p.safetensors", tmp_path / "p.json")
    torch.save({"x": _Payload(marker)}, tmp_path / "p.safetensors")  # a torch pickle in place of the tensors
    with pytest.raises(ValueError, match="safetensors"):
        load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    assert not marker.exists()


@pytest.mark.parametrize(
    "change",
    [
        {"class": "os.system"},
        {"activation_fn": "builtins.eval"},
        {"features_extractor": "subprocess.Popen"},
        {"extra": 1},
        {"net_arch": ["__import__('os')"]},
        {"format": "pickle"},
    ],
)
def test_a_crafted_description_is_refused(tmp_path, change):
    save_policy(_policy(), tmp_path / "p.safetensors", tmp_path / "p.json")
    desc = json.loads((tmp_path / "p.json").read_text())
    desc.update(change)
    (tmp_path / "p.json").write_text(json.dumps(desc))
    with pytest.raises(ValueError, match="description"):
        load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")


def test_weights_that_do_not_match_the_description_are_refused(tmp_path):
    save_policy(_policy(net_arch=[32, 16]), tmp_path / "a.safetensors", tmp_path / "a.json")
    save_policy(_policy(net_arch=[32, 32]), tmp_path / "b.safetensors", tmp_path / "b.json")
    with pytest.raises(ValueError, match="parameters where the network"):
        load_policy_files(tmp_path / "b.safetensors", tmp_path / "a.json")
    # the same count, another dtype: named as such (it was "has shape (16, 50), expected (16, 50)")
    save_policy(_policy(net_arch=[16, 16]), tmp_path / "c.safetensors", tmp_path / "c.json")
    desc = json.loads((tmp_path / "c.json").read_text())
    state = load_file(tmp_path / "c.safetensors")
    key = "mlp_extractor.policy_net.0.weight"
    state[key] = state[key].to(torch.float64)
    save_file(state, tmp_path / "d.safetensors")
    (tmp_path / "d.json").write_text(json.dumps(desc))
    with pytest.raises(
        ValueError, match=r"is torch\.float64 of shape \(16, \d+\), expected torch\.float32 of shape \(16, \d+\)"
    ):
        load_policy_files(tmp_path / "d.safetensors", tmp_path / "d.json")


def _built_count(policy):
    from ibvs_gym.rl.policy_io import aliases

    full = policy.state_dict()
    return sum(v.numel() for k, v in full.items() if k not in aliases(full))


@pytest.mark.parametrize(
    ("cls", "extractor", "net_arch"),
    [
        (ErrorGainPolicy, True, [32, 16]),
        (ErrorGainPolicy, True, []),
        (ActorCriticPolicy, True, {"pi": [8], "vf": [4, 4]}),
        (ActorCriticPolicy, False, [64]),
        (ActorCriticPolicy, False, {"pi": [], "vf": [3]}),
    ],
)
def test_the_parameter_count_of_a_description_is_the_built_networks(cls, extractor, net_arch):
    """parameter_count, from the sizes alone, against the network SB3 builds (the loader relies on it to
    compare a description with a weights file before building anything)."""
    from ibvs_gym.rl.policy_io import parameter_count

    venv = PointServoVectorEnv(1)
    kwargs = {"features_extractor_class": FeatureErrorExtractor} if extractor else {}
    policy = cls(venv.single_observation_space, venv.single_action_space, lambda _: 3e-4, net_arch=net_arch, **kwargs)
    assert parameter_count(describe(policy)) == _built_count(policy)


@pytest.mark.parametrize(("shape", "share", "features_dim"), [((3, 84, 112), True, 512), ((1, 40, 36), False, 64)])
def test_the_parameter_count_of_a_cnn_description_is_the_built_networks(shape, share, features_dim):
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticCnnPolicy

    from ibvs_gym.rl.policy_io import parameter_count

    policy = ActorCriticCnnPolicy(
        spaces.Box(0, 255, shape, np.uint8),
        spaces.Box(-1, 1, (6,), np.float32),
        lambda _: 3e-4,
        net_arch=[16],
        share_features_extractor=share,
        features_extractor_kwargs={"features_dim": features_dim},
    )
    assert parameter_count(describe(policy)) == _built_count(policy)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"net_arch": [4096] * 400}, "net_arch"),
        ({"net_arch": [4096] * 16}, "parameters, more than"),
        ({"net_arch": {"pi": [8], "qf": [8]}}, "net_arch"),
        ({"net_arch": [True]}, "net_arch"),
        ({"observation_space": {"shape": [4096, 4096, 4096], "dtype": "uint8"}}, "observation_space"),
        ({"observation_space": {"shape": [10**9], "low": [0.0], "high": [1.0]}}, "observation_space"),
        ({"log_std_init": float("nan")}, "log_std_init"),
        ({"log_std_init": True}, "log_std_init"),
        ({"ortho_init": "yes"}, "ortho_init"),
        ({"features_extractor_kwargs": {"error_scale": float("nan")}}, "error_scale"),
        ({"features_extractor_kwargs": {"error_scale": 0}}, "error_scale"),
        ({"features_extractor_kwargs": {"error_scale": True}}, "error_scale"),
        ({"features_extractor_kwargs": {"error_scale": "800"}}, "error_scale"),
        ({"features_extractor_kwargs": {"features_dim": 5}}, "features_extractor_kwargs"),
        ({"features_extractor": "FlattenExtractor", "features_extractor_kwargs": {}}, "ErrorGainPolicy takes Feature"),
    ],
)
def test_a_description_out_of_bounds_is_refused_before_anything_is_built(tmp_path, monkeypatch, change, field):
    """A 200-byte edit of the JSON (400 layers of 4096: 27 GB of parameters; a 4096^3 image space) is refused
    from the description and the file's header, naming the field, before any network or space exists."""
    from ibvs_gym.rl import description, policy_io

    save_policy(_policy(), tmp_path / "p.safetensors", tmp_path / "p.json")
    desc = json.loads((tmp_path / "p.json").read_text())
    desc.update(change)
    (tmp_path / "p.json").write_text(json.dumps(desc))
    built = []
    monkeypatch.setattr(policy_io, "build", lambda d: built.append(d))
    monkeypatch.setattr(description.spaces, "Box", lambda *a, **k: built.append(a))
    with pytest.raises(ValueError, match=field):
        load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")
    assert not built


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e38])
def test_non_finite_or_absurd_weights_are_refused_at_load_time(tmp_path, bad):
    save_policy(_policy(), tmp_path / "p.safetensors", tmp_path / "p.json")
    state = load_file(tmp_path / "p.safetensors")
    state["action_net.weight"][0, 0] = bad
    save_file(state, tmp_path / "p.safetensors")
    with pytest.raises(ValueError, match=r"'action_net\.weight' holds"):
        load_policy_files(tmp_path / "p.safetensors", tmp_path / "p.json")


@pytest.mark.parametrize("commit", ["0123456789ab-dirty", "unknown", "", None])
def test_a_manifest_entry_trained_at_a_modified_checkout_is_refused(tmp_path, commit):
    save_policy(_policy(), tmp_path / "p.safetensors", tmp_path / "p.json")
    entry = {"weights": "p.safetensors", "description": "p.json", "algo": "ppo", "seed": 0, "commit": commit}
    (tmp_path / "manifest.json").write_text(json.dumps({"checkpoints": [entry]}))
    with pytest.raises(ValueError, match="clean commit"):
        read_manifest(tmp_path)
    entry["commit"] = "0123456789ab"
    (tmp_path / "manifest.json").write_text(json.dumps({"checkpoints": [entry]}))
    assert read_manifest(tmp_path)[0]["commit"] == "0123456789ab"


@pytest.mark.parametrize("name", ["../outside.safetensors", "/etc/passwd", "sub/../../x", "link.safetensors", 3])
def test_manifest_paths_must_stay_inside_their_folder(tmp_path, name):
    folder = tmp_path / "ck"
    folder.mkdir()
    save_policy(_policy(), tmp_path / "outside.safetensors", tmp_path / "outside.json")
    (folder / "link.safetensors").symlink_to(tmp_path / "outside.safetensors")
    entry = {"weights": name, "description": "p.json", "algo": "ppo", "seed": 0, "residual": False}
    (folder / "manifest.json").write_text(json.dumps({"checkpoints": [entry]}))
    with pytest.raises(ValueError, match="weights"):
        read_manifest(folder)
    with pytest.raises(ValueError, match="weights"):
        load_policy(folder, entry)


def test_describe_names_only_known_classes():
    d = describe(_policy())
    assert d["class"] == "ErrorGainPolicy" and d["features_extractor"] == "FeatureErrorExtractor"
    assert json.loads(json.dumps(d)) == d  # plain JSON


def test_load_policy_by_name_or_path_gives_the_benchmarks_predictor():
    """ibvs_gym.load_policy: every shipped name loads, acts as the benchmark's loader, and residual
    ones come with the base their manifest entry names."""
    import ibvs_gym
    from ibvs_gym.rl.residual import ResidualPolicy
    from ibvs_gym.rl.shipped import ALGOS, shipped_names

    obs = _observations(8)
    by_algo = load_policies(SHIPPED)
    entries = {Path(e["weights"]).stem: e for e in read_manifest(SHIPPED)}
    assert sorted(shipped_names(SHIPPED)) == sorted(entries) and set(entries) <= set(shipped_names())
    for name, entry in entries.items():
        policy = ibvs_gym.load_policy(name)
        ref = dict(by_algo[ALGOS[entry["algo"]]])[entry["seed"]]
        np.testing.assert_array_equal(
            policy.predict(obs, deterministic=True)[0], ref.predict(obs, deterministic=True)[0]
        )
        assert isinstance(policy, ResidualPolicy) == bool(entry["residual"]), name
        if entry["residual"]:
            assert (
                policy.base.controller.interaction
                == {"IBVS current": "current", "IBVS mean": "mean"}[entry.get("residual_base", "IBVS current")]
            )
    by_path = ibvs_gym.load_policy(str(SHIPPED / "residual_ppo_separating_seed1.safetensors"))
    assert isinstance(by_path, ResidualPolicy) and by_path.base.controller.gain == 8.0


def test_load_policy_refuses_what_the_manifest_does_not_describe(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    import ibvs_gym

    with pytest.raises(ValueError, match="not a shipped policy"):
        ibvs_gym.load_policy("ppo_seed99")
    shutil.copy(SHIPPED / "ppo_seed0.safetensors", tmp_path / "ppo_seed0.safetensors")
    with pytest.raises(FileNotFoundError, match="no shipped checkpoints"):
        ibvs_gym.load_policy(str(tmp_path / "ppo_seed0.safetensors"))  # no manifest: base unknown
    # SB3's own loaders fail loudly on the tensor files instead of building another network
    with pytest.raises(ValueError, match="zip"):
        PPO.load(SHIPPED / "ppo_seed0.safetensors")
    with pytest.raises(KeyError):
        ActorCriticPolicy.load(SHIPPED / "ppo_seed0.safetensors")


def _manifest(tmp_path, **change):
    save_policy(_policy(), tmp_path / "p.safetensors", tmp_path / "p.json")
    entry = {
        "weights": "p.safetensors",
        "description": "p.json",
        "algo": "ppo",
        "seed": 0,
        "commit": "0123456789ab",
        "residual": False,
    }
    entry.update(change)
    for k in [k for k, v in change.items() if v is KeyError]:
        del entry[k]
    (tmp_path / "manifest.json").write_text(json.dumps({"checkpoints": [entry]}))


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"seed": "abc"}, "'seed'"),
        ({"seed": KeyError}, "'seed'"),
        ({"seed": -1}, "'seed'"),
        ({"seed": True}, "'seed'"),
        ({"seed": 10**7}, "'seed'"),
        ({"commit": "anything goes"}, "not a git commit"),
        ({"commit": "rm -rf /"}, "not a git commit"),
        ({"residual": "yes"}, "'residual'"),
        ({"residual": True, "residual_scale": "0.3"}, "'residual_scale'"),
        ({"residual": True, "residual_scale": 0.3, "residual_base": "line IBVS current"}, "residual_base"),
        ({"residual": True, "residual_scale": 0.3, "residual_gain": float("nan")}, "'residual_gain'"),
        ({"wall_s": float("inf")}, "'wall_s'"),
        ({"validation_tier": 3}, "'validation_tier'"),
        ({"env_kwargs": [1]}, "'env_kwargs'"),
    ],
)
def test_a_manifest_entry_is_checked_field_by_field(tmp_path, change, field):
    """A manifest's fields are checked where they are read, each error naming its field (a seed "abc"
    was a bare int() error, a missing one a KeyError, and any string passed as a commit)."""
    _manifest(tmp_path, **change)
    with pytest.raises(ValueError, match=re.escape(field)):
        read_manifest(tmp_path)
    with pytest.raises(ValueError, match=re.escape(field)):
        load_policies(tmp_path)


def test_a_manifest_commit_may_be_a_hash_or_git_describe(tmp_path):
    for commit in ("0123456", "0123456789abcdef0123456789abcdef01234567", "v0.1.0-12-g0123456789ab"):
        _manifest(tmp_path, commit=commit)
        assert read_manifest(tmp_path)[0]["commit"] == commit


def test_every_shipped_policy_has_a_unique_name_that_loads_it():
    """shipped_names() covers every shipped folder (the main one bare, the others prefixed), each name once,
    each loading the policy of its folder's manifest with that manifest's env id: the arm's ppo_seed0 is not
    PointServo's."""
    import ibvs_gym
    from ibvs_gym.rl.shipped import shipped_folders, shipped_names

    names = shipped_names()
    assert len(names) == len(set(names))
    expected = {
        (f"{prefix}/" if prefix else "") + Path(e["weights"]).stem: e["env_id"]
        for prefix, folder in shipped_folders().items()
        for e in read_manifest(folder)
    }
    assert sorted(expected) == sorted(names) and {"ArmServo-v0", "assumptions", "fast", ""} <= set(shipped_folders())
    for name in names:
        assert ibvs_gym.load_policy(name).env_id == expected[name], name
    assert ibvs_gym.load_policy("ArmServo-v0/ppo_seed0").env_id == "ibvs_gym/ArmServo-v0"
    assert ibvs_gym.load_policy("ppo_seed0").env_id == "ibvs_gym/PointServo-v0"
    with pytest.raises(ValueError, match="no shipped folder 'nowhere'"):
        ibvs_gym.load_policy("nowhere/ppo_seed0")
