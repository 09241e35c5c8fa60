"""Execute the notebooks in place, so that they are committed with their outputs (figures included).

A reader on GitHub or in Jupyter sees every figure without running anything; ``tests/test_notebooks.py``
re-runs each notebook and checks that the committed text outputs are the current ones and that every
figure cell has its image. Run this after changing a notebook or what it shows:

    .venv/bin/python agents/run_notebooks.py [notebooks/NAME.ipynb ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from ibvs_gym._io import write_text

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def execute(path: Path) -> nbformat.NotebookNode:
    """The notebook at ``path`` executed in a fresh kernel, from its own folder (figures inline)."""
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    for cell in nb.cells:  # what varies between runs without saying anything: the kernel's metadata
        cell.get("metadata", {}).pop("execution", None)
    return nb


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("paths", nargs="*", type=Path, help="notebooks (default: all of notebooks/)")
    args = parser.parse_args(argv)
    for path in args.paths or sorted(NOTEBOOKS.glob("*.ipynb")):
        nb = execute(path)
        write_text(path, nbformat.writes(nb) + "\n")  # atomic: a failed run leaves the old file
        print(f"executed {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
