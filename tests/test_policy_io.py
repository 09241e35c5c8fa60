"""Shipped policies as tensors + JSON: round trips, and crafted files refused without running anything."""

import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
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
    [{"class": "os.system"}, {"activation_fn": "builtins.eval"}, {"features_extractor": "subprocess.Popen"},
     {"extra": 1}, {"net_arch": ["__import__('os')"]}, {"format": "pickle"}],
)  # fmt: skip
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
    with pytest.raises(ValueError, match="shape"):
        load_policy_files(tmp_path / "b.safetensors", tmp_path / "a.json")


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
    assert sorted(shipped_names()) == sorted(entries)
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
