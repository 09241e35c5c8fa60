"""Shared checks of the natively vectorized envs (imported by their tests, as expm_reference is)."""

import numpy as np


def assert_vector_equals_singles(venv, singles, seed, steps, rng, scale):
    """A native vector env (NEXT_STEP autoreset) against single envs with the same seeds (seed + i) and
    the same random actions in [-scale, scale]: bitwise the same observations, rewards, terminations
    and truncations through autoresets, and at least one ended episode per row on average."""
    n = len(singles)
    vobs, _ = venv.reset(seed=seed)
    np.testing.assert_array_equal(vobs, np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]))
    pending, ends = np.zeros(n, dtype=bool), 0  # a single env resets on the step after its episode ends
    for _ in range(steps):
        actions = rng.uniform(-scale, scale, (n, 6)).astype(np.float32)
        vobs, vr, vte, vtr, _ = venv.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:
                o, r, te, tr, pending[i] = env.reset()[0], 0.0, False, False, False
            else:
                o, r, te, tr, _ = env.step(actions[i])
                pending[i] = te or tr
                ends += pending[i]
            np.testing.assert_array_equal(vobs[i], o)
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
    assert ends >= n


def finish_episodes(env, policy, obs, steps=250):
    """Run a vector env's rows from obs for ``steps`` steps with a policy; (done, success) (B,) of each
    row's first episode."""
    n = len(obs)
    done, success = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        new = (term | trunc) & ~done
        success[new], done = info["is_success"][new], done | term | trunc
    return done, success


def check_env_both(env_id, **kwargs):
    """gymnasium's and stable-baselines3's env checkers on the unwrapped env (SB3's needs
    compute_reward reachable, which gym.make's wrappers do not forward)."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make(env_id, **kwargs).unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(env_id, **kwargs).unwrapped)


def assert_registered_vector_equals_singles(env_id, n, seed, steps, rng, scale, **kwargs):
    """``assert_vector_equals_singles`` for a registered env: its native vector form (``gym.make_vec``)
    against n ``gym.make`` envs, both made with kwargs; closes them."""
    import gymnasium as gym

    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(n)]
    try:
        assert_vector_equals_singles(venv, singles, seed, steps, rng, scale)
    finally:
        venv.close()
        for env in singles:
            env.close()


def ship_one(run, config_name, dest):
    """``agents/ship_checkpoints.py`` on one training run (seed 5, recorded as made at a clean commit) into
    ``dest``: (its manifest entry, the predictor ``load_policy`` builds from it)."""
    import json
    import sys
    from pathlib import Path

    from ibvs_gym.rl.shipped import load_policy, read_manifest

    sys.path.insert(0, str(Path(__file__).parent.parent / "agents"))
    import ship_checkpoints

    (run / "git_commit.txt").write_text("0123456789ab\n")
    results = dest.parent / "results.json"
    results.write_text(json.dumps([{"config": config_name, "seed": 5, "run": str(run), "success": 0.0}]))
    assert ship_checkpoints.main(["--results", str(results), "--dest", str(dest)]) == 0
    entry = read_manifest(dest)[0]
    return entry, load_policy(dest, entry)
