"""The notebooks are committed executed (figures visible to a reader who only opens them); each is
re-run here: its text outputs must be the committed ones and every figure cell must carry its image,
and what the notebook demonstrates is asserted here, on its printed outputs, not in its cells."""

import re
import sys
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
sys.path.insert(0, str(ROOT / "agents"))


def _texts(nb):
    """Per code cell: its stream text (stdout joined, chunking aside) and whether it shows an image."""
    out = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        text = "".join(o.get("text", "") for o in cell.get("outputs", []) if o.output_type == "stream")
        image = any("image/png" in o.get("data", {}) for o in cell.get("outputs", []))
        out.append((text, image))
    return out


@pytest.fixture(scope="module")
def executed():
    import run_notebooks

    return {path.name: run_notebooks.execute(path) for path in NOTEBOOKS}


def test_there_are_notebooks():
    assert len(NOTEBOOKS) == 4


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_committed_outputs_are_current(path, executed):
    committed = _texts(nbformat.read(path, as_version=4))
    fresh = _texts(executed[path.name])
    assert committed == fresh, f"{path.name} is stale: run .venv/bin/python agents/run_notebooks.py {path}"
    assert any(image for _, image in committed), f"{path.name} shows no figure"
    source = "".join(c.source for c in executed[path.name].cells if c.cell_type == "code")
    assert "matplotlib.use" not in source and "assert " not in source  # figures inline, checks here


def _stdout(executed, name):
    return "".join(text for text, _ in _texts(executed[name]))


def test_kinematics_notebook_shows_the_finite_difference_and_the_exponential_decay(executed):
    out = _stdout(executed, "01_kinematics.ipynb")
    worst = float(re.search(r"largest difference over 100 random twists: (\S+)", out).group(1))
    assert worst < 1e-6
    m = re.search(r"(\w+) after \d+ steps; .* in \[([\d.]+), ([\d.]+)\]", out)
    assert m.group(1) == "converged" and 0.5 < float(m.group(2)) and float(m.group(3)) < 2.0


def test_variants_notebook_shows_the_retreat_and_the_180_degree_behaviour(executed):
    out = _stdout(executed, "02_ibvs_variants.ipynb")
    rel = [float(x) for x in re.search(r"relative difference per angle: \[([^\]]+)\]", out).group(1).split()]
    assert len(rel) == 7 and max(rel) < 5e-3  # Z*/cos(theta/2) from 15 to 165 deg
    assert re.search(r"^desired\s+behind_camera", out, flags=re.M)  # L desired goes through the target
    assert re.search(r"^mean\s+converged\s+min depth\s+0\.750 m\s+max depth\s+0\.750 m", out, flags=re.M)


def test_ppo_notebook_compares_the_shipped_policies_with_the_tuned_baselines(executed):
    """Both shipped PPOs against IBVS current and the tuning's first baseline, each at the gain tuned for the
    tier (it once compared PPO with IBVS at gain 1, untuned, and called it 5x slower), on the notebooks'
    own seed band."""
    from ibvs_gym import baselines

    out = _stdout(executed, "03_ppo_vs_ibvs.ipynb")
    source = "".join(c.source for c in executed["03_ppo_vs_ibvs.ipynb"].cells)
    assert "SEED = 3 * 10**6" in source and "3 000 000 + i" in source
    assert '"commit": "' in out and "-dirty" not in out
    for tier in ("nominal", "flip_noisy"):
        section = out.split(f"{tier}:\n", 1)[1]
        rows = dict(re.findall(r"^  (\S.*?\S)\s+success\s+([\d.]+) %", section, flags=re.M)[:4])
        gain = baselines.tuned_gain("IBVS current", tier)
        assert f"IBVS current (tuned, {gain!r})" in rows and {"ppo_seed0", "ppo_separating_seed0"} <= set(rows)
        assert all("(tuned, " in name for name in rows if not name.startswith("ppo"))
    assert (
        float(
            re.search(r"^  ppo_separating_seed0\s+success\s+([\d.]+) %", out.split("flip_noisy:")[1], flags=re.M).group(
                1
            )
        )
        >= 99.0
    )


def test_arm_notebook_servos_from_rendered_features_that_match_the_projection(executed):
    out = _stdout(executed, "04_arm_rendered_episode.ipynb")
    assert re.search(r"^IBVS mean at the gain tuned on the arm \(\S+\): success after \d+ steps$", out, flags=re.M)
    assert "markers found: at least 4 of 4 at every step" in out
    assert float(re.search(r"largest \|detected - projected\| over the episode: (\S+) px", out).group(1)) < 0.5
