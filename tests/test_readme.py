"""The README and the documentation site: short, every code block runs as printed and prints what its
comments say, every result is generated, and the site builds with warnings as errors."""

import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()
PAGES = {p.relative_to(ROOT).as_posix(): p.read_text() for p in sorted((ROOT / "docs").glob("**/*.md"))}
#: the README and every docs page
TEXTS = {"README.md": README, **PAGES}


def test_readme_is_short_and_shows_the_two_commands_first():
    assert len(README.splitlines()) <= 300
    commands = re.findall(r"^make (\w+)", README, flags=re.M)
    assert commands[:2] == ["test", "benchmark"]
    for section in ("## Installation", "## The two commands", "## Quickstart"):
        assert section in README


def _printed(block, where):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, where, "exec"), {})
    return out.getvalue().splitlines()


#: every python block of the README and the docs pages, with where it is
BLOCKS = [
    pytest.param(block, name, id=f"{name}:{k}")
    for name, text in TEXTS.items()
    for k, block in enumerate(re.findall(r"```python\n(.*?)```", text, flags=re.S))
]


def _agrees(printed, expected):
    """The printed tokens equal the comment's, a token ending in "..." matching as a prefix."""
    got, want = printed.split(), expected.split()
    return len(got) == len(want) and all(
        g.startswith(w[:-3]) if w.endswith("...") else g == w for g, w in zip(got, want, strict=True)
    )


@pytest.mark.parametrize(("block", "where"), BLOCKS)
def test_every_code_block_prints_what_its_comments_say(block, where):
    """Each ``print(...)  # expected`` line of a block: the block's printed lines, in order, are those
    comments (the README's quickstart and the docs pages' examples)."""
    expected = re.findall(r"^\s*print\(.*\)\s*#\s*(.+)$", block, flags=re.M)
    assert expected, f"a python block in {where} prints nothing to compare with"
    printed = _printed(block, where)
    assert len(printed) == len(expected), (printed, expected)
    for got, want in zip(printed, expected, strict=True):
        assert _agrees(got, want), f"{where}: printed {got!r}, the comment says {want!r}"


def test_the_readme_has_its_three_quickstarts():
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert "gym.make" in blocks[0] and "IBVSPolicy" in blocks[0]
    assert "ibvs_gym.load_policy" in blocks[1]
    assert len(blocks[2].strip().splitlines()) <= 10 and "converged 191" in blocks[2]


def test_the_comparison_catches_a_wrong_print():
    assert _agrees("converged 191 1.0412", "converged 191 1.04...")
    assert not _agrees("converged 192 1.0412", "converged 191 1.04...")
    assert not _agrees("True 120", "True 120 1.32")


def test_docs_arguments_table_is_the_docstring_table():
    from ibvs_gym.envs import PointServoEnv

    doc = PointServoEnv.__doc__.split("## Arguments\n", 1)[1].split("\n\n", 1)[0]
    rows = [line.strip() for line in doc.splitlines() if line.strip()]
    section = PAGES["docs/envs.md"].split("## Constructor arguments", 1)[1]
    assert all(row in section for row in rows)


def test_every_env_has_its_reference_page_section():
    import gymnasium as gym

    import ibvs_gym

    page = PAGES["docs/api/envs.md"]
    for env_id in ibvs_gym.ENV_IDS:
        module, cls = gym.spec(env_id).entry_point.split(":")
        assert f"## `{env_id}`" in page and f"::: {module}.{cls}" in page, env_id


def test_every_page_is_in_the_site_navigation():
    nav = (ROOT / "mkdocs.yml").read_text().split("\nnav:", 1)[1]
    for name in PAGES:
        assert name.removeprefix("docs/") in nav, name


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    """``mkdocs build --strict`` (``make docs``): a broken link, a missing page or anchor, a missing README
    section of a snippet, or an env docstring mkdocstrings cannot render fails it."""
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent))
    assert mkdocs is not None, "mkdocs is not installed in this environment (requirements.lock pins it)"
    proc = subprocess.run(
        [mkdocs, "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, check=False, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    html = (tmp_path / "site" / "api" / "envs" / "index.html").read_text()
    assert "Arguments" in html and "success_tolerance_px" in html  # the docstrings were rendered
    home = (tmp_path / "site" / "index.html").read_text()
    assert "goal met by" in home  # the README's result in brief, included


GENERATED = re.compile(r"<!-- (benchmark|speed):([\w:]+) -->\n(.*?)<!-- /\1:\2 -->", re.S)


def _blocks():
    return {f"{kind}:{name}": body for text in TEXTS.values() for kind, name, body in GENERATED.findall(text)}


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


def _prose(text):
    """A page without its generated blocks and code blocks."""
    text = GENERATED.sub("", text)
    return re.sub(r"```.*?```", "", text, flags=re.S)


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
    r"\b[Mm]easured\b|\b\d+ (minutes|MB)\b"
)


@pytest.mark.parametrize("name", [n for n in TEXTS if n != "docs/checked.md"])
def test_the_prose_holds_no_hand_written_result(name):
    """Every result a reader sees (a success rate, a speed, a time, a verdict) is in a generated block, with
    the commit it came from; the prose around them states parameters and rules only (PARAMETERS). The
    page of what is checked states the tests' reference values and tolerances, each asserted by a test."""
    prose = _prose(TEXTS[name])
    for pattern in PARAMETERS:
        prose = re.sub(pattern, "", prose)
    hits = [line.strip() for line in prose.splitlines() if RESULT.search(line)]
    assert not hits, f"{name}: results written by hand (generate them, or say them without numbers):\n" + "\n".join(
        hits
    )
    verdicts = re.findall(r"\*\*(?:met|not met)\*\*|meets the goal|\bbeats\b|outperforms", prose)
    assert not verdicts, verdicts


def test_every_plot_block_is_on_a_page_and_shows_the_plots_the_docs_keep():
    """``make readme-tables`` copies the plots into docs/plots/ and lists them in the pages' plot blocks
    (``cli.update_plots``): each block of ``cli.PLOT_BLOCKS`` is on a page, shows images only, and every
    image it links is there (the site build fails on a missing one too)."""
    from ibvs_gym.benchmark.cli import PLOT_BLOCKS

    for name, (part, wanted) in PLOT_BLOCKS.items():
        pages = [p for p, text in TEXTS.items() if f"<!-- benchmark:plots:{name} -->" in text]
        assert pages, f"no docs page shows benchmark:plots:{name}"
        for page in pages:
            body = _blocks_of(TEXTS[page])[f"benchmark:plots:{name}"]
            lines = [line for line in body.splitlines() if line.strip()]
            links = [m[1] for line in lines if (m := re.fullmatch(r"!\[[^]]*\]\(([^)]+)\)", line))]
            assert links and len(links) == len(lines), body  # images, nothing else
            for link in links:
                assert (ROOT / page).parent.joinpath(link).resolve().is_file(), f"{page}: {link}"
                assert Path(link).parent.name == part and wanted(Path(link).name), link
            kept = sorted(f.name for f in (ROOT / "docs" / "plots" / part).glob("*.png") if wanted(f.name))
            assert sorted(Path(x).name for x in links) == kept, page


def _blocks_of(text):
    return {f"{kind}:{name}": body for kind, name, body in GENERATED.findall(text)}


def test_every_generated_block_is_filled_and_names_its_commit():
    blocks = _blocks()
    assert {"benchmark:summary", "benchmark:env", "benchmark:arm", "speed:core", "speed:env", "speed:tests"} <= set(
        blocks
    )
    for name, body in blocks.items():
        assert body.strip() and "make readme-" not in body, f"{name} is empty: run make readme-tables / readme-speed"
    for name in ("benchmark:summary", "speed:core", "speed:env", "speed:tests"):
        assert re.search(r"commit [0-9a-f]{7,}", blocks[name]), name
