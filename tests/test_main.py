"""``python -m ibvs_gym``: the env list is gymnasium's registry, evaluate runs the benchmark's paired test
episodes, bad input is refused naming it."""

import re
import subprocess
import sys

import gymnasium as gym
import pytest

import ibvs_gym
from ibvs_gym.__main__ import main
from ibvs_gym.baselines import tuned_policy
from ibvs_gym.envs.vector import PointServoVectorEnv
from ibvs_gym.evaluation import evaluate, summarize


def test_env_ids_are_every_registered_id_of_the_namespace():
    registered = sorted(k for k in gym.envs.registry if k.startswith("ibvs_gym/"))
    assert sorted(ibvs_gym.ENV_IDS) == registered and len(set(ibvs_gym.ENV_IDS)) == len(registered)


def test_envs_lists_every_id_in_a_fresh_interpreter():
    out = subprocess.run([sys.executable, "-m", "ibvs_gym", "envs"], capture_output=True, text=True, check=True)
    assert [line.split()[0] for line in out.stdout.splitlines()] == list(ibvs_gym.ENV_IDS)


def _success_and_steps(text, name):
    row = next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    return float(re.match(r"[0-9.]+", cells[1])[0]), float(cells[2])


@pytest.mark.parametrize("seed", [0, 3])
def test_evaluate_runs_the_benchmarks_paired_test_seeds(capsys, seed):
    """The policy's and the tuned baseline's success are those of the same episodes run here on the
    benchmark's seeds (1 000 000 + seed + i), on the noisy tier where they differ from episode to episode."""
    assert main(["evaluate", "IBVS mean", "--tier", "noisy", "--episodes", "12", "--seed", str(seed),
                 "--baselines", "IBVS current"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    env = PointServoVectorEnv(1, tier="noisy")
    from ibvs_gym import baselines

    mine = summarize(evaluate(baselines.policy("IBVS mean", env), "m", "noisy", 12, 10**6 + seed))
    tuned = summarize(evaluate(tuned_policy("IBVS current", env, "noisy"), "c", "noisy", 12, 10**6 + seed))
    for name, s in (("IBVS mean", mine), ("IBVS current (tuned)", tuned)):
        success, steps = _success_and_steps(text, name)
        assert success == pytest.approx(100 * s["success"], abs=0.05) and steps == round(s["steps_median"])
    assert f"seeds {10**6 + seed} + i" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "IBVS mean", "--tier", "nope"], "tier"),
        (["evaluate", "IBVS mean", "--baselines", "line IBVS current"], "--baselines"),
        (["evaluate", "IBVS mean", "--episodes", "0"], "--episodes"),
        (["evaluate", "no_such_policy_seed0"], "no_such_policy_seed0"),
        (["evaluate", "missing/policy.safetensors"], "missing/policy.safetensors"),
    ],
)
def test_evaluate_refuses_bad_input_naming_it(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


_WITHOUT = """
import sys
sys.modules[{module!r}] = None  # as if the extra were not installed: importing it raises ModuleNotFoundError
import gymnasium as gym
import ibvs_gym
try:
    {call}
except ModuleNotFoundError as exc:
    print("MISSING", exc)
"""


@pytest.mark.parametrize(
    ("module", "call", "extra"),
    [
        ("mujoco", "gym.make('ibvs_gym/ArmServo-v0')", "arm"),
        ("mujoco", "gym.make('ibvs_gym/ArmServoPixels-v0')", "arm"),
        ("torch", "ibvs_gym.load_policy('ppo_seed0')", "rl"),
        ("stable_baselines3", "ibvs_gym.load_policy('ppo_seed0')", "rl"),
    ],
)
def test_a_missing_extra_says_which_to_install(module, call, extra):
    code = _WITHOUT.format(module=module, call=call)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("MISSING") and f"pip install 'ibvs-gym[{extra}]'" in out and module in out, out


def test_a_missing_module_of_no_extra_is_raised_as_it_is():
    """Only the extras' modules are reworded: a missing module of the core (a bug) keeps its own error."""
    from ibvs_gym._io import missing_extra

    exc = ModuleNotFoundError("No module named 'numpy'", name="numpy")
    assert missing_extra(exc, "arm", "x") is exc


def test_a_loaded_policy_knows_its_env_and_refuses_another_ones_observation():
    """LineServo-v0's observation has PointServo-v0's 34 entries: only the env id tells them apart. The point
    envs that share PointServo's layout (PointTracking-v0, ArmServo-v0: the benchmark's zero-shot runs) are
    accepted, a PointServo with 6 points (48 entries) is refused by shape, and a vector env is checked too."""
    line = gym.make("ibvs_gym/LineServo-v0")
    assert line.observation_space.shape == gym.make("ibvs_gym/PointServo-v0").observation_space.shape
    with pytest.raises(ValueError, match=r"^env: the policy was trained on ibvs_gym/PointServo-v0 .*LineServo-v0"):
        ibvs_gym.load_policy("ppo_seed0", env=line)
    with pytest.raises(ValueError, match=r"shape \(34,\), the env's are \(48,\)"):
        ibvs_gym.load_policy("ppo_seed0", env=gym.make("ibvs_gym/PointServo-v0", n_points=6))
    for env_id in ("ibvs_gym/PointServo-v0", "ibvs_gym/PointTracking-v0", "ibvs_gym/ArmServo-v0"):
        env = gym.make(env_id)
        assert ibvs_gym.load_policy("residual_ppo_seed1", env=env).env_id == "ibvs_gym/PointServo-v0"
        env.close()
    vec = gym.make_vec("ibvs_gym/LineServo-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="LineServo-v0"):
        ibvs_gym.load_policy("ppo_seed0", env=vec)
