"""The README's quickstart runs as printed and prints what its comment says."""

import contextlib
import io
import re
from pathlib import Path

README = (Path(__file__).parent.parent / "README.md").read_text()


def test_readme_shows_the_two_commands_first():
    commands = re.findall(r"^make (\w+)", README, flags=re.M)
    assert commands[:2] == ["test", "benchmark"]


def _run(block):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {})
    return out.getvalue().split()


BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_env_quickstart_prints_what_it_says():
    block = BLOCKS[0]
    assert "gym.make" in block and "IBVSPolicy" in block
    expected = re.search(r"# (True \d+ [\d.]+)\n", block).group(1)
    assert " ".join(_run(block)) == expected


def test_shipped_policy_quickstart_prints_what_it_says():
    block = BLOCKS[1]
    assert "ibvs_gym.load_policy" in block
    expected = re.search(r"# (True \d+ [\d.]+)\n", block).group(1)
    assert " ".join(_run(block)) == expected


def test_core_quickstart_reproduces_visp():
    block = BLOCKS[2]
    assert len(block.strip().splitlines()) <= 10
    reason, iterations, max_depth = _run(block)
    assert (reason, iterations) == ("converged", "191")
    assert 1.0 < float(max_depth) < 1.1


def test_readme_arguments_table_is_the_docstring_table():
    from ibvs_gym.envs import PointServoEnv

    doc = PointServoEnv.__doc__.split("## Arguments\n", 1)[1].split("\n\n", 1)[0]
    rows = [line.strip() for line in doc.splitlines() if line.strip()]
    section = README.split("### Constructor arguments", 1)[1]
    assert all(row in section for row in rows)
