"""The build cache: a finished build folder, kept under a key of everything its files depend on.

A campaign builds the same controller many times (conformance reruns, a report after a build, a
second ``pacgen build`` of an unchanged spec), and gcc on generated C dominates each build. The key
is a SHA-256 of the problem, the backend, the prefix, precision, target and build options, the
terminal ingredients when the caller gives them, every file of the installed pacgen package (its
Python, templates and C runtime), and the versions of CasADi, OSQP, numpy, scipy and the target's
compiler: any change to what produces the files misses the cache, so a stale library is never
reused. An entry is written to a temporary folder and renamed into place, so concurrent builds of
one key (conformance workers) never see half an entry. The cache holds at most ``limit`` bytes;
the entries used longest ago are removed first.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from pacgen.errors import SpecError

ENV = "PACGEN_CACHE"          # a folder, or "off" for no cache (the command line's --cache wins)
LIMIT_BYTES = 2 * 1024 ** 3   # default size limit of a cache folder
RESULT = "result.json"        # the BuildResult of an entry, next to its files in build/
PACKAGE = Path(__file__).resolve().parents[1]


def default_dir() -> Path | None:
    """The cache folder when none is given: ``$PACGEN_CACHE`` ("off": None), else the folder
    ``builds`` of ``pacgen`` under ``$XDG_CACHE_HOME`` or ``~/.cache``."""
    env = os.environ.get(ENV)
    if env:
        return None if env.lower() == "off" else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "pacgen" / "builds"


def default_dir_text() -> str:
    """Where the default cache folder is, in words (help texts)."""
    return "$XDG_CACHE_HOME/pacgen/builds or ~/.cache/pacgen/builds"


# what makes a controller and its reference: the stages before the analysis and the command line
CONTROLLER_CODE = ("problem", "model.py", "design", "ocp.py", "stages.py", "controllers", "backends", "family")


def _files_digest(roots) -> str:
    """SHA-256 over the path and bytes of every file below ``roots`` (byte code excluded)."""
    h = hashlib.sha256()
    for root in roots:
        for path in sorted([root] if root.is_file() else root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                h.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def sources_digest() -> str:
    """SHA-256 over the path and bytes of every file of the pacgen package (byte code excluded)."""
    return _files_digest([PACKAGE])


@functools.lru_cache(maxsize=1)
def controller_digest() -> str:
    """SHA-256 of the code that decides a controller's and its reference's numbers (``CONTROLLER_CODE``:
    spec, model, design, OCP, controllers, backends with their C, the random family), not of the
    analysis and command line around them. A long campaign records it and a resumed one refuses a
    file of other solver code, so its figures never mix two versions of the solvers, while work on
    the reports and the command line leaves it resumable."""
    return _files_digest([PACKAGE / name for name in CONTROLLER_CODE])


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "none"


@functools.lru_cache(maxsize=8)
def compiler_version(cc: str) -> str:
    """The first line of ``cc --version`` ("none" when it does not run)."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return "none"
    return out.splitlines()[0] if out else "none"


def _plain(value):
    """JSON for what a key holds: arrays as lists, dataclasses (option objects) as dicts."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    if hasattr(value, "items"):
        return dict(value.items())
    return repr(value)   # an object without a stable text misses the cache, it never hits wrongly


def key(problem, backend: str, prefix: str, precision: str, options, target: str, compiler: str,
        terminal=None) -> str:
    """The cache key of one build (hex SHA-256; see the module docstring for what it holds)."""
    payload = {
        "problem": problem.to_dict(), "backend": backend, "prefix": prefix, "precision": precision,
        "options": options, "target": target,
        "terminal": None if terminal is None else dataclasses.asdict(terminal),
        "sources": sources_digest(), "compiler": compiler_version(compiler),
        "versions": {d: _version(d) for d in ("casadi", "osqp", "numpy", "scipy")},
    }
    text = json.dumps(payload, sort_keys=True, default=_plain)
    return hashlib.sha256(text.encode()).hexdigest()


def check_dir(folder) -> Path:
    """``folder`` as a Path, refused when it exists and is not a folder.

    Raises
    ------
    SpecError
        Naming --cache.
    """
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise SpecError("--cache", f"'{path}' exists and is not a folder")
    return path


def fetch(folder: Path, digest: str, out_dir: Path) -> dict | None:
    """Copy the entry ``digest`` into ``out_dir`` and return its stored BuildResult fields (None on
    a miss). Marks the entry as used now."""
    entry = Path(folder) / digest
    try:
        fields = json.loads((entry / RESULT).read_text())
    except (OSError, ValueError):
        return None
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copytree(entry / "build", out_dir, dirs_exist_ok=True)
    now = time.time()
    os.utime(entry, (now, now))
    return fields


def store(folder: Path, digest: str, out_dir: Path, fields: dict, limit: int = LIMIT_BYTES) -> None:
    """Keep ``out_dir`` as the entry ``digest`` (written aside, renamed into place), then trim the
    cache to ``limit`` bytes. A cache that cannot be written is skipped: the build stands."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=folder))
        shutil.copytree(out_dir, tmp / "build")
        (tmp / RESULT).write_text(json.dumps(fields, sort_keys=True))
        try:
            os.rename(tmp, folder / digest)
        except OSError:          # another process stored the same key first
            shutil.rmtree(tmp, ignore_errors=True)
        trim(folder, limit)
    except OSError:
        return


def annotate(folder, digest: str, fields: dict) -> None:
    """Add ``fields`` to the stored BuildResult of the entry ``digest`` (written aside, renamed into
    place): what a caller derives once from a build and wants back with it, as ``pacgen build`` the
    design certificate. A missing entry or a cache that cannot be written is skipped."""
    path = Path(folder) / digest / RESULT
    try:
        stored = json.loads(path.read_text())
        tmp = path.with_name(f".{RESULT}.{os.getpid()}")
        tmp.write_text(json.dumps({**stored, **fields}, sort_keys=True))
        os.replace(tmp, path)
    except (OSError, ValueError):
        return


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def entries(folder) -> list:
    """(last use, bytes, path) of every entry, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    out = [(p.stat().st_mtime, _size(p), p) for p in folder.iterdir()
           if p.is_dir() and not p.name.startswith(".") and (p / RESULT).exists()]
    return sorted(out)


def trim(folder, limit: int) -> int:
    """Remove the entries used longest ago until the rest fit in ``limit`` bytes; returns how many
    were removed."""
    found = entries(folder)
    total = sum(size for _, size, _ in found)
    removed = 0
    for _, size, path in found:
        if total <= limit:
            break
        shutil.rmtree(path, ignore_errors=True)
        total -= size
        removed += 1
    return removed


def clear(folder) -> tuple:
    """Remove every entry (and stale incoming folders); returns (entries, bytes) removed."""
    folder = Path(folder)
    if not folder.is_dir():
        return 0, 0
    n = size = 0
    for p in folder.iterdir():
        if p.is_dir() and ((p / RESULT).exists() or p.name.startswith(".incoming-")):
            n += not p.name.startswith(".")
            size += _size(p)
            shutil.rmtree(p, ignore_errors=True)
    return n, size
