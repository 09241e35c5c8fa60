"""ImpedanceServo-v0's native vector env, env-steps per second, measured in one run.

Each env step is 10 MuJoCo steps of every arm (dt = 0.02 s at 2 ms), the impedance law's torques recomputed
at each (``arm.mujoco_direct.contact_substeps``). Measured here: the plant alone (``ContactPlant.advance``),
the whole vector env step on one core, and two processes side by side on the two cores (their rates added:
what a vector env split over the two cores reaches), each with the vision-impedance baseline acting (so the
arms approach, touch and press: contact steps cost more than free-space ones). Issue 26's target: >= 2,000
env-steps/s in physics mode on 2 cores.

Usage: ``.venv/bin/python benchmarks/impedance_speed.py [--envs 64] [--steps 200]`` (also ``make speed``).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

TARGET = 2000.0


def _rate(envs: int, steps: int) -> tuple[float, float]:
    """(env-steps/s of the whole env with the baseline acting, of the plant alone), after a warm-up."""
    import gymnasium as gym
    import numpy as np

    import ibvs_gym  # noqa: F401
    from ibvs_gym.policies.impedance import VisionImpedancePolicy

    env = gym.make_vec("ibvs_gym/ImpedanceServo-v0", num_envs=envs, vectorization_mode="vector_entry_point")
    policy = VisionImpedancePolicy.from_env(env)
    obs, _ = env.reset(seed=0)
    start = np.ones(envs, dtype=bool)
    for _ in range(5):  # compile and warm up
        action, _ = policy.predict(obs, episode_start=start)
        obs, *_ = env.step(action)
        start[:] = False
    t0 = time.perf_counter()
    for _ in range(steps):
        action, _ = policy.predict(obs, episode_start=start)
        obs, _, terminated, truncated, _ = env.step(action)
        start = terminated | truncated
    whole = envs * steps / (time.perf_counter() - t0)
    plant = env.unwrapped.core.plant
    twist, push = np.zeros((envs, 6)), np.zeros(envs)
    t0 = time.perf_counter()
    for _ in range(steps):
        plant.advance(twist, push)
    alone = envs * steps / (time.perf_counter() - t0)
    env.close()
    return whole, alone


def _worker(args: tuple[int, int]) -> float:
    return _rate(*args)[0]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args(argv)
    whole, alone = _rate(args.envs, args.steps)
    print(
        f"ImpedanceServo-v0, {args.envs} envs on one core: the whole env step with the baseline acting "
        f"{whole:,.0f} env-steps/s; the plant alone, the arms as those episodes left them (most pressing) "
        f"{alone:,.0f} env-steps/s"
    )
    with mp.get_context("spawn").Pool(2) as pool:
        two = sum(pool.map(_worker, [(args.envs, args.steps)] * 2))
    verdict = "met" if two >= TARGET else "not met"
    print(
        f"two processes on the two cores: {two:,.0f} env-steps/s; target >= {TARGET:,.0f}: {verdict} "
        f"({two / TARGET:.2f} of it)"
    )


if __name__ == "__main__":
    main()
