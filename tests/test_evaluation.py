"""Paired evaluation and its statistics; video recording of the rendered env."""

import math

import gymnasium as gym
import numpy as np
import pytest

import ibvs_gym  # noqa: F401
from ibvs_gym.envs import PointServoVectorEnv
from ibvs_gym.evaluation import Episode, evaluate, evaluate_batch, summarize, wilson
from ibvs_gym.policies import IBVSPolicy, PBVSPolicy


def _policies():
    v = PointServoVectorEnv(1)
    return IBVSPolicy.from_env(v, "current"), PBVSPolicy.from_env(v)


def test_policies_see_the_same_episodes():
    ibvs, pbvs = _policies()
    a = evaluate(ibvs, "ibvs", "nominal", 20, seed=123)
    b = evaluate(pbvs, "pbvs", "nominal", 20, seed=123)
    c = evaluate(ibvs, "ibvs", "nominal", 20, seed=124)
    for x, y in zip(a, b, strict=True):
        assert (x.initial_pixel_error, x.initial_depth, x.initial_rotation_deg) == (
            y.initial_pixel_error,
            y.initial_depth,
            y.initial_rotation_deg,
        )
    assert a[0].initial_pixel_error != c[0].initial_pixel_error
    assert a[1].initial_pixel_error == c[0].initial_pixel_error  # seed + i: shifted by one


@pytest.mark.parametrize("which", [0, 1])
def test_a_batch_of_runs_gives_the_episodes_of_each_run_alone(which):
    """Runs stepped in lockstep (one predict per step on all of them) record exactly what each run
    records alone, also when one run's episodes end long before the other's (nominal vs noisy at
    gain 1: 20-120 vs up to 250 steps)."""
    policy = _policies()[which]
    runs = [("nominal", None), ("noisy", None), ("nominal", {"pixel_noise": 2.0})]
    together = evaluate_batch(policy, "p", runs, 12, seed=77)
    for (tier, kwargs), recs in zip(runs, together, strict=True):
        alone = evaluate(policy, "p", tier, 12, seed=77, env_kwargs=kwargs)
        assert [r.as_dict() for r in recs] == [r.as_dict() for r in alone]
    assert max(r.steps for r in together[1]) > max(r.steps for r in together[0]) + 50
    # a stateless policy asked for the running rows only acts the same
    live = evaluate_batch(policy, "p", runs, 12, seed=77, live_only=True)
    assert [[r.as_dict() for r in x] for x in live] == [[r.as_dict() for r in x] for x in together]
    with pytest.raises(ValueError, match="runs"):
        evaluate_batch(policy, "p", [("nominal", 3)], 2, seed=0)
    # a count per run: the first run's 5 episodes are its first 5 of 12
    mixed = evaluate_batch(policy, "p", runs[:2], [5, 12], seed=77)
    assert [r.as_dict() for r in mixed[0]] == [r.as_dict() for r in together[0][:5]]
    assert [r.as_dict() for r in mixed[1]] == [r.as_dict() for r in together[1]]
    with pytest.raises(ValueError, match="episodes"):
        evaluate_batch(policy, "p", runs, [5, 12], seed=77)


def test_episode_records_match_a_single_env_rollout():
    ibvs, _ = _policies()
    rec = evaluate(ibvs, "ibvs", "nominal", 3, seed=40)[2]
    env = gym.make("ibvs_gym/PointServo-v0")
    policy = IBVSPolicy.from_env(env)
    obs, info = env.reset(seed=42)
    assert info["pixel_error"] == rec.initial_pixel_error
    prev, path, done, actions = np.zeros(3), 0.0, False, []
    truth = env.unwrapped.true_state()
    uvs, conds = [truth.uv[0]], [_cond(truth)]
    while not done:
        a = policy.predict(obs)[0]
        actions.append(a)
        obs, _, te, tr, info = env.step(a)
        truth = env.unwrapped.true_state()
        pos = truth.T_w_c[0, :3, 3].copy()
        path += np.linalg.norm(pos - prev)
        prev, done = pos, te or tr
        uvs.append(truth.uv[0])
        conds.append(_cond(truth))
    assert (rec.success, rec.steps) == (info["is_success"], info["step"])
    assert rec.final_pixel_error == info["pixel_error"]
    assert rec.path_length == pytest.approx(path, rel=1e-12)
    assert rec.path_length >= rec.straight_line
    # the servoing metrics, recomputed from the true state with plain numpy
    uv = np.array(uvs)
    assert rec.peak_action == pytest.approx(np.abs(actions).max(), rel=1e-6)
    border = np.minimum(np.minimum(uv[..., 0], 639 - uv[..., 0]), np.minimum(uv[..., 1], 479 - uv[..., 1])).min()
    assert rec.min_border_px == pytest.approx(border, rel=1e-9)
    lengths = np.linalg.norm(np.diff(uv, axis=0), axis=2).sum(axis=0)
    chords = np.linalg.norm(uv[-1] - uv[0], axis=1)
    assert rec.image_straightness == pytest.approx(np.median(lengths / chords), rel=1e-9)
    assert rec.max_cond_L == pytest.approx(max(conds), rel=1e-6)
    T_cd_c = truth.T_cd_o @ np.linalg.inv(truth.T_c_o[0])
    assert rec.final_position_error_mm == pytest.approx(1000 * np.linalg.norm(T_cd_c[:3, 3]), rel=1e-9)
    angle = np.degrees(np.arccos(np.clip((np.trace(T_cd_c[:3, :3]) - 1) / 2, -1, 1)))
    assert rec.final_rotation_error_deg == pytest.approx(angle, abs=1e-5)
    assert rec.success and rec.final_position_error_mm < 5.0  # 2 px at 0.75 m is a few mm


def _cond(truth):
    from ibvs_gym.features import point_interaction_matrix

    P = (truth.T_c_o[0, :3, :3] @ truth.object_points.T).T + truth.T_c_o[0, :3, 3]
    return np.linalg.cond(point_interaction_matrix(P[:, :2] / P[:, 2:], P[:, 2]))


def test_tracking_records_the_error_over_the_whole_episode():
    ibvs, _ = _policies()
    rec = evaluate(ibvs, "ibvs", "tracking", 2, seed=50)[1]
    env = gym.make("ibvs_gym/PointTracking-v0")
    policy = IBVSPolicy.from_env(env)
    obs, _ = env.reset(seed=51)
    errors, within, done = [], [], False
    while not done:
        obs, _, te, tr, info = env.step(policy.predict(obs)[0])
        errors.append(info["pixel_error"])
        within.append(info["is_success"])
        done = te or tr
    assert rec.steps == len(errors)
    assert rec.rms_pixel_error == pytest.approx(np.sqrt(np.mean(np.square(errors))), rel=1e-12)
    assert rec.time_in_tolerance == pytest.approx(np.mean(within), abs=1e-12)


def test_wilson_interval_closed_form():
    k, n, z = 37, 50, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson(k, n) == pytest.approx((centre - half, centre + half), rel=1e-9)


def test_summarize():
    def ep(success, steps, err, outcome):
        return Episode("p", "t", 0, 0, success, outcome, steps, err, 10.0, 0.0, 1.0, 1.2, 0.9, 1.0, 0.5, 0.1)

    records = [
        ep(True, 100, 1.0, "success"),
        ep(True, 120, 1.5, "success"),
        ep(False, 250, 9.0, "truncated"),
        ep(False, 30, math.inf, "behind_camera"),
    ]
    s = summarize(records)
    assert s["success"] == 0.5 and s["steps_median"] == 110
    assert s["error_p50"] == 1.5  # the behind-camera episode has no finite error
    assert s["failures"] == {"truncated": 1, "behind_camera": 1}
    assert s["path_ratio_median"] == 2.0


@pytest.mark.slow
def test_record_video(tmp_path):
    env = gym.wrappers.RecordVideo(
        gym.make("ibvs_gym/PointServo-v0", render_mode="rgb_array"), str(tmp_path / "videos"), disable_logger=True
    )
    policy = IBVSPolicy.from_env(env)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, te, tr, _ = env.step(policy.predict(obs)[0])
        done = te or tr
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_a_policy_that_raises_is_named_with_its_tier_and_episode():
    """One policy's exception in a batch of tiers names the policy, the tier, the episode and its seed."""
    from ibvs_gym.evaluation import PolicyError, evaluate_batch, vector_env

    seed = 10**6 + 7
    venv = vector_env(5, "large_rotation", 250, None, autoreset=False)
    trap = venv.reset(seed=seed)[0][3]  # episode 3's first observation of the second run

    class Picky:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            obs = np.asarray(observation)
            if (obs == trap).all(axis=1).any():
                raise ValueError("cannot act here")
            return np.zeros((obs.shape[0], 6), np.float32), state

    with pytest.raises(
        PolicyError,
        match=r"policy 'picky' raised at step 0 on tier 'large_rotation', "
        r"episode 3 \(seed 1000010\): ValueError\('cannot act here'\)",
    ):
        evaluate_batch(Picky(), "picky", [("nominal", None), ("large_rotation", None)], 5, seed, live_only=True)
    with pytest.raises(PolicyError, match=r"policy 'picky' raised at step 0 on 'nominal' episodes 0-4"):
        evaluate_batch(Picky(), "picky", [("nominal", None), ("large_rotation", None)], 5, seed)
