"""Strict inputs: every public entry point, fed bad values one argument at a time, either raises a
clear TypeError/ValueError that names the argument, or returns a finite result (hypothesis)."""

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ibvs_gym import baselines
from ibvs_gym.camera import PinholeCamera
from ibvs_gym.controllers import IBVS, PBVS, AdaptiveGain, estimate_pose, lstsq, saturate_twist, servo_law
from ibvs_gym.envs import Noise, ObservationLayout, PointServoEnv, PointServoGoalEnv, PointServoVectorEnv, RewardWeights
from ibvs_gym.evaluation import evaluate, rollout, wilson
from ibvs_gym.features import point_interaction_matrix, stack_features
from ibvs_gym.geometry import se3, so3
from ibvs_gym.policies import IBVSPolicy
from ibvs_gym.rl.residual import residual_action
from ibvs_gym.sim import KinematicSim, desired_features, run_servo, square_target

TARGET = square_target(0.2)
T_CD_O = se3.from_translation_thetau([0, 0, 0.75], [0, 0, 0])
T_C_O = se3.from_translation_thetau([0.05, -0.02, 0.9], [0.05, -0.05, 0.3])
XY, Z = desired_features(TARGET, T_C_O)
XYS, ZS = desired_features(TARGET, T_CD_O)
VENV = PointServoVectorEnv(1)
OBS, _ = VENV.reset(seed=0)

BAD = [
    None,
    "x",
    "1.0",
    True,
    math.nan,
    math.inf,
    -math.inf,
    -1.0,
    0.0,
    1e300,
    -1e300,
    3,
    1 + 2j,
    [1.0, [2.0, 3.0]],
    {"a": 1},
    [],
    np.zeros(0),
    np.zeros((2, 2, 2)),
    np.full((4, 4), np.nan),
    np.eye(4) * 2,
    np.diag([1.0, 1.0, -1.0, 1.0]),
    np.zeros((4, 4)),
    np.zeros((3, 3)),
    -np.eye(3),
    np.array([1e200, 0.0, 0.0]),
    np.zeros((4, 3)),
    np.ones((4, 3)),
    np.zeros(35),
    np.zeros((2, 34)),
    np.array([1 + 1j] * 6),
    ["nominal"],
    np.zeros((4, 2)),
    np.ones(6) * 1e308,
]


def _finite(value):
    """Every number reachable in a result is finite (arrays, tuples, dicts, floats)."""
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, tuple | list):
        return all(_finite(v) for v in value)
    if isinstance(value, np.ndarray) and value.dtype.kind in "fc":
        return bool(np.isfinite(value).all())
    if isinstance(value, float):
        return math.isfinite(value)
    return True


def _run_env(env):
    obs, _ = env.reset(seed=1)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, r, *_ = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
        out += [obs, r]
    return out


def _env_policy(**kw):
    env = PointServoEnv()
    return IBVSPolicy(env.observation_space, env.action_space, **{"max_linear": 1.0, "max_angular": 1.0, **kw}).predict(
        OBS[0]
    )


CASES = {
    "so3.exp": (lambda w: so3.exp(w), {"w": [0.1, 0.2, 0.3]}),
    "so3.log": (lambda R: so3.log(R), {"R": np.eye(3)}),
    "so3.skew": (lambda w: so3.skew(w), {"w": [0.1, 0.2, 0.3]}),
    "so3.inverse": (lambda R: so3.inverse(R), {"R": np.eye(3)}),
    "se3.exp": (lambda xi: se3.exp(xi), {"xi": np.ones(6) * 0.1}),
    "se3.log": (lambda T: se3.log(T), {"T": T_C_O}),
    "se3.inverse": (lambda T: se3.inverse(T), {"T": T_C_O}),
    "se3.adjoint": (lambda T: se3.adjoint(T), {"T": T_C_O}),
    "se3.from_rt": (lambda R, t: se3.from_rt(R, t), {"R": np.eye(3), "t": [0.0, 0.0, 1.0]}),
    "se3.from_translation_thetau": (lambda t, thetau: se3.from_translation_thetau(t, thetau),
                                    {"t": [0.0, 0.0, 1.0], "thetau": [0.0, 0.1, 0.0]}),
    "PinholeCamera": (lambda **k: PinholeCamera(**k), {"fx": 800.0, "fy": 800.0, "cx": 320.0, "cy": 240.0,
                                                      "width": 640, "height": 480}),
    "camera.normalize": (lambda uv: PinholeCamera().normalize(uv), {"uv": [[320.0, 240.0]]}),
    "camera.to_pixels": (lambda xy: PinholeCamera().to_pixels(xy), {"xy": [[0.1, 0.2]]}),
    "camera.project": (lambda P_c: PinholeCamera().project(P_c), {"P_c": [[0.1, 0.2, 1.0]]}),
    "camera.in_view": (lambda uv, margin: PinholeCamera().in_view(uv, margin), {"uv": [[1.0, 2.0]], "margin": 5.0}),
    "point_interaction_matrix": (lambda xy, Z: point_interaction_matrix(xy, Z), {"xy": XY, "Z": Z}),
    "stack_features": (lambda xy: stack_features(xy), {"xy": XY}),
    "IBVS": (lambda **k: IBVS(**k).control(XY, Z, XYS, ZS),
             {"interaction": "current", "gain": 0.5, "rcond": 1e-6, "damping": 0.0, "max_linear": 1.0}),
    "IBVS.control": (lambda **k: IBVS("mean").control(**k), {"xy": XY, "Z": Z, "xy_star": XYS, "Z_star": ZS}),
    "IBVS.continuous": (lambda continuous_start, t: IBVS(continuous_start=continuous_start).control(XY, Z, XYS, t=t),
                        {"continuous_start": 4.0, "t": 0.1}),
    "AdaptiveGain": (lambda **k: AdaptiveGain(**k)(1.0),
                     {"gain_at_zero": 4.0, "gain_at_inf": 0.4, "slope_at_zero": 30.0}),
    "PBVS": (lambda **k: PBVS(**k).control(XY, None, XYS),
             {"object_points": TARGET, "gain": 0.5, "translation": "camera", "max_angular": 1.0}),
    "PBVS.control": (lambda xy, xy_star: PBVS(TARGET).control(xy, None, xy_star), {"xy": XY, "xy_star": XYS}),
    "estimate_pose": (lambda object_points, xy: estimate_pose(object_points, xy), {"object_points": TARGET, "xy": XY}),
    "lstsq": (lambda L, e, rcond, damping: lstsq(L, e, rcond, damping),
              {"L": np.eye(6), "e": np.ones(6), "rcond": 1e-6, "damping": 0.0}),
    "servo_law": (lambda e, L, gain: servo_law(e, L, gain=gain), {"e": np.ones(8), "L": np.ones((8, 6)), "gain": 1.0}),
    "saturate_twist": (lambda twist, max_linear, max_angular: saturate_twist(twist, max_linear, max_angular),
                       {"twist": np.ones(6), "max_linear": 1.0, "max_angular": 1.0}),
    "KinematicSim": (lambda object_points, dt: KinematicSim(object_points, dt).step(np.zeros((1, 6))),
                     {"object_points": TARGET, "dt": 0.04}),
    "KinematicSim.reset": (lambda T_c_o, target_twist: KinematicSim(TARGET).reset(T_c_o, target_twist=target_twist),
                           {"T_c_o": T_C_O, "target_twist": np.zeros(6)}),
    "run_servo": (lambda T_c_o, T_cd_o, dt, tol, max_iterations, max_depth: run_servo(
        IBVS(), TARGET, T_c_o, T_cd_o, dt=dt, tol=tol, max_iterations=max_iterations, max_depth=max_depth).final_error,
        {"T_c_o": T_C_O, "T_cd_o": T_CD_O, "dt": 0.04, "tol": 1e-4, "max_iterations": 20, "max_depth": 10.0}),
    "desired_features": (lambda object_points, T_cd_o: desired_features(object_points, T_cd_o),
                         {"object_points": TARGET, "T_cd_o": T_CD_O}),
    "PointServoEnv": (lambda **k: _run_env(PointServoEnv(**k)), {
        "camera": None, "object_points": None, "n_points": 4, "desired_pose": None, "dt": 0.04, "max_linear": 1.0,
        "max_angular": 1.5, "success_tolerance_px": 2.0, "tier": "noisy", "pixel_noise": None, "depth_bias": None,
        "depth_noise": None, "intrinsics_error": None, "action_latency": None, "feature_dropout": None,
        "success_bonus": 10.0, "failure_penalty": 10.0, "action_cost": 0.01, "render_scale": 0.5}),
    "PointServoEnv.reset": (lambda seed, options: PointServoEnv().reset(seed=seed, options=options),
                            {"seed": 0, "options": {"T_c_o": T_C_O}}),
    "PointServoEnv.step": (lambda action: _step_single(action), {"action": np.zeros(6)}),
    "PointServoVectorEnv": (lambda num_envs, max_episode_steps: PointServoVectorEnv(num_envs, max_episode_steps).reset(
        seed=0), {"num_envs": 2, "max_episode_steps": 10}),
    "PointServoVectorEnv.reset": (lambda seed, options: PointServoVectorEnv(2).reset(seed=seed, options=options),
                                  {"seed": 0, "options": None}),
    "compute_reward": (lambda achieved_goal, desired_goal: PointServoGoalEnv().compute_reward(
        achieved_goal, desired_goal, {}), {"achieved_goal": np.zeros(8), "desired_goal": np.zeros(8)}),
    "IBVSPolicy": (lambda **k: _env_policy(**k), {"interaction": "current", "gain": 1.0, "max_linear": 1.0,
                                                  "max_angular": 1.5, "dt": 0.04}),
    "IBVSPolicy.predict": (lambda observation: IBVSPolicy.from_env(VENV).predict(observation), {"observation": OBS}),
    "baselines.policy": (lambda name: baselines.policy(name, VENV), {"name": "IBVS current"}),
    "evaluate": (lambda tier, episodes, seed: evaluate(IBVSPolicy.from_env(VENV), "p", tier, episodes, seed,
                                                       max_episode_steps=5),
                 {"tier": "nominal", "episodes": 2, "seed": 0}),
    "wilson": (lambda successes, n: wilson(successes, n), {"successes": 3, "n": 10}),
    "Noise": (lambda **k: Noise(**k), {"pixel_noise": 1.0, "depth_bias": 0.1, "depth_noise": 0.01,
                                      "intrinsics_error": 0.01, "action_latency": 1, "feature_dropout": 0.01}),
    "RewardWeights": (lambda **k: RewardWeights(**k), {"success_bonus": 1.0, "failure_penalty": 1.0,
                                                      "action_cost": 0.1}),
    "ObservationLayout": (lambda n: ObservationLayout(n).bounds(1.0, 5.0), {"n": 4}),
    "ObservationLayout.from_dim": (lambda obs_dim: ObservationLayout.from_dim(obs_dim).dim, {"obs_dim": 34}),
    "rollout": (lambda tier, seed: rollout(IBVSPolicy.from_env(VENV), tier, seed, max_episode_steps=3).pixel_error,
                {"tier": "nominal", "seed": 0}),
    "residual_action": (lambda base, agent, scale: residual_action(base, agent, scale),
                        {"base": np.zeros((1, 6)), "agent": np.zeros((1, 6)), "scale": 0.3}),
    "render": (lambda render_scale: _render(render_scale), {"render_scale": 0.5}),
}  # fmt: skip


def _render(render_scale):
    env = PointServoEnv(render_mode="rgb_array", render_scale=render_scale)
    env.reset(seed=0)
    return env.render()


def _step_single(action):
    env = PointServoEnv()
    env.reset(seed=0)
    return env.step(action)


def _check(case, param, value):
    fn, valid = CASES[case]
    kwargs = {**valid, param: value}
    try:
        result = fn(**kwargs)
    except (TypeError, ValueError) as exc:
        message = str(exc)
        names = {param, param.replace("_", " ")} | ({"baseline"} if param == "name" else set())
        assert any(n in message for n in names), f"{case}({param}={value!r:.40}): unclear error {exc!r}"
        return
    assert _finite(result), f"{case}({param}={value!r:.40}) returned a non-finite result"


def test_the_valid_calls_work():
    for case, (fn, valid) in CASES.items():
        assert _finite(fn(**valid)), case


PAIRS = [(case, param) for case, (_, valid) in CASES.items() for param in valid]


@pytest.mark.parametrize(("case", "param"), PAIRS, ids=[f"{c}-{p}" for c, p in PAIRS])
def test_every_bad_value_is_refused_clearly_or_harmless(case, param):
    for value in BAD:
        _check(case, param, value)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    pair=st.sampled_from(PAIRS),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**20), 10**20),
        st.text(max_size=5),
        st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8).map(np.array),
        st.lists(st.floats(-1e6, 1e6), min_size=9, max_size=9).map(lambda v: np.array(v).reshape(3, 3)),
        st.lists(st.floats(-1e3, 1e3), min_size=16, max_size=16).map(lambda v: np.array(v).reshape(4, 4)),
    ),
)
def test_random_values_are_refused_clearly_or_harmless(pair, value):
    _check(*pair, value)


def test_a_subnormal_dt_is_refused_by_name():
    """Found by the random-values test: dt = 2.2e-309 passed the (0, 10] check and 1/dt (the render
    fps) overflowed; dt now starts at 1 us."""
    for make in (PointServoEnv, PointServoVectorEnv):
        with pytest.raises(ValueError, match=r"^dt must be finite and in \[1e-06, 10\] s"):
            make(dt=2.2e-309)


def _vector_ids():
    import gymnasium as gym

    import ibvs_gym  # noqa: F401

    return sorted(k for k, spec in gym.registry.items() if k.startswith("ibvs_gym/") and spec.vector_entry_point)


@pytest.mark.parametrize("env_id", _vector_ids())
def test_a_partial_reset_before_every_row_has_a_state_is_refused(env_id):
    """reset(options={"reset_mask": m}) as the first reset left the masked-out rows all zeros: stepped,
    they ended at once with an infinite pixel error, reward -10 and a spurious behind_camera. Refused,
    naming the rows; after a full reset the same mask works and leaves the other rows as they were."""
    import gymnasium as gym

    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    try:
        with pytest.raises(ValueError, match=r"reset_mask.*sub-envs \[0, 2\] have never been reset"):
            venv.reset(seed=0, options={"reset_mask": np.array([False, True, False])})
        obs, _ = venv.reset(seed=0)
        again, _ = venv.reset(seed=5, options={"reset_mask": np.array([False, True, False])})
        np.testing.assert_array_equal(again[[0, 2]], obs[[0, 2]])
        _, rewards, terminated, _, info = venv.step(np.zeros(venv.action_space.shape, np.float32))
        assert np.isfinite(info["pixel_error"]).all() and (rewards > -10).all() and not terminated.any()
    finally:
        venv.close()


def _finite_or_clear(call, match):
    """The call returns only finite numbers, or raises a ValueError matching ``match`` (names the input)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning on the way counts as a failure too
        try:
            out = call()
        except ValueError as exc:
            assert re.search(match, str(exc)), str(exc)
            return "refused"
    for a in out if isinstance(out, tuple) else (out,):
        assert np.isfinite(np.asarray(a, dtype=float)).all(), a
    return "finite"


@pytest.mark.parametrize("big", [None, 1e13, 1e77, 1e155, 1e200, 1e307])
def test_finite_inputs_give_finite_results_or_an_error_naming_them(big):
    """At every magnitude a finite input gives a finite result or a ValueError naming it: the bounds
    (``_checks.MAX_XY`` for normalized coordinates, ``MAX_METRIC`` for metres and twists) refuse what would
    overflow on the way (to_pixels at 1e307, project at 1e308 / 1e-5, L at 1e155, IBVS's pseudo-inverse at
    1e200 raised numba's LinAlgError, se3.log of a 1e308 translation gave NaN, an unbounded sim stepped
    with 1e308 gave inf), and what lies within them comes out finite (at the bounds themselves too)."""
    from ibvs_gym._checks import MAX_METRIC, MAX_XY
    from ibvs_gym.camera import PinholeCamera
    from ibvs_gym.controllers import IBVS
    from ibvs_gym.features.points import point_interaction_matrix
    from ibvs_gym.geometry import se3
    from ibvs_gym.sim import KinematicSim, square_target

    xy = MAX_XY if big is None else big  # at the bound, or beyond it
    pts = np.array([[xy, 0.0], [0.0, xy], [-xy, 0.0], [0.0, -xy]])
    star = np.array([[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]])
    expect = "finite" if xy <= MAX_XY else "refused"
    cam = PinholeCamera(fx=1.0, fy=1.0, cx=1e7, cy=-1e7)
    assert _finite_or_clear(lambda: cam.to_pixels(pts), r"^xy must be within") == expect
    assert _finite_or_clear(lambda: point_interaction_matrix(pts, np.full(4, 1e-6)), r"^xy must be") == expect
    for interaction in ("current", "desired", "mean", "mpj"):
        law = IBVS(interaction=interaction, gain=1.0)
        assert _finite_or_clear(lambda law=law: law.control(pts, 1e-6, star, 1.0), r"^xy must be") == expect
        assert _finite_or_clear(lambda law=law: law.control(star, 1.0, pts, 1e12), r"^xy_star must be") == expect
    metric = MAX_METRIC if big is None else big
    expect_m = "finite" if metric <= MAX_METRIC else "refused"
    assert _finite_or_clear(lambda: cam.project(np.array([[metric, -metric, 1e-5]])), r"^P_c must be") == expect_m
    T = se3.from_translation_thetau([0.0, 0.0, 0.0], [0.0, 0.0, 3.1])
    T[:3, 3] = metric
    assert _finite_or_clear(lambda: se3.log(T), r"^T: translations must be within") == expect_m
    assert _finite_or_clear(lambda: se3.inverse(T), r"^T: translations must be within") == expect_m
    sim = KinematicSim(square_target(0.2), dt=10.0, max_linear=None, max_angular=None)
    twist = np.full((1, 6), metric)

    def steps():
        for _ in range(3):
            sim.step(twist)
        return sim.T_w_c

    assert _finite_or_clear(steps, r"^twist must be finite and within") == expect_m


def test_a_subnormal_twist_limit_is_refused_by_name():
    """hypothesis found max_linear=5e-324 accepted by IBVSPolicy, whose twist / limits then overflowed: a twist
    limit below MIN_TWIST_LIMIT is refused by the policies and the envs, naming it; the bound itself works."""
    import gymnasium as gym

    from ibvs_gym._checks import MIN_TWIST_LIMIT
    from ibvs_gym.envs import PointServoEnv
    from ibvs_gym.policies import IBVSPolicy

    env = PointServoEnv()
    for name in ("max_linear", "max_angular"):
        with pytest.raises(ValueError, match=rf"^{name} must be finite and in \[1e-06, 1000\]"):
            IBVSPolicy(env.observation_space, env.action_space, **{"max_linear": 1.0, "max_angular": 1.0, name: 5e-324})
        with pytest.raises(ValueError, match=rf"^{name} must be finite and in \[1e-06, 1000\]"):
            PointServoEnv(**{name: 5e-324})
    slow = gym.make("ibvs_gym/PointServo-v0", max_linear=MIN_TWIST_LIMIT, max_angular=MIN_TWIST_LIMIT)
    policy = IBVSPolicy.from_env(slow, interaction="current", gain=1.0)
    obs, _ = slow.reset(seed=0)
    action = policy.predict(obs)[0]
    assert np.isfinite(action).all() and np.abs(action).max() == pytest.approx(1.0)
