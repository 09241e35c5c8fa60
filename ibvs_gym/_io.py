"""Atomic file writes (a temporary file beside the target, renamed into place, so that an interrupt
never leaves half a results file or checkpoint behind) and the code's git commit for provenance."""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: Path, write: Callable[[str], None]) -> None:
    """Call write(tmp) on a temporary path beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        # mkstemp makes the file 0600: give it the target's mode, or a new file's under the umask
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else default_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def default_mode(directory: bool = False) -> int:
    """The mode a new file (0o666) or folder (0o777) gets under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def write_text(path: Path, text: str) -> None:
    """Write text atomically."""
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def git_commit() -> str:
    """``git describe --always --dirty`` of the checkout this package runs from, or "unknown"."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], capture_output=True, text=True,
                             check=True, cwd=Path(__file__).resolve().parent)  # fmt: skip
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def resolve_inside(folder: Path, name: object, what: str) -> Path:
    """``folder / name`` for a relative ``name`` that stays inside ``folder`` (symlinks resolved).

    Raises:
        ValueError: naming ``what`` when ``name`` is not a string, is absolute, or leaves the folder.
    """
    if not isinstance(name, str) or not name or "\x00" in name:
        raise ValueError(f"{what}: expected a file name inside {folder}, got {name!r}")
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"{what}: {name!r} is not a path inside {folder}")
    base = Path(folder).resolve()
    target = (base / rel).resolve()
    if not target.is_relative_to(base):
        raise ValueError(f"{what}: {name!r} resolves to {target}, outside {folder}")
    return target


def shipped_path(*parts: str) -> Path:
    """A folder or file shipped with the project: inside the installed wheel (``ibvs_gym/data/...``,
    see pyproject's force-include) or, in a checkout, at the repository's top (``checkpoints/...``,
    ``configs/...``)."""
    packaged = Path(__file__).resolve().parent / "data" / Path(*parts)
    return packaged if packaged.exists() else Path(__file__).resolve().parents[1] / Path(*parts)
