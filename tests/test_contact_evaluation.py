"""ImpedanceServo's evaluation and tuning (``ibvs_gym.contact_evaluation``) against a hand-run single env, and its
reward against the formula it states."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import ibvs_gym  # noqa: F401  (registers the envs)
from ibvs_gym import contact_evaluation as ce
from ibvs_gym.envs.impedance_task import REWARD_SCALES, STEP_COST


def _hand_run(tier, seed, policy, desired=5.0, tolerance=1.0, hold=25):
    """One episode of the single env driven step by step, its metrics computed here from ``info`` alone."""
    env = gym.make("ibvs_gym/ImpedanceServo-v0", tier=tier)
    obs, info = env.reset(seed=seed)
    start, errors, forces, steps = True, [], [], 0
    while True:
        a, _ = policy.predict(obs[None], episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(a[0])
        steps += 1
        forces.append(info["normal_force"])
        if info["time_to_contact"] >= 0:
            errors.append(info["normal_force"] - desired)
        if terminated or truncated:
            break
    env.close()
    ok = bool(info["is_success"])
    return {
        "success": ok,
        "outcome": "success" if ok else (info["failure_reason"] or "truncated"),
        "steps": steps,
        "time_to_contact": info["time_to_contact"] if info["time_to_contact"] >= 0 else math.nan,
        "time_to_stable": (steps - hold) * 0.02 if ok else math.nan,
        "force_rms_error": float(np.sqrt(np.mean(np.square(errors)))) if errors else math.nan,
        "peak_force": info["peak_force"],
        "final_position_error_mm": 1000 * info["lateral_error"],
        "final_pixel_error": info["pixel_error"],
    }


@pytest.mark.parametrize("tier", ["nominal", "compliant_noisy"])
def test_the_evaluation_is_the_single_env_run_by_hand_on_the_same_seeds(tier):
    """Episode i of ``evaluate_contact`` is the single env seeded seed + i, and each metric is the one computed
    from that episode's infos (the force's RMS from the first contact on, the stable time as success less the
    hold); the law succeeds, so the success-only metrics are exercised."""
    seed = 123
    records = ce.evaluate_contact(ce.law(ce.env_limits()), "law", tier, 3, seed)
    for i, rec in enumerate(records):
        hand = _hand_run(tier, seed + i, ce.law(ce.env_limits()))
        assert rec.seed == seed + i and rec.episode == i
        for key, value in hand.items():
            got = getattr(rec, key)
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got), key
            elif isinstance(value, str | bool):
                assert got == value, key
            else:
                assert got == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert all(r.success for r in records)
    assert all(r.time_to_contact < r.time_to_stable for r in records)


def test_tuning_keeps_the_preferred_point_of_each_stage_and_carries_it_on(monkeypatch):
    """On a two-point grid per stage: each stage's rows are its grid's points scored on the tuning seeds, the
    chosen point is the best by ``preference``, the force stage runs at the visual stage's choice, the second
    round's visual stage at the force stage's, and no point is run twice."""
    grid = {"visual": {"gain": [0.5, 2.0], "approach_speed": [0.03]}, "force": {"force_gain": [0.0, 0.005],
            "creep_speed": [0.005]}}  # fmt: skip
    monkeypatch.setattr(ce, "GRID", grid)
    seen = []
    real = ce.evaluate_contact

    def spy(policy, *args, **kwargs):
        seen.append((policy.gain, policy.force_gain))
        return real(policy, *args, **kwargs)

    monkeypatch.setattr(ce, "evaluate_contact", spy)
    out = ce.tune("nominal", episodes=10)
    st = out["stages"]
    assert list(st) == ["visual", "force", "visual 2", "force 2"]
    assert [r["params"]["gain"] for r in st["visual"]] == [0.5, 2.0]
    first = max(st["visual"], key=ce.preference)["params"]["gain"]
    assert seen[:2] == [(0.5, 0.005), (2.0, 0.005)]  # the law's default force gain
    assert seen[2] == (first, 0.0)  # the force stage at the visual choice (its 0.005 point was scored already)
    force = max(st["force"], key=ce.preference)["params"]["force_gain"]
    second = max(st["visual 2"], key=ce.preference)["params"]["gain"]
    # after round one: round two's visual stage at the force stage's choice, its force stage at the new visual one
    assert all(fg == force or g == second for g, fg in seen[3:])
    assert len(seen) == len(set(seen))
    best = max(st["force 2"], key=ce.preference)
    assert out["params"] == {**max(st["visual 2"], key=ce.preference)["params"], **best["params"]}
    assert out["success"] == best["success"]
    assert json.loads(json.dumps(out)) == out


def test_the_tuned_table_is_read_by_tier_and_refuses_what_it_lacks(tmp_path):
    path = tmp_path / "tuned.json"
    with pytest.raises(FileNotFoundError, match="--part impedance"):
        ce.tuned_law(ce.env_limits(), "nominal", path)
    params = {"gain": 2.0, "approach_speed": 0.02, "force_gain": 0.01, "creep_speed": 0.005}
    path.write_text(json.dumps({"tiers": {"nominal": {"params": params}}}))
    law = ce.tuned_law(ce.env_limits(), "nominal", path)
    assert (law.gain, law.approach_speed, law.force_gain, law.creep_speed) == (2.0, 0.02, 0.01, 0.005)
    with pytest.raises(KeyError, match="noisy"):
        ce.tuned_law(ce.env_limits(), "noisy", path)
    with pytest.raises(ValueError, match="episodes"):
        ce.evaluate_contact(law, "law", "nominal", 0, 1)


def test_the_reward_before_contact_is_the_stated_bounded_cost():
    """Before the first contact the reward is -STEP_COST / 3 (p / (p + 10) + 1 + l / (l + 2 mm)) - 0.001 |a|^2,
    from the info's pixel and lateral errors; every step's cost is within (-STEP_COST - action cost, 0], so a
    whole episode costs at most 400 STEP_COST + 2.8, under the failure penalty."""
    env = gym.make("ibvs_gym/ImpedanceServo-v0")
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(20):
        a = rng.uniform(-0.3, 0.3, 7).astype(np.float32)
        a[2] = -0.5  # away from the plate: no contact
        _, r, terminated, _, info = env.step(a)
        assert info["time_to_contact"] < 0 and not terminated
        p, lat = info["pixel_error"], info["lateral_error"]
        cost = p / (p + REWARD_SCALES[0]) + 1.0 + lat / (lat + REWARD_SCALES[2])
        a64 = np.clip(a.astype(np.float64), -1, 1)
        assert r == pytest.approx(-STEP_COST / 3 * cost - 0.001 * float(a64 @ a64), rel=1e-6)
        assert -STEP_COST - 0.007 <= r <= 0.0
        checked += 1
    env.close()
    assert checked == 20
    assert 400 * (STEP_COST + 0.007) < 20.0  # the failure penalty's default
