"""Helpers of the C-level tests (tests/test_codegen.py, test_c_api.py, test_runtime_c.py).

Builds of the built-in examples are cached per test session under pytest's tmp_path_factory
(one `codegen.build` per example, shared by every test module), and so are the tight-IPOPT
reference closed loops of pacgen.validate. Nothing is written into the repository.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis.validate import reference_runs
from pacgen.backends import common as codegen
from pacgen.problem import spec

HERE = Path(__file__).resolve().parent          # tests/c
REPO = HERE.parent.parent
RUNTIME = REPO / "pacgen" / "backends" / "c_runtime"
STEPS = 40
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-D_POSIX_C_SOURCE=199309L"]
SANITIZE = ["-g", "-O0", "-fno-omit-frame-pointer", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:halt_on_error=1:detect_stack_use_after_return=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}

_problems: dict = {}
_builds: dict = {}
_runs: dict = {}


def problem(name: str):
    if name not in _problems:
        _problems[name] = spec.load(name)
    return _problems[name]


def build(tmp_path_factory, name: str, prefix: str | None = None) -> codegen.BuildResult:
    """The compiled nlp controller of a built-in example (built once per session)."""
    key = (name, prefix)
    if key not in _builds:
        root = tmp_path_factory.mktemp(f"build_{name}")
        _builds[key] = backends.build(problem(name), "nlp", root, prefix)
    return _builds[key]


def reference_run(name: str, steps: int = STEPS):
    """(noise, trajectory) of the tight-IPOPT reference closed loop (pacgen.validate), cached."""
    key = (name, steps)
    if key not in _runs:
        _runs[key] = reference_runs(problem(name), steps, 1)[0]
    return _runs[key]


def numbers(*arrays) -> str:
    """Whitespace-separated text the C test programs read with fscanf (%.17g; nan, inf)."""
    out = []
    for a in arrays:
        out.extend(repr(float(v)) for v in np.asarray(a, float).ravel())
    return " ".join(out) + "\n"


def run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)


def compile_c(out: Path, sources, flags=(), libs=(), includes=()) -> Path:
    """gcc -std=c99 -Wall -Wextra -Werror ...; the assertion message holds gcc's stderr."""
    if shutil.which("gcc") is None:
        import pytest

        pytest.skip("gcc is not on PATH")
    cmd = ["gcc", *CFLAGS, *flags, *(f"-I{d}" for d in includes), f"-I{HERE}", *sources, *libs, "-lm", "-o", out]
    proc = run(cmd)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{proc.stderr}"
    return out


def prefix_flags(prefix: str, tag: str = "") -> list:
    return [f"-DPREFIX{tag}={prefix}", f'-DHEADER{tag}="{prefix}.h"']


def program(out: Path, source: str, built: codegen.BuildResult, flags=(), libs=None) -> Path:
    """A test program of tests/c compiled against lib<prefix>.a and the header only."""
    d, p = built.directory, built.prefix
    # only the public header's directory is on the include path besides tests/c: copy it alone
    inc = out.parent / f"include_{p}"
    inc.mkdir(exist_ok=True)
    shutil.copyfile(d / f"{p}.h", inc / f"{p}.h")
    libs = [d / f"lib{p}.a"] if libs is None else libs
    return compile_c(out, [HERE / source], [*prefix_flags(p), *flags], libs, [inc])


def sanitized_objects(out_dir: Path, built: codegen.BuildResult) -> list:
    """The controller's own sources compiled with AddressSanitizer + UBSan (glue with -Werror)."""
    d, p = built.directory, built.prefix
    out_dir.mkdir(exist_ok=True)
    glue, gen = out_dir / f"{p}.o", out_dir / f"{p}_casadi.o"
    cmds = [["gcc", *CFLAGS, *SANITIZE, "-c", d / f"{p}.c", "-I", d, "-o", glue],
            ["gcc", "-std=c99", *SANITIZE, *codegen.GEN_SILENCE, "-c", d / f"{p}_casadi.c", "-o", gen]]
    procs = [subprocess.Popen([str(c) for c in cmd], stderr=subprocess.PIPE, text=True) for cmd in cmds]
    for cmd, proc in zip(cmds, procs):
        _, err = proc.communicate()
        assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{err}"
    return [glue, gen]


def parse_lines(stdout: str, tag: str) -> list:
    return [line.split() for line in stdout.splitlines() if line.startswith(tag + " ")]
