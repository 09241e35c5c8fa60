"""ibvs-gym's closed IBVS loop against ViSP 3.5.0's own, run side by side: the C++ program of
``benchmarks/visp/ibvs_loop.cpp`` (vpPoint::track, vpFeatureBuilder, vpServo::computeControlLaw,
vpSimulatorCamera::setVelocity) built against Debian's libvisp-dev, which ``.ci/run`` installs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import visp_cpp  # not speed.py: it sets MPLBACKEND=Agg at import, which the notebook tests' kernels inherit

from ibvs_gym.controllers import IBVS
from ibvs_gym.geometry import se3
from ibvs_gym.sim import KinematicSim, desired_features, square_target

# ViSP's tutorial-ibvs-4pts, as benchmarks/visp/ibvs_loop.cpp has it
TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
T_C_O = se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10.0, -10.0, 50.0]))


def test_the_loop_commands_visps_twists_iteration_by_iteration():
    """300 iterations of tutorial-ibvs-4pts (it converges in 191): every twist equal to ViSP's to 1e-12."""
    why = visp_cpp.available()
    assert why is None, f"the side-by-side with ViSP needs libvisp-dev (.ci/run installs it): {why}"
    theirs = visp_cpp.trace(300)
    sim = KinematicSim(TARGET, dt=0.04)
    sim.reset(T_C_O)
    xys, zs = desired_features(TARGET, T_CD_O)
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
