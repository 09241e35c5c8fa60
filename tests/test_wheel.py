"""The built wheel works away from the checkout: shipped policies and the zoo config travel in it."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

from ibvs_gym.baselines import BASELINES

ROOT = Path(__file__).parent.parent

PROBE = """
import json, numpy as np, gymnasium as gym, ibvs_gym
from ibvs_gym.rl import shipped, zoo
env = gym.make("ibvs_gym/PointServo-v0", tier="flip_noisy")
obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
actions = {n: ibvs_gym.load_policy(n).predict(obs, deterministic=True)[0].tolist()
           for n in ("ppo_seed0", "residual_ppo_separating_seed1")}
arm = gym.make("ibvs_gym/ArmServo-v0")  # its MJCF is package data too
arm_obs = arm.reset(seed=0)[0].tolist()
from ibvs_gym.benchmark import analytic, cli  # the benchmark's library and command line travel in the wheel
bench = {"cli": cli.__file__, "controllers": len(analytic.controllers())}
print(json.dumps({"bench": bench, "package": ibvs_gym.__file__, "shipped": str(shipped.SHIPPED),
                  "zoo": sorted(zoo.hyperparams), "names": len(shipped.shipped_names()), "actions": actions,
                  "arm": arm_obs,
                  "mjcf": str(__import__("ibvs_gym.arm.scene").arm.scene.MJCF_PATH)}))
"""


def test_the_wheel_carries_the_shipped_policies_and_the_zoo_config(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(tmp_path / "w")],
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp_path / "w").glob("ibvs_gym-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}  # ahead of the checkout's editable install
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["package"].startswith(str(site)) and got["shipped"].startswith(str(site))
    assert got["zoo"] == ["ibvs_gym/ArmServo-v0", "ibvs_gym/PointServo-v0", "ibvs_gym/PointTracking-v0"]
    from ibvs_gym.rl.shipped import shipped_names

    # every shipped folder travels in the wheel: the checkout's names, all of them
    assert got["names"] == len(shipped_names()) and got["mjcf"].startswith(str(site))
    assert got["bench"]["cli"].startswith(str(site)) and got["bench"]["controllers"] == len(
        [n for n, b in BASELINES.items() if b.law.controller is not None]
    )  # the analytic part's controllers, as the checkout's registry has them

    import gymnasium as gym

    import ibvs_gym

    np.testing.assert_array_equal(got["arm"], gym.make("ibvs_gym/ArmServo-v0").reset(seed=0)[0])
    env_ = gym.make("ibvs_gym/PointServo-v0", tier="flip_noisy")
    obs = np.stack([env_.reset(seed=s)[0] for s in range(8)])
    for name, actions in got["actions"].items():  # the same weights as the checkout's
        expected = ibvs_gym.load_policy(name).predict(obs, deterministic=True)[0]
        np.testing.assert_array_equal(np.asarray(actions, dtype=np.float32), expected)
