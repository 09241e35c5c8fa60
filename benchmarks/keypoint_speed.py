"""Cost per stage of the keypoint front end (``ibvs_gym.features.keypoints``), measured in one run.

One step of a keypoint env = render the current image (MuJoCo, ``MujocoPlaneRenderer``), detect and
describe its keypoints, match them against the desired image's with the ratio test, fit RANSAC's model.
Each stage is timed on its own (best of several repeats over a sequence of poses: the machine is shared,
the minimum is the least noisy estimate) at 160x120 and 320x240, with ORB and SIFT, and the steps per
second of one core follow from their sum; the 2-core figure runs two processes side by side and adds their
rates (what a vector env split over the two cores would reach). Then KeypointServo-v0's whole env step (its
native vector env) on one core and on two, on the plane and on the steps scene with the essential matrix
(``scene="steps", model="essential"``: a relief mesh to render, USAC's five-point fit). Issue 25's target:
>= 300 env-steps/s at 160x120 on 2 cores with ORB.

Usage: ``.venv/bin/python benchmarks/keypoint_speed.py [--repeats 5]`` (also ``make speed``).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from scipy.spatial.transform import Rotation

SIZES = ((160, 120), (320, 240))
POSES = 20


def _poses() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(POSES):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(np.deg2rad(rng.uniform(-10, 10, 3))).as_matrix()
        T[:3, 3] = [*rng.uniform(-0.03, 0.03, 2), rng.uniform(0.45, 0.6)]
        out.append(T)
    return out


def stages(width: int, height: int, detector: str, repeats: int) -> dict[str, float]:
    """Seconds per step of each stage (best of ``repeats`` passes over the poses), each timed through the front
    end's own steps (``_keypoints``, ``pairs``, ``fit``: what ``match`` calls in turn)."""
    from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer
    from ibvs_gym.features.keypoints import KeypointFrontEnd

    f = 300.0 * width / 320
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    renderer = MujocoPlaneRenderer(K, width, height)
    fe = KeypointFrontEnd(K, detector=detector, n_features=500)
    T_d = np.eye(4)
    T_d[2, 3] = 0.5
    fe.set_desired(renderer.render(T_d))
    poses = _poses()
    best = {"render": np.inf, "detect": np.inf, "match + ratio test": np.inf, "RANSAC": np.inf}
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            images = [renderer.render_gray(T) for T in poses]
            t1 = time.perf_counter()
            found = [fe._keypoints(img, "image") for img in images]
            t2 = time.perf_counter()
            paired = [fe.pairs(pts, desc) for pts, desc in found]
            t3 = time.perf_counter()
            for current, desired, _ in paired:
                fe.fit(desired, current)
            t4 = time.perf_counter()
            for name, dt in zip(best, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                best[name] = min(best[name], dt / len(poses))
    finally:
        renderer.close()
    return best


def _rate(args: tuple[int, int, str, int]) -> float:
    return 1.0 / sum(stages(*args).values())


def env_rate(args: tuple[int, str, int, dict]) -> float:
    """KeypointServo-v0's env-steps per second in one process: its native vector env of ``n`` rows at 160x120
    stepped with zero actions (best of ``repeats`` passes of 20 steps), the whole step (the plant, the task,
    render, detect, match, RANSAC, the observation)."""
    import gymnasium as gym

    import ibvs_gym  # noqa: F401  (registers the envs)

    n, detector, repeats, kwargs = args
    venv = gym.make_vec(
        "ibvs_gym/KeypointServo-v0", num_envs=n, vectorization_mode="vector_entry_point", detector=detector, **kwargs
    )
    venv.reset(seed=0)
    zero = np.zeros((n, 6), np.float32)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(20):
            venv.step(zero)
        best = min(best, (time.perf_counter() - t) / (20 * n))
    venv.close()
    return 1.0 / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"the keypoint front end per step, best of {args.repeats} passes over {POSES} poses (ms)\n")
    print("| image   | detector | render | detect | match + ratio test | RANSAC | steps/s, 1 core | steps/s, 2 cores |")
    print("|---------|----------|--------|--------|--------------------|--------|-----------------|------------------|")
    for width, height in SIZES:
        for detector in ("orb", "sift"):
            s = stages(width, height, detector, args.repeats)
            with mp.get_context("spawn").Pool(2) as pool:
                two = sum(pool.map(_rate, [(width, height, detector, args.repeats)] * 2))
            ms = {k: 1e3 * v for k, v in s.items()}
            print(
                f"| {width}x{height:<3} | {detector:8} | {ms['render']:6.2f} | {ms['detect']:6.2f} | "
                f"{ms['match + ratio test']:18.2f} | {ms['RANSAC']:6.2f} | {1 / sum(s.values()):15,.0f} | "
                f"{two:16,.0f} |"
            )
    print("\nKeypointServo-v0 at 160x120, 16 rows, zero actions (the whole env step)\n")
    print("| detector | scene                  | env-steps/s, 1 core | env-steps/s, 2 cores |")
    print("|----------|------------------------|---------------------|----------------------|")
    steps = {"scene": "steps", "model": "essential"}
    for detector, kwargs, scene in (("orb", {}, "plane"), ("sift", {}, "plane"), ("orb", steps, "steps, essential")):
        one = env_rate((16, detector, args.repeats, kwargs))
        with mp.get_context("spawn").Pool(2) as pool:
            two = sum(pool.map(env_rate, [(16, detector, args.repeats, kwargs)] * 2))
        print(f"| {detector:8} | {scene:22} | {one:19,.0f} | {two:20,.0f} |")
    print("\ntarget (issue 25): >= 300 env-steps/s at 160x120 on 2 cores with ORB")


if __name__ == "__main__":
    main()
