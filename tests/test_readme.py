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


GENERATED = re.compile(r"<!-- (benchmark|speed):(\w+) -->\n(.*?)<!-- /\1:\2 -->", re.S)


def _blocks():
    return {f"{kind}:{name}": body for kind, name, body in GENERATED.findall(README)}


def test_the_result_in_brief_says_what_the_goal_check_decided():
    """The generated result in brief at the top and the goal check's bullets in the env part agree, tier by
    tier: the learned algorithms that meet the goal are the same (the README once said "meets the goal" in
    prose where the generated bullets said "not met")."""
    blocks = _blocks()
    bullets = re.findall(r"^- (.+?), (\w+): .*\*\*(met|not met)\*\*$", blocks["benchmark:env"], flags=re.M)
    assert bullets, "the env part has no goal-check bullets"
    met = {}
    for algo, tier, verdict in bullets:
        met.setdefault(tier, set())
        if verdict == "met":
            met[tier].add(algo)
    brief = re.findall(
        r"^- \*\*(\w+)\*\*: goal met by (.+?)\. Best tuned baseline", blocks["benchmark:summary"], flags=re.M
    )
    said = {tier: set() if who == "no learned algorithm" else set(who.split(", ")) for tier, who in brief}
    assert said == met


def _prose():
    """The README without its generated blocks, code blocks and the "What is checked" section (which states
    the tests' reference values and tolerances, each asserted by a test)."""
    text = GENERATED.sub("", README)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    head, _, rest = text.partition("## What is checked")
    return head + ("\n## " + rest.split("\n## ", 1)[1] if "\n## " in rest else "")


#: Numbers in prose that are parameters or rules, not results: the NOISY tier's definition, the goal
#: check's rule, ViSP's case settings, MuJoCo's timestep.
PARAMETERS = (
    r"\+-\d+ %",
    r"depth noise 2 %",
    r"2 % feature dropout",
    r"within 20 % of the baseline",
    r"MuJoCo's 2 ms step",
    r"dt = 0\.04 s",
)
RESULT = re.compile(
    r"\d+(\.\d+)?\s?%|\d[\d,.]*\s?[kM]?\s?(env-steps|steps|iterations|decisions|frames|updates)?"
    r"(/s\b| a second| per second)|\b\d+(\.\d+)?x(?!\d)|\d+(\.\d+)?\s?(ms|us)\b|\d+(\.\d+)? s\b|"
    r"\b[Mm]easured\b"
)


def test_the_prose_holds_no_hand_written_result():
    """Every result a reader sees (a success rate, a speed, a time, a verdict) is in a generated block, with
    the commit it came from; the prose around them states parameters and rules only (PARAMETERS)."""
    prose = _prose()
    for pattern in PARAMETERS:
        prose = re.sub(pattern, "", prose)
    hits = [line.strip() for line in prose.splitlines() if RESULT.search(line)]
    assert not hits, "results written by hand (generate them, or say them without numbers):\n" + "\n".join(hits)
    verdicts = re.findall(r"\*\*(?:met|not met)\*\*|meets the goal|\bbeats\b|outperforms", prose)
    assert not verdicts, verdicts


def test_every_generated_block_is_filled_and_names_its_commit():
    blocks = _blocks()
    assert {"benchmark:summary", "benchmark:env", "benchmark:arm", "speed:core", "speed:env"} <= set(blocks)
    for name, body in blocks.items():
        assert body.strip(), f"{name} is empty: run make readme-tables / make readme-speed"
    for name in ("benchmark:summary", "speed:core", "speed:env"):
        assert re.search(r"commit [0-9a-f]{7,}", blocks[name]), name
