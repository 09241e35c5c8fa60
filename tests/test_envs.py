"""The environments: gymnasium's and SB3's checkers, determinism, vector = single, rewards, docs."""

import inspect
import math
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ibvs_gym
from ibvs_gym.envs import PointServoEnv, PointServoGoalEnv, PointServoVectorEnv, PointTrackingEnv
from ibvs_gym.envs.sensor import hash_normals
from ibvs_gym.envs.task import TERMS
from ibvs_gym.geometry import se3
from ibvs_gym.policies import IBVSPolicy
from ibvs_gym.sim import desired_features, square_target

NOISY_KW = {"tier": "noisy"}


@pytest.mark.parametrize("env_id", ibvs_gym.POINT_ENV_IDS)
def test_checkers_pass_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(env_id).unwrapped, skip_render_check=False)
        sb3_check_env(gym.make(env_id).unwrapped, warn=True)
        gym_check_env(gym.make(env_id, tier="noisy").unwrapped)


@pytest.mark.parametrize("env_id", ibvs_gym.POINT_ENV_IDS)
def test_registration(env_id):
    spec = gym.spec(env_id)
    assert spec.max_episode_steps == ibvs_gym.MAX_EPISODE_STEPS
    env = gym.make(env_id)
    assert isinstance(env, gym.wrappers.TimeLimit) or any(isinstance(w, gym.wrappers.TimeLimit) for w in _wrappers(env))


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_make_vec_returns_the_native_env():
    venv = gym.make_vec("ibvs_gym/PointServo-v0", num_envs=4, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, PointServoVectorEnv)
    assert venv.unwrapped.max_episode_steps == ibvs_gym.MAX_EPISODE_STEPS
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 34) and obs.dtype == np.float32


def _rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    out = []
    obs, info = env.reset(seed=seed)
    out.append((obs, 0.0, info))
    for _ in range(steps):
        obs, r, te, tr, info = env.step(rng.uniform(-0.3, 0.3, 6).astype(np.float32))
        out.append((obs, r, info))
        if te or tr:
            obs, info = env.reset()
            out.append((obs, 0.0, info))
    return out


@pytest.mark.parametrize("env_id", ibvs_gym.POINT_ENV_IDS)
def test_two_rollouts_with_the_same_seed_are_identical(env_id):
    a = _rollout(gym.make(env_id, tier="noisy"), 7, 300)
    b = _rollout(gym.make(env_id, tier="noisy"), 7, 300)
    c = _rollout(gym.make(env_id, tier="noisy"), 8, 300)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        if isinstance(oa, dict):
            oa, ob = oa["observation"], ob["observation"]
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb and ia == ib
    first = lambda r: r[0][0]["observation"] if isinstance(r[0][0], dict) else r[0][0]  # noqa: E731
    assert not np.array_equal(first(a), first(c))


@pytest.mark.parametrize("env_id", ibvs_gym.POINT_ENV_IDS)
def test_pickling(env_id):
    env = gym.make(env_id, tier="noisy")
    env.reset(seed=3)
    env.step(np.zeros(6, np.float32))
    clone = pickle.loads(pickle.dumps(env))
    a = np.full(6, 0.1, np.float32)
    o1, r1, *_ = env.step(a)
    o2, r2, *_ = clone.step(a)
    np.testing.assert_array_equal(
        o1["observation"] if isinstance(o1, dict) else o1, o2["observation"] if isinstance(o2, dict) else o2
    )
    assert r1 == r2


@pytest.mark.parametrize("tier", ["nominal", "noisy", "tracking"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs(tier, mode):
    n, steps = 6, 320
    venv = PointServoVectorEnv(n, max_episode_steps=60, autoreset_mode=mode, tier=tier)
    singles = [gym.wrappers.TimeLimit(PointServoEnv(tier=tier), 60) for _ in range(n)]
    rng = np.random.default_rng(1)
    vobs, _ = venv.reset(seed=100)
    sobs = np.array([e.reset(seed=100 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(vobs, sobs)
    pending = np.zeros(n, dtype=bool)  # NEXT_STEP: the single env resets on the next step
    episodes = 0
    for _ in range(steps):
        actions = rng.uniform(-0.4, 0.4, (n, 6)).astype(np.float32)
        vobs, vr, vte, vtr, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                o, info = env.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
            else:
                o, r, te, tr, info = env.step(actions[i])
                if te or tr:
                    episodes += 1
                    if mode == AutoresetMode.NEXT_STEP:
                        pending[i] = True
                    else:
                        np.testing.assert_array_equal(vinfo["final_obs"][i], o)
                        assert vinfo["final_info"]["is_success"][i] == info["is_success"]
                        o, info = env.reset()
            np.testing.assert_array_equal(vobs[i], o)
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
            assert vinfo["pixel_error"][i] == info["pixel_error"]
            assert vinfo["camera_displacement"][i] == info["camera_displacement"]  # bitwise
            assert vinfo["failure_reason"][i] == info["failure_reason"]
    assert episodes >= n  # the comparison went through resets


def test_reward_is_the_sum_of_its_terms():
    env = gym.make("ibvs_gym/PointServo-v0", tier="noisy")
    seen = set()
    for _obs, r, info in _rollout(env, 0, 600):
        terms = [info[f"reward_{t}"] for t in TERMS]
        assert r == pytest.approx(sum(terms), abs=1e-12)
        seen.update(t for t, v in zip(TERMS, terms, strict=True) if v != 0)
    assert {"progress", "failure", "action"} <= seen


def test_success_terminates_with_the_bonus():
    env = gym.make("ibvs_gym/PointServo-v0")
    policy = IBVSPolicy.from_env(env)
    obs, info = env.reset(seed=5)
    total_progress = 0.0
    e0 = info["pixel_error"]
    for _ in range(250):
        obs, _, te, tr, info = env.step(policy.predict(obs)[0])
        total_progress += info["reward_progress"]
        if te or tr:
            break
    assert te and info["is_success"] and info["reward_success"] == 10.0
    assert info["pixel_error_max"] < 2.0
    assert total_progress == pytest.approx(math.log1p(e0) - math.log1p(info["pixel_error"]), rel=1e-9)


def test_reset_replays_an_explicit_pose():
    T_c_o = se3.from_translation_thetau([0.15, -0.1, 1.0], np.radians([10.0, -10.0, 50.0]))
    env = PointServoEnv()
    obs, _ = env.reset(seed=0, options={"T_c_o": T_c_o})
    xy, Z = desired_features(square_target(0.2), T_c_o)
    np.testing.assert_allclose(obs[:8], xy.reshape(-1), rtol=1e-6)
    np.testing.assert_allclose(obs[16:20], Z, rtol=1e-6)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"pose": T_c_o})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tier": "hard"}, r"^tier "),
        ({"pixel_noise": -1.0}, r"^pixel_noise "),
        ({"depth_bias": 1.5}, r"^depth_bias "),
        ({"action_latency": 1.5}, r"^action_latency "),
        ({"feature_dropout": 1.0}, r"^feature_dropout "),
        ({"dt": 0.0}, r"^dt "),
        ({"max_linear": -1.0}, r"^max_linear "),
        ({"success_tolerance_px": 0.0}, r"^success_tolerance_px "),
        ({"n_points": 3}, r"^n_points "),
        ({"render_mode": "human"}, r"^render_mode "),
    ],
)
def test_constructor_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PointServoEnv(**kwargs)


def test_step_rejects_bad_actions_and_clips_large_ones():
    env = PointServoEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must be finite"):
        env.step(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"^action must have shape"):
        env.step(np.zeros(5))
    a, b = PointServoEnv(), PointServoEnv()
    a.reset(seed=1)
    b.reset(seed=1)
    big = np.array([5.0, -3.0, 0.2, 0.0, 9.0, -0.5])
    np.testing.assert_array_equal(a.step(big)[0], b.step(np.clip(big, -1, 1))[0])


def test_render_rgb_array():
    env = gym.make("ibvs_gym/PointServo-v0", render_mode="rgb_array")
    env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (240, 320, 3) and f0.dtype == np.uint8
    for _ in range(5):
        env.step(np.full(6, 0.2, np.float32))
    f1 = env.render()
    assert not np.array_equal(f0, f1)
    assert env.metadata["render_fps"] == 25


def _table_names(doc):
    """(name, type, default) of each row of the docstring's Arguments table."""
    section = doc.split("## Arguments", 1)[1].split("##", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        if len(cells) == 4 and cells[0].startswith("`"):
            rows.append((cells[0].strip("`"), cells[1], cells[2].strip("`")))
    return rows


def test_arguments_table_equals_the_signature():
    rows = _table_names(PointServoEnv.__doc__)
    params = inspect.signature(PointServoEnv.__init__).parameters
    names = [p for p in params if p != "self"]
    assert [r[0] for r in rows] == names
    for name, typ, default in rows:
        assert typ.replace("\\|", "|") == params[name].annotation, name
        expected = params[name].default
        assert eval(default, {"math": math}) == expected, name  # a literal from our own table


def test_the_single_and_vector_envs_take_the_same_task_arguments():
    """PointServoEnv and PointServoVectorEnv spell the task's keywords out (explicit signatures, for help()
    and type checkers), each passed to ``TaskConfig.build``: the same names, types and defaults in both
    (the vector env's tier None: its own default), every one of build's but the env's terminate_on_success."""
    from ibvs_gym.envs.core import TaskConfig

    build = {k for k in inspect.signature(TaskConfig.build).parameters} - {"terminate_on_success"}
    single = inspect.signature(PointServoEnv.__init__).parameters
    vector = inspect.signature(PointServoVectorEnv.__init__).parameters
    assert build <= set(single) and build <= set(vector)
    for k in build - {"tier"}:
        assert (single[k].annotation, single[k].default) == (vector[k].annotation, vector[k].default), k
    assert vector["tier"].default is None and single["tier"].default == PointServoVectorEnv._default_tier
    assert set(single) - build == {"self", "render_mode", "render_scale"}


def _registered_env_classes():
    import importlib

    from gymnasium.envs.registration import registry

    out = {}
    for env_id, spec in registry.items():
        if env_id.startswith("ibvs_gym/"):
            for ep in (spec.entry_point, getattr(spec, "vector_entry_point", None)):
                if ep:
                    module, name = ep.split(":")
                    out[name] = getattr(importlib.import_module(module), name)
    return out


ENV_CLASSES = _registered_env_classes()


def _documented(cls):
    """The arguments the class's docstring documents: its own table's rows, and those of the class whose
    arguments it says it takes ("<Base>'s (its table)"), recursively; (rows, base class or None, exceptions)."""
    section = cls.__doc__.split("## Arguments\n", 1)[1].lstrip()
    m = re.match(r"(\w+)'s \(its table\)(?: except ((?:`\w+`(?:, | and )?)+))?", section)
    # the base: a class it inherits from, or (a native vector env) the single env whose arguments it takes
    base = None if m is None else next((k for k in cls.__mro__ if k.__name__ == m.group(1)), ENV_CLASSES[m.group(1)])
    except_ = set() if m is None or m.group(2) is None else set(re.findall(r"`(\w+)`", m.group(2)))
    return _table_names(cls.__doc__), base, except_


@pytest.mark.parametrize("name", sorted(ENV_CLASSES))
def test_every_env_documents_its_arguments_in_gymnasiums_form(name):
    """Every registered env class (single and native vector) has an Arguments section: a table of the
    arguments it adds or whose default it changes (type and default equal the signature's), and the class
    whose table holds the rest (a class it inherits from, or the single env a native vector env takes the
    arguments of); every argument it accepts is documented."""
    cls = ENV_CLASSES[name]
    assert "## Arguments\n" in (cls.__doc__ or ""), name
    params = {k: p for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}
    rows, base, except_ = _documented(cls)
    forwards = any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params.values())
    explicit = {k for k, p in params.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    documented = {r[0] for r in rows}
    if base is not None:
        base_params = inspect.signature(base.__init__).parameters
        inherited = {k for k in base_params if k != "self"} - except_
        documented_base = set()
        k = base
        while k is not None:  # the base's own table and the tables it points to
            k_rows, k_base, _ = _documented(k)
            documented_base |= {r[0] for r in k_rows} - except_
            k = k_base
        assert inherited - {"args", "kwargs"} <= documented_base, (name, inherited - documented_base)
        if forwards:  # what it passes on (to the class it inherits from) is what that class accepts
            assert base in cls.__mro__, f"{name} forwards its arguments to {base.__name__}, not a base class"
            documented |= inherited
        documented |= documented_base & explicit
    else:
        assert not forwards, f"{name} forwards arguments but names no class whose table documents them"
    assert explicit <= documented, (name, explicit - documented)
    for arg, typ, default in rows:
        assert arg in params, (name, arg)
        assert typ.replace("\\|", "|") == params[arg].annotation, (name, arg)
        expected = params[arg].default
        value = eval(default, {"math": math, "AutoresetMode": gym.vector.AutoresetMode})
        assert value == expected, (name, arg)


def test_the_arguments_check_sees_an_undocumented_argument():
    class Quiet(PointServoEnv):
        """A subclass that adds an argument its table does not list.

        ## Arguments
        PointServoEnv's (its table).
        """

        def __init__(self, *args, loud: bool = False, **kwargs):
            super().__init__(*args, **kwargs)

    ENV_CLASSES["Quiet"] = Quiet
    try:
        with pytest.raises(AssertionError, match="loud"):
            test_every_env_documents_its_arguments_in_gymnasiums_form("Quiet")
    finally:
        del ENV_CLASSES["Quiet"]


def test_goal_env_compute_reward_on_batches():
    env = PointServoGoalEnv()
    obs, _ = env.reset(seed=0)
    ach = np.repeat(obs["achieved_goal"][None], 5, axis=0)
    des = np.repeat(obs["desired_goal"][None], 5, axis=0)
    des[2] = ach[2]
    r = env.compute_reward(ach, des, [{}] * 5)
    assert r.shape == (5,)
    np.testing.assert_array_equal(r, [-1, -1, 0, -1, -1])
    assert not np.signbit(r[2])  # 0.0, not -0.0
    huge = ach[:1].astype(np.float64)
    huge[0, -1] = 1e306  # finite, but its pixel difference overflows: far, without a warning
    np.testing.assert_array_equal(env.compute_reward(huge, des[:1], [{}]), [-1.0])
    obs, reward, *_, info = env.step(np.zeros(6, np.float32))
    assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == info["reward_goal"]


def test_tracking_never_terminates_on_success():
    env = gym.make("ibvs_gym/PointTracking-v0")
    policy = IBVSPolicy.from_env(env)
    obs, _ = env.reset(seed=2)
    successes = 0
    for _ in range(250):
        obs, _, te, tr, info = env.step(policy.predict(obs)[0])
        successes += info["is_success"]
        assert not te or info["failure_reason"]
        if te or tr:
            break
    assert isinstance(env.unwrapped, PointTrackingEnv)
    assert info["step"] == 250 or info["failure_reason"]


def test_counter_based_noise_is_standard_normal_and_indexable():
    from scipy import stats

    x = hash_normals(np.uint64(12345), 0, 200_000)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1) < 0.01
    np.testing.assert_array_equal(hash_normals(np.uint64(12345), 1000, 10), x[1000:1010])  # any position
    y = hash_normals(np.uint64(12346), 0, 200_000)
    assert abs(np.corrcoef(x, y)[0, 1]) < 0.01  # neighbouring seeds give unrelated streams
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.01


def test_vector_env_takes_the_single_env_arguments():
    """The two constructors list their arguments explicitly (for the docs); keep them in step."""
    single = inspect.signature(PointServoEnv.__init__).parameters
    vector = inspect.signature(PointServoVectorEnv.__init__).parameters
    shared = [p for p in single if p not in ("self", "render_mode", "render_scale")]
    for name in shared:
        assert name in vector, name
        if name != "tier":  # the vector env's None means the class's default tier
            assert vector[name].default == single[name].default, name
            assert vector[name].annotation == single[name].annotation, name


def test_disabled_autoreset_leaves_finished_rows_to_the_caller():
    """DISABLED: each row's first episode is the single env's; a finished row stepped on stays finite
    (random twists for 260 more steps: it is held); reset_mask resets only the rows it names, each continuing its
    own random stream as a single env's reset() does."""
    n = 6
    venv = PointServoVectorEnv(n, max_episode_steps=40, autoreset_mode=AutoresetMode.DISABLED, tier="noisy")
    singles = [gym.wrappers.TimeLimit(PointServoEnv(tier="noisy"), 40) for _ in range(n)]
    vobs, _ = venv.reset(seed=5)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(vobs[i], env.reset(seed=5 + i)[0])
    rng = np.random.default_rng(3)
    done = np.zeros(n, dtype=bool)
    for _ in range(300):
        actions = rng.uniform(-1, 1, (n, 6)).astype(np.float32)
        vobs, vr, vte, vtr, _ = venv.step(actions)
        assert np.isfinite(vobs).all() and np.isfinite(vr).all()
        for i in np.flatnonzero(~done):
            o, r, te, tr, _ = singles[i].step(actions[i])
            np.testing.assert_array_equal(vobs[i], o)
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
        done |= vte | vtr
    assert done.all()
    mask = np.arange(n) < 3
    obs, _ = venv.reset(options={"reset_mask": mask})
    for i in range(3):
        np.testing.assert_array_equal(obs[i], singles[i].reset()[0])
    np.testing.assert_array_equal(obs[3:], vobs[3:])


@pytest.mark.parametrize("env_id", ["ibvs_gym/PointServo-v0", "ibvs_gym/ArmServo-v0"])
def test_disabled_autoreset_holds_a_finished_sub_env_as_it_ended(env_id, monkeypatch):
    """DISABLED: a finished sub-env stepped on is held (the free camera's plant and the arm's): its
    observation, info, true pose and actuator stay as they ended, its end flags come again with reward 0, and the
    others' episodes are what they are with the plant's holding switched off, bit for bit."""
    n, kw = 4, {"tier": "noisy", "max_episode_steps": 30}

    def run(holds):
        venv = gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", autoreset_mode="DISABLED", **kw)
        monkeypatch.setattr(venv.unwrapped, "_holds", holds)
        obs, _ = venv.reset(seed=11)
        policy = IBVSPolicy.from_env(venv, interaction="mean", gain=2.0)
        rng = np.random.default_rng(5)
        ended, trace, last_info = np.zeros(n, dtype=bool), [], {}
        for _ in range(45):
            # IBVS on half the rows (they end early, on success) and random twists on the others
            action = np.where(np.arange(n)[:, None] < 2, policy.predict(obs)[0], rng.uniform(-1, 1, (n, 6)))
            plant = venv.unwrapped.core.plant
            before = obs.copy(), venv.unwrapped.true_state().T_w_c.copy(), plant.applied.copy()
            obs, reward, te, tr, info = venv.step(action.astype(np.float32))
            if holds and ended.any():
                np.testing.assert_array_equal(obs[ended], before[0][ended])
                np.testing.assert_array_equal(venv.unwrapped.true_state().T_w_c[ended], before[1][ended])
                np.testing.assert_array_equal(plant.applied[ended], before[2][ended])  # the actuator held too
                assert (reward[ended] == 0).all() and (te | tr)[ended].all()
                assert (info["step"][ended] == last_info["step"][ended]).all()
                np.testing.assert_array_equal(info["pixel_error"][ended], last_info["pixel_error"][ended])
            trace.append([(obs[i].copy(), reward[i], te[i], tr[i]) for i in np.flatnonzero(~ended)])
            last_info = {k: np.copy(v) for k, v in info.items()}
            ended |= te | tr
        venv.close()
        assert ended[:2].all() and ended.all()
        return trace

    held, moved = run(True), run(False)
    for a, b in zip(held, moved, strict=True):
        assert len(a) == len(b)
        for (oa, *ra), (ob, *rb) in zip(a, b, strict=True):
            np.testing.assert_array_equal(oa, ob)
            assert ra == rb


def test_autoreset_mode_by_enum_value_or_name_and_a_bad_one_named():
    for mode in (AutoresetMode.SAME_STEP, "SameStep", "SAME_STEP", "same_step"):
        assert PointServoVectorEnv(1, autoreset_mode=mode).autoreset_mode is AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match=r"^autoreset_mode must be NEXT_STEP, SAME_STEP or DISABLED, got 'later'"):
        PointServoVectorEnv(1, autoreset_mode="later")


@pytest.mark.parametrize(
    ("env_id", "attr"),
    [("LineServo-v0", "lines"), ("EllipseServo-v0", "ellipses"), ("MomentServo-v0", "moments"),
     ("StereoServo-v0", "stereo")],
)  # fmt: skip
def test_every_feature_env_observes_through_one_protocol(env_id, attr):
    """The feature envs' observation objects are ``FeatureObservation``s, and ``observe(core, rows)`` is the
    observation the env returns (single and native vector, after steps), split back into its blocks."""
    from ibvs_gym.envs.mapped import FeatureObservation

    env = gym.make(f"ibvs_gym/{env_id}").unwrapped
    venv = gym.make_vec(f"ibvs_gym/{env_id}", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=3)
    vobs, _ = venv.reset(seed=3)
    for _ in range(3):
        obs, *_ = env.step(np.full(6, 0.1, np.float32))
        vobs, *_ = venv.step(np.full((3, 6), 0.1, np.float32))
    features, vfeatures = getattr(env, attr), getattr(venv.unwrapped, attr)
    assert isinstance(features, FeatureObservation) and isinstance(vfeatures, FeatureObservation)
    np.testing.assert_array_equal(features.observe(env._core, slice(0, 1))[0], obs)
    np.testing.assert_array_equal(vfeatures.observe(venv.unwrapped.core), vobs)
    np.testing.assert_array_equal(vfeatures.observe(venv.unwrapped.core, np.array([2])), vobs[2:])
    blocks = features.split(obs)
    assert sum(np.asarray(v).size for v in blocks.values()) == features.dim == obs.size
    env.close()
    venv.close()
