"""Speed of the environments and the batched baseline policy, measured side by side in one run.

- ``env.step`` of one ``gym.make("ibvs_gym/PointServo-v0")`` (with gymnasium's wrappers), steps/s;
- the native vector env at 1024 envs against gymnasium's ``SyncVectorEnv`` of the same env, env-steps/s;
- ``IBVSPolicy.predict`` on a batch of 1024 observations, decisions/s;
- the MuJoCo arm envs (native vector ArmServo in physics and kinematic mode, EyeToHand, rendered
  features at 64x64 to 640x480, pixel observations), env-steps/s, and MuJoCo's raw ``mj_step`` rate on
  the arm's model as the ceiling of the physics mode;
- the feature envs (lines, ellipses, image moments, the homography-based law, stereo): env-steps/s of the native vector
  env and decisions/s of the baseline policy (features, interaction matrix, law), batches of 1024.

Actions are drawn once beforehand (small, so episodes last); each figure is the best of several
repeats, and the ratios use numbers from this run only.

Targets (issue 3): >= 20 k steps/s single, the native vector env >= 50x SyncVectorEnv and
>= 2 M env-steps/s, >= 300 k IBVS decisions/s. Issue 12: ArmServo-v0 >= 3,000 env-steps/s without
rendering (both modes), rendered features >= 500 env-steps/s at 64x64.

Usage: ``.venv/bin/python benchmarks/env_speed.py [--repeats 5] [--envs 1024]``
"""

from __future__ import annotations

import argparse
import math
import time

import gymnasium as gym
import numpy as np

import ibvs_gym  # noqa: F401 - registers the envs
from ibvs_gym._io import measuring_parser, print_and_record
from ibvs_gym.arm.scene import mujoco
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.policies import IBVSPolicy


def best(fn, repeats: int) -> float:
    """Best seconds of fn() over repeats."""
    out = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def _camera(width: int, height: int) -> PinholeCamera:
    """PointServo's default camera (f = 800 px at 640x480, centred) scaled to width x height."""
    f = 800.0 * width / 640.0
    return PinholeCamera(fx=f, fy=f, cx=width / 2, cy=height / 2, width=width, height=height)


#: The arm envs measured: (label, env id, kwargs, vector?).
ARM_CASES = [
    ("ArmServo-v0 physics, native vector: env-steps", "ibvs_gym/ArmServo-v0", {}, True),
    ("ArmServo-v0 kinematic, native vector: env-steps", "ibvs_gym/ArmServo-v0", {"mode": "kinematic"}, True),
    ("EyeToHand-v0 physics, native vector: env-steps", "ibvs_gym/EyeToHand-v0", {}, True),
    *[
        (
            f"ArmServo-v0, rendered features {w}x{h}: env.step",
            "ibvs_gym/ArmServo-v0",
            {"features": "rendered", "camera": _camera(w, h)},
            False,
        )
        for w, h in ((64, 64), (84, 84), (160, 120), (640, 480))
    ],
    ("ArmServoPixels-v0 (112x84 images): env.step", "ibvs_gym/ArmServoPixels-v0", {}, False),
]


def arm_speeds(repeats: int, n: int = 16) -> list[tuple[str, float]]:
    """Env-steps/s of the MuJoCo envs (ARM_CASES): native vector envs of n arms (20 steps a repeat),
    single envs (200 steps a repeat), each after one untimed step (the renderer and the kernels warm)."""
    rng = np.random.default_rng(0)
    vacts = rng.uniform(-0.05, 0.05, (20, n, 6)).astype(np.float32)
    sacts = rng.uniform(-0.05, 0.05, (200, 6)).astype(np.float32)
    out = []
    for label, env_id, kwargs, vector in ARM_CASES:
        if vector:
            env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
            steps, acts = len(vacts) * n, vacts
        else:
            env = gym.make(env_id, **kwargs)
            steps, acts = len(sacts), sacts
        env.reset(seed=0)
        env.step(acts[0])
        out.append((label, steps / best(lambda e=env, a=acts: [e.step(x) for x in a], repeats)))
        env.close()
    return out


#: The feature envs measured: (label, env id, the baseline policy's class name in ibvs_gym.policies).
FEATURE_CASES = [
    ("LineServo-v0 (lines)", "ibvs_gym/LineServo-v0", "LineIBVSPolicy"),
    ("EllipseServo-v0 (ellipses of circles)", "ibvs_gym/EllipseServo-v0", "EllipseIBVSPolicy"),
    ("MomentServo-v0 (image moments)", "ibvs_gym/MomentServo-v0", "MomentIBVSPolicy"),
    ("PointServo-v0, homography-based law", "ibvs_gym/PointServo-v0", "HomographyVSPolicy"),
    ("StereoServo-v0 (stereo, disparity depth)", "ibvs_gym/StereoServo-v0", "StereoIBVSPolicy"),
]


def feature_speeds(repeats: int, n: int = 1024) -> list[tuple[str, float, float]]:
    """Per feature type: the native vector env's env-steps/s (observation included) and its baseline
    policy's decisions/s (the features' error, interaction matrix and law), batches of n."""
    from ibvs_gym import policies

    acts = np.random.default_rng(0).uniform(-0.05, 0.05, (10, n, 6)).astype(np.float32)
    out = []
    for label, env_id, cls in FEATURE_CASES:
        env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
        obs, _ = env.reset(seed=0)
        env_rate = len(acts) * n / best(lambda e=env: [e.step(a) for a in acts], repeats)
        policy = getattr(policies, cls).from_env(env)
        policy.predict(obs)
        policy_rate = 5 * n / best(lambda p=policy, o=obs: [p.predict(o) for _ in range(5)], repeats)
        out.append((label, env_rate, policy_rate))
        env.close()
    return out


def photometric_speeds(repeats: int) -> list[tuple[str, float]]:
    """Photometric servo iterations/s of one camera (render by warping, luminance, the LM law with L*
    fixed), at 320x240 (ViSP's example) and 84x84 (the same field of view)."""
    from ibvs_gym.controllers.photometric import photometric_twist
    from ibvs_gym.features.photometric import (
        PlaneRenderer,
        image_gradients,
        luminance,
        luminance_interaction_matrix,
    )

    out = []
    for w, h in ((320, 240), (84, 84)):
        f = 870.0 * w / 320.0
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        renderer = PlaneRenderer(K, w, h)
        T = np.eye(4)
        T[2, 3] = 1.0
        border = max(2, w // 32)
        I_star = renderer.render(T)
        L_star = luminance_interaction_matrix(*image_gradients(I_star), K, 1.0, border)
        s_star = luminance(I_star, border)
        T[0, 3] = 0.01

        def step(
            T: np.ndarray = T,
            r: PlaneRenderer = renderer,
            b: int = border,
            s: np.ndarray = s_star,
            L: np.ndarray = L_star,
        ) -> None:
            for _ in range(20):
                photometric_twist(luminance(r.render(T), b) - s, L, 30.0, 0.01)

        out.append((f"photometric servo iteration, {w}x{h}", 20 / best(step, repeats)))
    return out


def photometric_env_speeds(repeats: int, n: int = 64) -> list[tuple[str, float, float]]:
    """PhotometricServo-v0's native vector env (n rows): env-steps/s (each row's image rendered) and the
    photometric policy's decisions/s, per renderer, at 320x240 and 84x84."""
    from ibvs_gym.policies import PhotometricVSPolicy

    acts = np.random.default_rng(0).uniform(-0.05, 0.05, (5, n, 6)).astype(np.float32)
    out = []
    for renderer in ("opencv", "mujoco"):
        for w, h in ((320, 240), (84, 84)):
            env = gym.make_vec(
                "ibvs_gym/PhotometricServo-v0",
                num_envs=n,
                vectorization_mode="vector_entry_point",
                image_width=w,
                image_height=h,
                renderer=renderer,
            )
            obs, _ = env.reset(seed=0)
            env_rate = len(acts) * n / best(lambda e=env: [e.step(a) for a in acts], repeats)
            policy = PhotometricVSPolicy.from_env(env, 40.0)
            policy_rate = 5 * n / best(lambda p=policy, o=obs: [p.predict(o) for _ in range(5)], repeats)
            out.append((f"PhotometricServo-v0, {renderer}, {w}x{h}", env_rate, policy_rate))
            env.close()
    return out


def mj_step_ceiling(repeats: int) -> tuple[float, float]:
    """MuJoCo's raw rate on the arm's model: mj_step calls/s (one MjData, nstep=1000 in one call), and the
    env-steps/s they allow (the physics mode runs dt / timestep mj_steps per env step)."""
    env = gym.make("ibvs_gym/ArmServo-v0")
    env.reset(seed=0)
    plant = env.unwrapped.core.plant
    m, d = plant.model, plant.datas[0]
    per_s = 1000 / best(lambda: mujoco.mj_step(m, d, 1000), repeats)
    env.close()
    return per_s, per_s / round(plant.dt / m.opt.timestep)


def physics_ratio(repeats: int, n: int) -> tuple[float, float]:
    """(env-steps/s of ArmServo-v0's physics mode, n arms, its ratio to the mj_step ceiling), the two
    measured in turn, one repeat each, ``repeats`` times, the best of each kept: on this shared VM the
    speed of both drifts by up to 2x within a minute, and measuring them apart let the drift into the
    ratio."""
    acts = np.random.default_rng(0).uniform(-0.05, 0.05, (20, n, 6)).astype(np.float32)
    env = gym.make_vec("ibvs_gym/ArmServo-v0", num_envs=n, vectorization_mode="vector_entry_point")
    single = gym.make("ibvs_gym/ArmServo-v0")
    env.reset(seed=0)
    single.reset(seed=0)
    env.step(acts[0])
    plant = single.unwrapped.core.plant
    m, d = plant.model, plant.datas[0]
    t_env = t_mj = math.inf
    for _ in range(repeats):
        t_env = min(t_env, best(lambda: [env.step(a) for a in acts], 1))
        t_mj = min(t_mj, best(lambda: mujoco.mj_step(m, d, 1000), 1))
    env.close()
    single.close()
    rate = len(acts) * n / t_env
    ceiling = 1000 / t_mj / round(plant.dt / m.opt.timestep)
    return rate, rate / ceiling


def main() -> None:
    parser = measuring_parser(__doc__, "speed:env")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--envs", type=int, default=1024)
    args = parser.parse_args()
    print_and_record(lambda: run(args), args.readme, "speed:env")


def run(args: argparse.Namespace) -> None:
    """Measure and print (see the module docstring)."""
    n, r = args.envs, args.repeats
    # first, in a process that holds nothing else yet: measured after the other cases (their thousands of
    # envs alive), the same code read 0.72-0.78 where it reads 0.82-0.83 alone
    physics = {arms: physics_ratio(3 * r, arms) for arms in (16, 128)}
    rng = np.random.default_rng(0)

    env = gym.make("ibvs_gym/PointServo-v0")
    env.reset(seed=0)
    acts = rng.uniform(-0.05, 0.05, (2000, 6)).astype(np.float32)

    def single() -> None:
        for a in acts:
            _, _, te, tr, _ = env.step(a)
            if te or tr:
                env.reset()

    t_single = best(single, r) / len(acts)

    native = gym.make_vec("ibvs_gym/PointServo-v0", num_envs=n, vectorization_mode="vector_entry_point")
    native.reset(seed=0)
    vacts = rng.uniform(-0.05, 0.05, (50, n, 6)).astype(np.float32)

    def native_steps() -> None:
        for a in vacts:
            native.step(a)

    t_native = best(native_steps, r) / (len(vacts) * n)

    sync = gym.make_vec("ibvs_gym/PointServo-v0", num_envs=n, vectorization_mode="sync")
    sync.reset(seed=0)

    def sync_steps() -> None:
        for a in vacts[:5]:
            sync.step(a)

    t_sync = best(sync_steps, max(1, r // 2)) / (5 * n)

    obs, _ = native.reset(seed=1)
    policy = IBVSPolicy.from_env(native, "current")
    t_policy = best(lambda: [policy.predict(obs) for _ in range(20)], r) / (20 * n)

    print(f"ibvs-gym environment speed, best of {r} repeats, {n} envs for the vector figures\n")
    print(f"| {'what':52} | {'per second':>14} |")
    print(f"|{'-' * 54}|{'-' * 16}|")
    print(f"| {'gym.make PointServo-v0: env.step':52} | {1 / t_single:14,.0f} |")
    print(f"| {'native vector env (vector_entry_point): env-steps':52} | {1 / t_native:14,.0f} |")
    print(f"| {'SyncVectorEnv of the same env: env-steps':52} | {1 / t_sync:14,.0f} |")
    print(f"| {'IBVSPolicy.predict, batched: decisions':52} | {1 / t_policy:14,.0f} |")
    print()
    print(f"MuJoCo arm envs, best of {r} repeats (16 envs for the vector figures)\n")
    print(f"| {'what':60} | {'per second':>14} |")
    print(f"|{'-' * 62}|{'-' * 16}|")
    speeds = dict(arm_speeds(r))
    for what, per_s in speeds.items():
        print(f"| {what:60} | {per_s:14,.0f} |")
    mj_per_s, ceiling = mj_step_ceiling(r)
    print(f"| {'raw mj_step of the arm model (one MjData): calls':60} | {mj_per_s:14,.0f} |")
    print(f"| {'  the env-steps/s it allows (dt / timestep steps each)':60} | {ceiling:14,.0f} |")
    print()
    print(f"Feature envs, best of {r} repeats, {n} envs (observation and interaction matrix per step)\n")
    print(f"| {'feature type':40} | {'env-steps/s':>14} | {'policy decisions/s':>18} |")
    print(f"|{'-' * 42}|{'-' * 16}|{'-' * 20}|")
    for label, env_rate, policy_rate in feature_speeds(r, n):
        print(f"| {label:40} | {env_rate:14,.0f} | {policy_rate:18,.0f} |")
    print()
    for label, env_rate, policy_rate in photometric_env_speeds(r):
        print(f"| {label:40} | {env_rate:14,.0f} | {policy_rate:18,.0f} |")
    print()
    for label, rate in photometric_speeds(r):
        print(f"{label}: {rate:,.0f} /s (one camera: render, luminance, Levenberg-Marquardt law)")
    print()
    kinematic = speeds["ArmServo-v0 kinematic, native vector: env-steps"]
    # the physics ratio from the two measured in turn (physics_ratio): apart, the VM's slow spells land in
    # one of them and the ratio has read anywhere from 0.46 to 1.12 for the same code
    for arms, (rate, ratio) in physics.items():
        what = f"ArmServo physics / mj_step, {arms} arms:"
        print(f"{what:37} {ratio:6.2f}   ({rate:,.0f} env-steps/s in turn with the ceiling; target ratio >= 0.8)")
    what = "ArmServo kinematic / mj_step ceiling:"
    print(f"{what:37} {kinematic / ceiling:6.2f}   ({kinematic:,.0f} env-steps/s, target >= 3,000)")
    rendered = speeds["ArmServo-v0, rendered features 64x64: env.step"]
    print(f"rendered features 64x64:              {rendered:,.0f} env-steps/s (target >= 500)")
    print()
    print(f"single env.step:            {1 / t_single:12,.0f} steps/s      (target >= 20,000)")
    print(f"native vs SyncVectorEnv:    {t_sync / t_native:12.1f}x            (target >= 50x)")
    print(f"native vector env:          {1 / t_native:12,.0f} env-steps/s  (target >= 2,000,000)")
    print(f"batched IBVS policy:        {1 / t_policy:12,.0f} decisions/s  (target >= 300,000)")


if __name__ == "__main__":
    main()
