"""Heavy closed-loop checks (marker ``slow``; run by ``make test-slow`` and in CI)."""

import numpy as np
import pytest

from ibvs_gym.controllers import IBVS, AdaptiveGain
from ibvs_gym.geometry import se3
from ibvs_gym.sim import KinematicSim, desired_features, run_servo, square_target

TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])


@pytest.mark.slow
@pytest.mark.parametrize("gain", [0.5, AdaptiveGain(4.0, 0.4, 30.0)])
@pytest.mark.parametrize("interaction", ["current", "desired", "mean", "mpj"])
def test_batched_closed_loop_equals_single_runs(rng, interaction, gain):
    """256 cameras servoed together stop at the same iteration as each one servoed alone."""
    b = 256
    T = se3.from_translation_thetau(
        np.c_[rng.uniform(-0.15, 0.15, (b, 2)), rng.uniform(0.6, 1.3, b)],
        np.c_[rng.uniform(-0.2, 0.2, (b, 2)), rng.uniform(-1.2, 1.2, b)],
    )
    ctrl = IBVS(interaction, gain)
    singles = [run_servo(ctrl, TARGET, t, T_CD_O, max_iterations=1500) for t in T]
    sim = KinematicSim(TARGET)
    sim.reset(T)
    xys, zs = desired_features(TARGET, T_CD_O)
    stopped = np.full(b, -1)
    for k in range(1501):
        xy, z = sim.observe()
        twist = ctrl.control(xy, z, xys, zs)
        err = ((xy - xys) ** 2).sum(axis=(1, 2))
        newly = (stopped < 0) & (err < 1e-4)
        stopped[newly] = k
        if (stopped >= 0).all():
            break
        twist[stopped >= 0] = 0.0
        sim.step(twist)
    expected = np.array([r.iterations if r.converged else -1 for r in singles])
    assert (expected >= 0).mean() > 0.9
    np.testing.assert_array_equal(stopped, expected)
