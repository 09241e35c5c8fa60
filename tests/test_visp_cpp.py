"""ibvs-gym's closed IBVS loop against ViSP 3.5.0's own, run side by side: the C++ program of
``benchmarks/visp/ibvs_loop.cpp`` (vpPoint::track, vpFeatureBuilder, vpServo::computeControlLaw,
vpSimulatorCamera::setVelocity) built against Debian's libvisp-dev, which ``.ci/run`` installs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import speed
import visp_cpp

from ibvs_gym.controllers import IBVS
from ibvs_gym.sim import KinematicSim, desired_features


def test_the_loop_commands_visps_twists_iteration_by_iteration():
    """300 iterations of tutorial-ibvs-4pts (it converges in 191): every twist equal to ViSP's to 1e-12."""
    why = visp_cpp.available()
    assert why is None, f"the side-by-side with ViSP needs libvisp-dev (.ci/run installs it): {why}"
    theirs = visp_cpp.trace(300)
    sim = KinematicSim(speed.TARGET, dt=speed.DT)
    sim.reset(speed.T_C_O)
    xys, zs = desired_features(speed.TARGET, speed.T_CD_O)
    ctrl = IBVS("current", 0.5)
    ours = []
    for _ in range(300):
        xy, z = sim.observe()
        ours.append(ctrl.control(xy[0], z[0], xys, zs))
        sim.step(ours[-1][None])
    assert theirs.shape == (300, 6)
    np.testing.assert_allclose(np.array(ours), theirs, rtol=0, atol=1e-12)
    # the servo did its work: from 0.5 rad/s about z to a standstill
    assert abs(theirs[0, 5]) > 0.5 and np.abs(theirs[-1]).max() < 1e-3
