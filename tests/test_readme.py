"""The README's quickstart runs as printed and prints what its comment says."""

import contextlib
import io
import re
from pathlib import Path

README = (Path(__file__).parent.parent / "README.md").read_text()


def test_readme_shows_the_two_commands_first():
    commands = re.findall(r"^make (\w+)", README, flags=re.M)
    assert commands[:2] == ["test", "benchmark"]


def test_quickstart_reproduces_visp():
    block = re.findall(r"```python\n(.*?)```", README, flags=re.S)[0]
    assert len(block.strip().splitlines()) <= 10
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {})
    reason, iterations, max_depth = out.getvalue().split()
    assert (reason, iterations) == ("converged", "191")
    assert 1.0 < float(max_depth) < 1.1
