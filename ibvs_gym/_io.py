"""Atomic file writes (a temporary file beside the target, renamed into place, so that an interrupt
never leaves half a results file or checkpoint behind), the benchmark's results folder (staged, locked,
replaced part by part, never touching a file it did not write), paths kept inside their folder, and
the code's git commit for provenance."""

from __future__ import annotations

import argparse
import fcntl
import functools
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """``git describe --always --dirty`` of the checkout this package runs from, or "unknown"; read once
    per process, so that every file a run writes names the commit it started at (an edit or a commit made
    while a long run goes on must not relabel its later reports). ``IBVS_GYM_COMMIT``, when set, is that
    value as a Make recipe read it before its first writer ran (``make readme-speed`` runs two, and the
    second would otherwise see the first's README edit as a dirty tree)."""
    pinned = os.environ.get("IBVS_GYM_COMMIT", "").strip()
    if pinned:
        return pinned
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def changed_since(commit: object, paths: tuple[str, ...]) -> list[str] | None:
    """The files under ``paths`` (relative to the checkout) that differ between ``commit`` and the working
    tree (git diff --name-only), or None when that cannot be told (no checkout, no git, an unknown
    commit): what tells a tuned table that the code it was tuned with has changed."""
    # git_commit's forms: a hash, or describe's tag-n-g<hash>, either maybe -dirty
    m = re.fullmatch(r"(?:[\w.+/-]+-\d+-g)?([0-9a-f]{7,40})(?:-dirty)?", commit) if isinstance(commit, str) else None
    if m is None:
        return None
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "diff", "--name-only", m.group(1), "--", *paths],
            capture_output=True,
            text=True,
            check=True,
            cwd=root,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.split()


def loaded_sources() -> list[str]:
    """The package's source files loaded in this process so far, relative to the checkout
    (``ibvs_gym/controllers/ibvs.py`` ...): after a tuning run, what its results can depend on (a tuned
    table records them, and ``changed_since`` on them tells when it is stale)."""
    package = Path(__file__).resolve().parent
    out = set()
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None) if name.split(".")[0] == "ibvs_gym" else None
        if path and Path(path).resolve().is_relative_to(package):
            out.add(Path(path).resolve().relative_to(package.parent).as_posix())
    return sorted(out)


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


#: The record a results folder keeps of what wrote it: which part wrote which files, at which commit.
RESULTS_MANIFEST = ".ibvs-gym-results.json"
RESULTS_FORMAT = "ibvs-gym-results/1"


class ResultsFolderError(ValueError):
    """An output folder the benchmark refuses to write (it would lose or mix somebody's files)."""


def _refuse_dangerous(out: Path) -> None:
    real = out.resolve()
    cwd, home = Path.cwd().resolve(), Path.home().resolve()
    if real == Path(real.anchor):
        raise ResultsFolderError(f"--out {out}: is the file system's root; choose a folder of its own")
    if real == home:
        raise ResultsFolderError(f"--out {out}: is the home folder; choose a folder of its own, e.g. results/")
    if cwd == real or cwd.is_relative_to(real):
        raise ResultsFolderError(
            f"--out {out}: holds the working directory {cwd}, which a new run would replace; choose a folder "
            "of its own, e.g. results/"
        )
    if real.exists() and not real.is_dir():
        raise ResultsFolderError(f"--out {out}: is a file, not a folder")


def read_results_manifest(out: Path) -> dict[str, dict[str, object]]:
    """{part: {"files": [...], ...}} of a results folder the benchmark wrote; {} for a missing or empty
    folder.

    Raises:
        ResultsFolderError: the folder holds a file (or folder) that no recorded part wrote, naming it,
            or its manifest is not one.
    """
    out = Path(out)
    if not out.exists():
        return {}
    path = out / RESULTS_MANIFEST
    parts: dict[str, dict[str, object]] = {}
    if path.exists():
        try:
            data = json.loads(path.read_text())
            if data.get("format") != RESULTS_FORMAT or not isinstance(data.get("parts"), dict):
                raise ValueError("not a results manifest")
            for part, entry in data["parts"].items():
                files = entry.get("files") if isinstance(entry, dict) else None
                if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
                    raise ValueError(f"part {part!r} has no list of files")
                parts[part] = entry
        except (ValueError, AttributeError) as exc:
            raise ResultsFolderError(f"--out {out}: {path.name} is damaged ({exc}); move the folder away") from None
    known = {f for e in parts.values() for f in e["files"]}  # type: ignore[union-attr]
    known_dirs = {str(p) for f in known for p in Path(f).parents if str(p) != "."}
    for root, dirs, files in os.walk(out):
        rel_root = Path(root).relative_to(out)
        for name in sorted(dirs):
            rel = str(rel_root / name)
            if rel not in known_dirs or (Path(root) / name).is_symlink():
                raise ResultsFolderError(_foreign(out, rel, bool(parts)))
        for name in sorted(files):
            rel = str(rel_root / name)
            if rel != RESULTS_MANIFEST and rel not in known:
                raise ResultsFolderError(_foreign(out, rel, bool(parts)))
    return parts


def _foreign(out: Path, rel: str, has_manifest: bool) -> str:
    why = "which no benchmark run recorded" if has_manifest else f"and no {RESULTS_MANIFEST} of a benchmark run"
    return (
        f"--out {out}: holds {rel!r}, {why}; a new run replaces the folder's parts, so it refuses to touch it. "
        "Move the file away, or choose another --out"
    )


#: The manifest's entry of the files a run writes at the top of its folder (its summary), beside the parts'.
TOP = "summary"


@contextmanager
def results_folder(out: Path, parts: list[str], meta: dict[str, object]) -> Iterator[Path]:
    """Stage a benchmark run's parts and put them into ``out`` at the end, keeping the other parts.

    Yields a fresh staging folder beside ``out``; each part writes its files under ``stage/<part>/``, and the
    run its summary at the top (recorded as the entry ``TOP``, replacing an earlier run's).
    When the block ends without an exception, the parts of the previous run that did not run now are
    carried over (hard links), the manifest records which part wrote which files (with ``meta``: the
    commit and the command line), and the staging folder replaces ``out`` by renames, so ``out`` is at
    every moment the old results, or the new ones whole. On an exception the stage is removed and
    ``out`` is left as it was.

    Safety: ``out`` may not be the root, the home folder, the working directory or one of its parents,
    nor hold a file that the benchmark did not write (``read_results_manifest``). A lock file beside
    it (``.<name>.lock``) admits one run at a time; a second one is refused with the holder's pid.
    Staging folders a killed run left (``.<name>.partial-*``, ``.<name>.old-*``) are removed.

    Raises:
        ResultsFolderError: one of the refusals above, before anything is computed or written.
    """
    out = Path(out).absolute()
    _refuse_dangerous(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lock_path = out.parent / f".{out.name}.lock"
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise ResultsFolderError(
                f"--out {out}: another benchmark run (pid {holder}) is writing it (lock {lock_path}); wait for it "
                "to end or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        for stale in [*out.parent.glob(f".{out.name}.partial-*"), *out.parent.glob(f".{out.name}.old-*")]:
            shutil.rmtree(stale, ignore_errors=True)  # we hold the lock: no run owns them
        previous = read_results_manifest(out)
        stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
        try:
            yield stage
            for d in sorted((d for d in stage.rglob("*") if d.is_dir()), reverse=True):
                if not any(d.iterdir()):
                    d.rmdir()  # an empty folder would be a stranger to the next run's check
            record: dict[str, dict[str, object]] = {}
            for part in parts:
                folder = stage / part
                files = sorted(str(p.relative_to(stage)) for p in folder.rglob("*") if p.is_file())
                if files:
                    record[part] = {**meta, "files": files}
            top = sorted(p.name for p in stage.iterdir() if p.is_file())  # the run's summary, at the top
            if top:
                record[TOP] = {**meta, "files": top}
            for part, entry in previous.items():
                if part in parts or (stage / part).exists() or (part == TOP and top):
                    continue
                kept = [f for f in entry["files"] if (out / f).is_file()]  # type: ignore[union-attr]
                for f in kept:
                    (stage / f).parent.mkdir(parents=True, exist_ok=True)
                    try:
                        os.link(out / f, stage / f)
                    except OSError:
                        shutil.copy2(out / f, stage / f)
                record[part] = {**entry, "files": kept}
            manifest = {"format": RESULTS_FORMAT, "parts": dict(sorted(record.items()))}
            write_text(stage / RESULTS_MANIFEST, json.dumps(manifest, indent=1) + "\n")
            for p in [stage, *(d for d in stage.rglob("*") if d.is_dir())]:
                os.chmod(p, default_mode(directory=True))  # mkdtemp makes the stage 0700
            replace_folder(stage, out)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
    finally:
        os.close(fd)  # releases the lock


def replace_folder(new: Path, dest: Path) -> None:
    """Put the folder ``new`` at ``dest`` by renames: the old ``dest`` (if any) is moved aside first and
    removed after, so ``dest`` is at every moment either the old folder, absent, or the new one."""
    old = None
    if dest.exists():
        old = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.old-"))
        os.rmdir(old)
        os.replace(dest, old)
    os.replace(new, dest)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def generated_pages(readme: Path) -> list[Path]:
    """The files whose generated blocks the writers fill: the README and every markdown page of the docs
    site beside it (``docs/**/*.md``)."""
    readme = Path(readme)
    return [readme, *sorted((readme.parent / "docs").glob("**/*.md"))]


def replace_block(path: Path, name: str, body: str | Callable[[Path], str]) -> None:
    """Replace the text between ``<!-- NAME -->`` and ``<!-- /NAME -->`` with ``body`` (atomically) in every
    file of ``generated_pages(path)`` that holds those markers: the README's and the docs pages' generated
    blocks (``benchmark:env``, ``speed:core``, ...), one block possibly in several pages. ``body`` may be a
    function of the page (a block whose links are relative to it).

    Raises:
        ValueError: naming the files when none has such markers.
    """
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    found = False
    for page in generated_pages(path):
        text = page.read_text()
        if begin not in text or end not in text:
            continue
        head, rest = text.split(begin, 1)
        block = body(page) if callable(body) else body
        write_text(page, f"{head}{begin}\n{block.strip()}\n{end}{rest.split(end, 1)[1]}")
        found = True
    if not found:
        raise ValueError(f"neither {path} nor the docs pages beside it have {begin} ... {end} markers")


def write_measured(path: Path, name: str, printed: str) -> None:
    """Put what a measuring script printed between the ``<!-- NAME -->`` markers of ``path`` or the docs
    pages beside it, headed by the script, the commit, the date and the machine's core count
    (``replace_block``)."""
    import sys
    import time

    script = Path(sys.argv[0]).as_posix()
    head = f"`{script}` at commit {git_commit()}, {time.strftime('%Y-%m-%d')}, on {os.cpu_count()} cores:"
    replace_block(path, name, f"{head}\n\n```\n{printed.strip()}\n```")


def measuring_parser(doc: str, name: str) -> argparse.ArgumentParser:
    """A measuring script's argument parser: its docstring's first line, and ``--readme`` (the README whose
    ``<!-- NAME -->`` block, or the docs page's beside it, gets what the script prints: ``print_and_record``)."""
    parser = argparse.ArgumentParser(description=doc.split("\n")[0])
    parser.add_argument(
        "--readme",
        type=Path,
        default=None,
        help=f"also write what is printed between the {name} markers of this README or the docs pages beside it",
    )
    return parser


def print_and_record(run: Callable[[], None], readme: Path | None, name: str) -> None:
    """Call ``run`` (a measuring script's body, which prints its tables) and, given ``readme``, put what it
    printed between the ``<!-- NAME -->`` markers of that file or the docs pages beside it, with the commit
    (``write_measured``)."""
    import contextlib
    import io
    import sys

    copy, target = io.StringIO(), sys.stdout

    class Tee(io.TextIOBase):
        def write(self, text: str) -> int:
            copy.write(text)
            return target.write(text)

        def flush(self) -> None:
            target.flush()

    with contextlib.redirect_stdout(Tee()):
        run()
    if readme is not None:
        write_measured(readme, name, copy.getvalue())


#: The modules each optional extra of the package brings (``pyproject.toml``'s ``optional-dependencies``).
EXTRAS = {
    "arm": ("mujoco", "mink", "daqp"),
    "rl": ("torch", "stable_baselines3", "safetensors", "yaml", "matplotlib", "rliable"),
}


def missing_extra(exc: ModuleNotFoundError, extra: str, what: str) -> ModuleNotFoundError:
    """The error to raise when ``what`` needs ``extra``'s module that ``exc`` found missing: one that says which
    extra to install; ``exc`` itself when the missing module is not one of that extra's (a real bug)."""
    top = (exc.name or "").split(".")[0]
    if top not in EXTRAS[extra]:
        return exc
    return ModuleNotFoundError(
        f"{what} needs {top}, of the {extra!r} extra: pip install 'ibvs-gym[{extra}]'"
        + (" (torch==2.13.0 first, the CPU build, as the Makefile installs it)" if extra == "rl" else ""),
        name=exc.name,
    )
