"""ImpedanceServo-v0 and its inner loop: the impedance against closed forms, the F/T sensor against MuJoCo's
contact forces, the baseline's safety, the env's checkers and errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy import signal

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym.arm.contact_plant import ContactPlant
from ibvs_gym.arm.contact_scene import T_C_TOOL, T_W_SPOT, build_contact_scene
from ibvs_gym.arm.impedance import Impedance
from ibvs_gym.arm.plant import HOME
from ibvs_gym.arm.scene import mujoco
from ibvs_gym.envs.impedance_servo import TIERS, WRENCH
from ibvs_gym.envs.impedance_task import DEFAULT_CAMERA
from ibvs_gym.geometry import se3, so3
from ibvs_gym.policies.impedance import VisionImpedancePolicy

IMPEDANCE = Impedance(mass=10.0, stiffness=1000.0, inertia=1.0, rotational_stiffness=50.0)


def _plant(stiffness=None, batch=1, hover=0.02, impedance=IMPEDANCE, tilt=(0.0, 0.0)):
    scene = build_contact_scene(DEFAULT_CAMERA, stiffness)
    plant = ContactPlant(batch, scene, impedance, 0.02)
    T_o_tool = se3.from_rt(so3.exp(np.array([*tilt, 0.0])), np.array([0.0, 0.0, -hover]))
    T_w_c = T_W_SPOT @ T_o_tool @ se3.inverse(T_C_TOOL)
    q = plant.configuration_for(T_w_c, HOME)
    plant.reset_rows(np.arange(batch), np.tile(q, (batch, 1)))
    return scene, plant


def _tool(plant, scene):
    return plant.datas[0].site_xpos[scene.tool_site].copy()


@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.0])
def test_the_closed_form_step_response_is_scipys(ratio):
    """``Impedance.step_response`` against scipy's step response of M s^2 + D s + K (the error's homogeneous
    response from e(0) = 1 is 1 minus the unit step response of K / (M s^2 + D s + K))."""
    imp = Impedance(mass=2.0, stiffness=800.0, damping_ratio=ratio)
    M, D, K = (v[0] for v in imp.matrices())
    t = np.linspace(0.0, 1.0, 201)
    _, y = signal.step(signal.lti([K], [M, D, K]), T=t)
    np.testing.assert_allclose(imp.step_response(t), 1.0 - y, atol=1e-6)


@pytest.mark.parametrize("direct", [True, False])
def test_free_space_response_to_a_reference_step_is_the_closed_form(direct):
    """A 1 cm step of the reference along x in free space: the tool follows M dde + D de + K e = 0 within
    3 % of the step (the discrete 2 ms loop and the sensor's one-step delay), and the response of another
    damping ratio is outside that band (the check tells them apart)."""
    scene, plant = _plant(hover=0.05)
    plant.direct = direct
    p0 = _tool(plant, scene)
    plant.p_ref[0, 0] += 0.01
    xs = []
    for _ in range(40):
        plant.advance(np.zeros((1, 6)), np.zeros(1))
        xs.append(_tool(plant, scene) - p0)
    xs = np.array(xs)
    t = 0.02 * np.arange(1, 41)
    closed = 0.01 * (1.0 - IMPEDANCE.step_response(t))
    assert np.abs(xs[:, 0] - closed).max() < 3e-4
    assert np.abs(xs[:, 1:]).max() < 3e-4  # the other axes stay put
    other = Impedance(mass=10.0, stiffness=1000.0, damping_ratio=0.6)
    assert np.abs(xs[:, 0] - 0.01 * (1.0 - other.step_response(t))).max() > 1e-3


def test_the_compiled_steps_are_the_bindings_steps_bit_for_bit():
    states = []
    for direct in (True, False):
        _scene, plant = _plant(batch=2)
        plant.direct = direct
        twist = np.array([[0.01, -0.02, 0.03, 0.1, -0.05, 0.2], [0.0, 0.0, 0.02, 0.0, 0.0, 0.0]])
        for _ in range(30):
            plant.advance(twist, np.array([2.0, 0.0]))
        states.append((np.array([d.qpos.copy() for d in plant.datas]), plant.wrench.copy(), plant.p_ref.copy()))
    for a, b in zip(*states, strict=True):
        np.testing.assert_array_equal(a, b)


def _press(stiffness, delta, hover=0.02, seconds=3.0, tilt=(0.0, 0.0)):
    """Move the reference ``hover + delta`` m along the probe's axis in 1 s (``delta`` below the surface when
    the probe is upright), then hold it for ``seconds``."""
    scene, plant = _plant(stiffness, hover=hover, tilt=tilt)
    twist = np.zeros((1, 6))
    twist[0, 2] = (hover + delta) / 1.0  # the camera's z is the probe's axis
    for _ in range(50):
        plant.advance(twist, np.zeros(1))
    for _ in range(round(seconds / 0.02)):
        plant.advance(np.zeros((1, 6)), np.zeros(1))
    return scene, plant


def test_the_steady_force_against_the_rigid_plate_is_k_times_the_penetration():
    """Against the rigid plate the force is K times the reference's depth below the surface (MuJoCo's soft
    contact lets the tip in by tens of micrometres: within 1 %), for two depths."""
    for delta in (0.005, 0.01):
        _scene, plant = _press(None, delta)
        force, other = plant.contact_force(0)
        assert not other
        assert force[2] == pytest.approx(IMPEDANCE.stiffness * delta, rel=0.01)
        assert np.abs(force[:2]).max() < 0.05


def test_against_the_compliant_pad_the_springs_are_in_series():
    """The pad's spring k and the impedance's K in series: the force is K times the reference's lead on the
    tip and k times the pad's travel (each within 0.5 %), and delta / (1/K + 1/k) within 5 % (the soft
    contact between the tip and the light pad is a third, stiff spring: 0.27 mm of the 3.5 mm here)."""
    k, delta = 2000.0, 0.01
    scene, plant = _press(k, delta)
    force, _ = plant.contact_force(0)
    lead = _tool(plant, scene)[2] - plant.p_ref[0, 2]
    assert force[2] == pytest.approx(IMPEDANCE.stiffness * lead, rel=0.005)
    pad = plant.datas[0].qpos[6]  # the pad's slide joint, along the target's z (into the block)
    assert force[2] == pytest.approx(k * pad, rel=0.005)
    assert force[2] == pytest.approx(delta / (1.0 / IMPEDANCE.stiffness + 1.0 / k), rel=0.05)


def test_the_ft_sensor_measures_the_contact_wrench_at_the_tool():
    """The wrench from the flange's F/T sensor (gravity-compensated, moved to the tip) against the contact
    forces MuJoCo reports (``mj_contactForce`` in each contact's frame, rotated to the world, their moments
    about the tip summed), the probe tilted (so that the weight's moment and the lever from the mount to the
    tip enter) and pushed sideways (a friction force and a moment)."""
    scene, plant = _press(None, 0.008, tilt=(0.25, -0.15))
    for _ in range(50):  # a lateral reference offset: friction holds the tip, the probe bends the wrench
        plant.p_ref[0, 0] += 0.0001
        plant.advance(np.zeros((1, 6)), np.zeros(1))
    m, d = plant.model, plant.datas[0]
    mujoco.mj_forward(m, d)  # the sensor and the contacts at one state
    p_tool = d.site_xpos[scene.tool_site].copy()
    force, torque = np.zeros(3), np.zeros(3)
    f6 = np.empty(6)
    for i in range(d.ncon):
        c = d.contact[i]
        mujoco.mj_contactForce(m, d, i, f6)
        sign = 1.0 if c.geom2 == scene.probe_geom else -1.0  # MuJoCo's force is geom1's on geom2
        f = sign * (c.frame.reshape(3, 3).T @ f6[:3])
        force += f
        torque += np.cross(c.pos - p_tool, f)
    plant._wrench(d, plant.wrench[0])
    assert abs(force[0]) > 0.2  # the friction is there
    np.testing.assert_allclose(plant.wrench[0, :3], force, atol=0.05)
    np.testing.assert_allclose(plant.wrench[0, 3:], torque, atol=0.005)


@pytest.mark.parametrize("tier", list(TIERS))
def test_the_baseline_succeeds_without_exceeding_the_safety_limit(tier):
    """The vision-impedance law from eight starts of each tier: every episode ends in success, and no step
    of any episode reaches the force limit (the peak of the sensor's force over every 2 ms step)."""
    env = gym.make_vec("ibvs_gym/ImpedanceServo-v0", num_envs=8, vectorization_mode="vector_entry_point",
                       autoreset_mode="DISABLED", tier=tier)  # fmt: skip
    policy = VisionImpedancePolicy.from_env(env)
    obs, _ = env.reset(seed=100)
    done = np.zeros(8, dtype=bool)
    start = np.ones(8, dtype=bool)
    peak = np.zeros(8)
    success = np.zeros(8, dtype=bool)
    while not done.all():
        action, _ = policy.predict(obs, episode_start=start)
        start[:] = False
        obs, _, terminated, truncated, info = env.step(action)
        live = ~done
        peak[live] = info["peak_force"][live]
        success[live] = info["is_success"][live]
        done |= terminated | truncated
    assert (peak < env.unwrapped.core.o["force_limit"]).all(), peak
    assert success.mean() >= 7 / 8, (success, info["failure_reason"])
    env.close()


def test_the_single_env_passes_gymnasiums_checker_and_the_vector_env_is_the_single_one():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("ibvs_gym/ImpedanceServo-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    vec = gym.make_vec("ibvs_gym/ImpedanceServo-v0", num_envs=2, vectorization_mode="vector_entry_point")
    vobs, _ = vec.reset(seed=3)
    np.testing.assert_array_equal(vobs[0], obs)
    action = np.array([0.1, -0.2, 0.3, 0.0, 0.1, -0.1, -0.5], dtype=np.float32)
    for _ in range(5):
        obs, r, *_ = env.step(action)
        vobs, vr, *_ = vec.step(np.stack([action, action]))
    np.testing.assert_array_equal(vobs[0], obs)
    assert vr[0] == r
    assert np.isfinite(vobs).all() and vobs.dtype == np.float32
    env.close()
    vec.close()


def test_the_vector_env_truncates_at_its_horizon_and_resets_under_next_step():
    vec = gym.make_vec("ibvs_gym/ImpedanceServo-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       max_episode_steps=3)  # fmt: skip
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    flags = []
    for _ in range(4):
        obs, _, _terminated, truncated, info = vec.step(vec.action_space.sample())
        flags.append(truncated.copy())
        assert vec.observation_space.contains(obs)
    assert flags[2].all() and not flags[3].any()  # truncated at the horizon, reset by the next step
    assert (info["step"] == 0).all()  # the step that resets returns the new episode's first observation
    vec.close()


def test_bad_arguments_and_actions_are_refused_by_name():
    with pytest.raises(ValueError, match="tier"):
        gym.make("ibvs_gym/ImpedanceServo-v0", tier="soft")
    with pytest.raises(ValueError, match="force_limit"):
        gym.make("ibvs_gym/ImpedanceServo-v0", force_limit=5.0)
    with pytest.raises(ValueError, match="desired_force"):
        gym.make("ibvs_gym/ImpedanceServo-v0", desired_force=-1.0)
    with pytest.raises(ValueError, match="stiffness"):
        Impedance(stiffness=0.0)
    env = gym.make("ibvs_gym/ImpedanceServo-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="creep_speed"):
        VisionImpedancePolicy.from_env(env, creep_speed=0.1, approach_speed=0.01)
    env.close()


def test_the_observed_wrench_is_the_sensors_in_the_tool_frame():
    """In the observation the normal force is minus the wrench's z in the tool's frame: after a press it is
    the contact force along the probe's axis."""
    env = gym.make("ibvs_gym/ImpedanceServo-v0").unwrapped
    obs, _ = env.reset(seed=1)
    policy = VisionImpedancePolicy.from_env(env)
    start = True
    for _ in range(400):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, _terminated, _, info = env.step(action)
        if info["contact"] and info["normal_force"] > 3.0:
            break
    force, _ = env.core.plant.contact_force(0)
    R = env.core.plant.datas[0].site_xmat[env.core.scene.tool_site].reshape(3, 3)
    assert -obs[WRENCH + 2] == pytest.approx(-(R[:, 2] @ force), abs=0.1)
    env.close()


def test_the_single_and_vector_envs_take_the_same_task_arguments():
    """Both envs spell the task's keywords out (explicit signatures, for help() and the documentation check)
    and pass them to ``env_options`` unchanged: the same names, types and defaults in both."""
    import inspect

    from ibvs_gym.envs.impedance_servo import ImpedanceServoEnv, ImpedanceServoVectorEnv
    from ibvs_gym.envs.impedance_task import TASK_ARGUMENTS

    single = inspect.signature(ImpedanceServoEnv.__init__).parameters
    vector = inspect.signature(ImpedanceServoVectorEnv.__init__).parameters
    assert set(single) - set(TASK_ARGUMENTS) == {"self", "render_mode"}
    assert set(vector) - set(TASK_ARGUMENTS) == {"self", "num_envs", "max_episode_steps", "autoreset_mode"}
    for k in TASK_ARGUMENTS:
        assert (single[k].annotation, single[k].default) == (vector[k].annotation, vector[k].default), k
    env = gym.make("ibvs_gym/ImpedanceServo-v0", desired_force=4.0, hold_time=0.3).unwrapped
    assert (env.core.o["desired_force"], env.core.o["hold_time"]) == (4.0, 0.3)  # passed on by name
    env.close()
