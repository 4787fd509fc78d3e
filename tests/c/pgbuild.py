"""Helpers of the C-level tests (tests/test_codegen.py, test_c_api.py, test_rti.py, test_runtime_c.py).

Builds of the built-in examples are cached per test session under pytest's tmp_path_factory
(one `codegen.build` per example, shared by every test module), and so are the tight-IPOPT
reference closed loops of pacgen.validate. Nothing is written into the repository.

The test programs of tests/c serve every backend; `-DPG_RTI` adds the checks of the rti-only API
(P_rti_set_iterations, P_rti_timing). The helpers here write their input files, compile them and
check what every backend must print alike; the test modules check the rest.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import numpy as np

import pacgen
from pacgen import backends, family
from pacgen.analysis.validate import reference_runs
from pacgen.backends import common as codegen
from pacgen.backends.whole import osqp_rti
from pacgen.model import Model
from pacgen.problem import spec

HERE = Path(__file__).resolve().parent          # tests/c
REPO = HERE.parent.parent
RUNTIME = REPO / "pacgen" / "backends" / "c_runtime"
STEPS = 40
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-D_POSIX_C_SOURCE=199309L"]
SANITIZE = ["-g", "-O0", "-fno-omit-frame-pointer", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
TSAN = ["-g", "-O1", "-fsanitize=thread", "-pthread"]
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:halt_on_error=1:detect_stack_use_after_return=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}

_problems: dict = {}
_builds: dict = {}
_runs: dict = {}


def problem(name: str):
    if name not in _problems:
        _problems[name] = spec.load(name)
    return _problems[name]


def problem_of(name: str):
    """A built-in example, or the small draw ``family_<seed>`` of the random family."""
    return family.load(int(name.split("_")[1]), "small") if name.startswith("family_") else problem(name)


class Built(NamedTuple):
    """What the helpers here use of a build: its folder and C prefix."""
    directory: object
    prefix: str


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


BINARY = re.compile(r"^(lib.*\.(so|a)|.*\.(o|su)|main)$")   # build products; .su: -fstack-usage


def source_files(directory: Path) -> dict:
    """Every non-binary file of a build directory: name -> bytes."""
    out = {}
    for f in sorted(directory.iterdir()):
        if f.is_file() and not BINARY.match(f.name):
            data = f.read_bytes()
            assert b"\0" not in data, f"{f.name} looks binary"
            out[f.name] = data
    return out


def without_certificate(files: dict) -> dict:
    """``files`` (:func:`source_files`) without what ``pacgen build`` writes after the build, the design
    certificate's verdict ("certified" in problem.json, ``#define <PREFIX>_CERTIFIED`` in the header),
    so that a CLI build compares with one made from Python (which computes no certificate)."""
    out = {}
    for name, data in files.items():
        text = data.decode()
        if name == "problem.json":
            text = re.sub(r'^\s*"certified": (true|false),?\n', "", text, flags=re.M)
        elif name.endswith(".h"):
            text = re.sub(r"^#define \w+_CERTIFIED .*\n", "", text, flags=re.M)
        out[name] = text.encode()
    return out


# a decimal literal that is not part of a name (a183, casadi_s0) or of another literal
_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![\w.])")
NUMBER_RTOL, NUMBER_ATOL = 1e-9, 1e-12


def text_differences(a: str, b: str, rtol: float = NUMBER_RTOL, atol: float = NUMBER_ATOL) -> list:
    """Where two generated texts differ other than by the rounding of a CPU's kernels.

    The text between the numbers must be equal; the numbers must agree within
    |x - y| <= atol + rtol max(|x|, |y|). A design number can round either way on another CPU
    (docs/backends.md); a real change moves a number by far more, or changes the text.
    Returns up to 5 descriptions (empty: the texts agree).
    """
    pa, pb = _NUMBER.split(a), _NUMBER.split(b)
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    if pa != pb:
        i = next((k for k, (x, y) in enumerate(zip(pa, pb)) if x != y), min(len(pa), len(pb)))
        line = sum(s.count("\n") for s in pa[:i]) + sum(s.count("\n") for s in na[:i]) + 1
        return [f"text differs near line {line}: {pa[i][:60]!r} vs {pb[i][:60]!r}" if i < min(len(pa), len(pb))
                else f"one text ends near line {line}"]
    out = []
    for k, (x, y) in enumerate(zip(na, nb)):
        fx, fy = float(x), float(y)
        if abs(fx - fy) > atol + rtol * max(abs(fx), abs(fy)):
            line = sum(s.count("\n") for s in pa[:k + 1]) + sum(s.count("\n") for s in na[:k]) + 1
            out.append(f"line {line}: {x} vs {y}")
            if len(out) == 5:
                break
    return out


def source_differences(a: dict, b: dict) -> dict:
    """text_differences of two {file name: bytes} sets of generated sources, per file that differs;
    a file in only one of them is reported as such."""
    out = {n: ["only in one build"] for n in sorted(set(a) ^ set(b))}
    for n in sorted(set(a) & set(b)):
        if a[n] != b[n] and (d := text_differences(a[n].decode(), b[n].decode())):
            out[n] = d
    return out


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


def require_sanitizers(tmp: Path, sanitize=SANITIZE) -> None:
    """Skip the calling test when gcc cannot link ``sanitize`` (-fsanitize=address,undefined) here."""
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "p.c").write_text("int main(void) { return 0; }\n")
    if run(["gcc", *sanitize, tmp / "p.c", "-o", tmp / "p"]).returncode != 0:
        import pytest

        pytest.skip(f"gcc cannot link {' '.join(sanitize)} here")


def sanitized_objects(out_dir: Path, built: codegen.BuildResult, sanitize=SANITIZE) -> list:
    """The controller's own sources compiled with ``sanitize`` (AddressSanitizer + UBSan unless told):
    the glue with -Werror, the generated CasADi code (and the stage functions' file of an rti --qp
    riccati build) and (rti --qp osqp) the OSQP sources with the backend's warning list."""
    d, p = built.directory, built.prefix
    osqp = d / "osqp"
    if osqp.is_dir():
        includes, silence = [d, osqp, osqp / "inc" / "public", osqp / "inc" / "private"], osqp_rti.OSQP_SILENCE
    else:
        includes, silence = [d], codegen.GEN_SILENCE
    generated = [d / f"{p}_casadi.c", *sorted(d.glob(f"{p}_st_stages.c")), *sorted(osqp.rglob("*.c"))]
    out_dir.mkdir(exist_ok=True)
    cmds = [["gcc", *flags, *sanitize, *(f"-I{i}" for i in includes), "-c", src, "-o", out_dir / f"{k:02d}_{src.stem}.o"]
            for k, (src, flags) in enumerate([(d / f"{p}.c", CFLAGS), *((g, ["-std=c99", *silence]) for g in generated)])]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        procs = list(pool.map(run, cmds))
    for cmd, proc in zip(cmds, procs):
        assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{proc.stderr}"
    return [cmd[-1] for cmd in cmds]


def parse_lines(stdout: str, tag: str) -> list:
    return [line.split() for line in stdout.splitlines() if line.startswith(tag + " ")]


# ----------------------------------------------------------------------------- tests/c/alloc_count.c

ALLOC_WRAP = ["-Wl,--wrap=malloc", "-Wl,--wrap=calloc", "-Wl,--wrap=realloc", "-Wl,--wrap=free"]


def alloc_count(tmp: Path, built, problem, steps: int, flags=()) -> tuple:
    """tests/c/alloc_count.c (the --wrap'ed allocator counter) run for `steps` closed-loop steps of
    `problem`'s dynamics; checks what it must print for every backend and returns its "step k status
    x..." rows."""
    inp = tmp / "alloc.in"
    inp.write_text(f"{steps}\n" + numbers(problem.x0, problem.mu0, problem.Sigma0, problem.A, problem.B,
                                           problem.r_x, problem.r_u))
    exe = program(tmp / "alloc", "alloc_count.c", built, flags=[*ALLOC_WRAP, *flags])
    proc = run([exe, inp])
    assert proc.returncode == 0, proc.stderr
    out = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines() if not line.startswith("step ")}
    assert out["selftest"] == ["1"], "the malloc wrapper did not count: the check would be vacuous"
    assert out["solved"] == ["1"], "no successful solve in the loop"
    assert out["allocations"] == ["0", "0"], f"heap allocations (init, loop): {out['allocations']}"
    rows = parse_lines(proc.stdout, "step")
    assert len(rows) == steps, proc.stdout
    return rows


# ----------------------------------------------------------------------------- tests/c/robust.c

NULL_X, NULL_MU, NULL_SIGMA, NULL_U, NULL_WS, REINIT = 1, 2, 3, 4, 5, 6   # the case kinds of robust.c


def _estimate_case(p) -> tuple:
    """(u, y) of robust.c's P_estimate case at x0, mu0, Sigma0."""
    u = np.clip(np.full(p.nu, 0.5), p.u_min, p.u_max)
    C, D = Model(p).sensing_np(p.x0, u, p.mu0)
    return u, C @ p.mu0 + D @ np.full(p.nzeta, 0.3)


def robust_input(p, cases) -> str:
    """robust.c's input file: bounds and reference, the estimate case, then (kind, x, mu, Sigma) per case."""
    u, y = _estimate_case(p)
    text = f"{p.nzeta}\n" + numbers(p.u_min, p.u_max, p.r_x, p.r_u)
    text += numbers(p.x0, u, y, p.mu0, p.Sigma0)
    text += f"{len(cases)}\n" + "".join(f"{k} " + numbers(x, mu, S) for k, x, mu, S in cases)
    return text


def robust_rows(stdout: str, p, cases) -> list:
    """The "case i kind status u..." rows of robust.c, after its own checks passed ("robust ok") and its
    P_estimate result equals pacgen.model's step (Model.estimate)."""
    assert stdout.rstrip().endswith("robust ok"), stdout
    rows = parse_lines(stdout, "case")
    assert len(rows) == len(cases)
    est = parse_lines(stdout, "estimate")[0]
    vals = [float(v) for v in est[2:] if v not in ("mu", "Sigma")]
    u, y = _estimate_case(p)
    mu_n, S_n = Model(p).estimate(p.x0, u, y, p.mu0, p.Sigma0)
    np.testing.assert_allclose(vals[:p.ne], mu_n, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.reshape(vals[p.ne:], (p.ne, p.ne)), S_n, rtol=0, atol=1e-12)
    return rows


def robust_sanitized(tmp: Path, built, p, cases, flags=()) -> list:
    """tests/c/robust.c under AddressSanitizer + UBSan on the build's sanitized objects, for ``cases``
    ((kind, x, mu, Sigma) and the (lo, hi) range of its status): its rows, after no sanitizer report,
    robust.c's own checks and every status in its range."""
    require_sanitizers(tmp / "probe")
    objs = sanitized_objects(tmp / "asan", built)
    inp = tmp / "robust.in"
    inp.write_text(robust_input(p, [c for c, _ in cases]))
    exe = program(tmp / "robust", "robust.c", built, flags=[*SANITIZE, *flags], libs=objs)
    proc = run([exe, inp], env=SANITIZER_ENV)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    assert "runtime error" not in proc.stderr and "Sanitizer" not in proc.stderr, proc.stderr[-6000:]
    rows = robust_rows(proc.stdout, p, [c for c, _ in cases])
    for row, (case, (lo, hi)) in zip(rows, cases):
        assert lo <= int(row[3]) <= hi, (row, case)          # "case i kind status u..."
    return rows


# ----------------------------------------------------------------------------- tests/c/two_controllers.c

def controllers_together(tmp: Path, builds, problems, dxs, calls: int) -> dict:
    """tests/c/two_controllers.c with two or three controllers (tags A, B, C) in one program: their
    headers alone on the include path, their static libraries. Call j of each solves at x0 + j dx.
    Checks that each controller gives what it gives when loaded alone (status and u, to 1e-12), that
    P_init after the others ran gives its first result again, and the workspace sizes; returns
    {tag: rows "TAG j status u..."}."""
    inc = tmp / "include_together"
    inc.mkdir(exist_ok=True)
    tags, flags, libs = "ABC"[:len(builds)], [], []
    for tag, b in zip(tags, builds):
        shutil.copyfile(b.directory / f"{b.prefix}.h", inc / f"{b.prefix}.h")
        flags += prefix_flags(b.prefix, f"_{tag}")
        libs.append(b.directory / f"lib{b.prefix}.a")
    exe = compile_c(tmp / "together", [HERE / "two_controllers.c"], flags, libs, [inc])
    inp = tmp / "together.in"
    inp.write_text(f"{calls}\n" + "".join(numbers(p.x0, p.mu0, p.Sigma0, dx) for p, dx in zip(problems, dxs)))
    proc = run([exe, inp])
    assert proc.returncode == 0, proc.stderr
    sizes = proc.stdout.split("\n")[0].split()
    assert sizes[0] == "workspaces" and len(sizes) == 1 + len(builds), proc.stdout
    again = {row[1]: row[1:] for row in parse_lines(proc.stdout, "again")}   # "again TAG 0 status u..."
    out = {}
    for k, (tag, built, p, dx) in enumerate(zip(tags, builds, problems, dxs)):
        rows = parse_lines(proc.stdout, tag)
        assert len(rows) == calls
        alone = pacgen.load_controller(built.directory)
        assert int(sizes[1 + k]) == alone.workspace_size
        for j, row in enumerate(rows):
            res = alone.solve(p.x0 + j * dx, p.mu0, p.Sigma0)
            assert int(row[2]) == res.status, (tag, j, row)
            np.testing.assert_allclose([float(v) for v in row[3:3 + p.nu]], res.u, rtol=0, atol=1e-12)
        assert again[tag][2] == rows[0][2], (tag, again[tag], rows[0])
        np.testing.assert_allclose(np.array(again[tag][3:3 + p.nu], float), np.array(rows[0][3:3 + p.nu], float),
                                   rtol=0, atol=1e-12)
        out[tag] = rows
    return out


# ----------------------------------------------------------------------------- the workspace holds every mutable byte


def threads_bit_identical(tmp: Path, built, p, steps: int = 12) -> list:
    """tests/c/threads.c under ThreadSanitizer: two workspaces of one library in two threads give
    bit-identical inputs, statuses and costs to the same two runs one after the other, no data race
    is reported and no step falls back; returns the "run" rows (the two runs are different problems)."""
    require_sanitizers(tmp / "probe", TSAN)
    objs = sanitized_objects(tmp / "tsan", built, TSAN)
    exe = program(tmp / "threads", "threads.c", built, flags=TSAN, libs=objs)
    inp = tmp / "threads.in"
    def per_state(*v):   # the nx = 2 steps of the paper's examples, padded with zeros for larger nx
        return np.resize(np.r_[v, np.zeros(max(0, p.nx - len(v)))], p.nx)

    inp.write_text(f"{steps}\n" + numbers(p.x0, p.mu0, p.Sigma0, per_state(0.1, -0.05))
                   + numbers(p.x0 + per_state(0.5, 0.0), p.mu0 + 0.3, 1.5 * p.Sigma0, per_state(-0.05, 0.02)))
    proc = run([exe, inp], env={"TSAN_OPTIONS": "halt_on_error=1"})
    assert proc.returncode == 0 and "failures 0" in proc.stdout, proc.stdout[-3000:] + proc.stderr[-6000:]
    assert "ThreadSanitizer" not in proc.stderr, proc.stderr[-6000:]
    rows = parse_lines(proc.stdout, "run")
    assert len(rows) == 2 * steps and all(int(r[3]) >= 0 for r in rows), rows
    u = np.array([[float(v) for v in r[4:4 + p.nu]] for r in rows]).reshape(2, steps, p.nu)
    assert np.max(np.abs(u[0] - u[1])) > 1e-3
    return rows


def interleaved_bit_identical(load, p, usable, steps: int = 8) -> None:
    """Two workspaces (``load()`` gives a fresh controller of one library) stepped alternately give
    bit for bit what each gives alone, with statuses in ``usable``: every mutable byte is in the
    workspace. The two runs start from different states and estimates (different problems)."""
    starts = [(p.x0, p.mu0, p.Sigma0), (p.x0 + 0.5, p.mu0 + 0.3, 1.5 * p.Sigma0)]
    alone = []
    for start in starts:
        c = load()
        alone.append([c.solve(start[0] + 0.01 * k, start[1], start[2]) for k in range(steps)])
    pair = (load(), load())
    together = [[], []]
    for k in range(steps):
        for i, c in enumerate(pair):
            together[i].append(c.solve(starts[i][0] + 0.01 * k, starts[i][1], starts[i][2]))
    for i in range(2):
        for r1, r2 in zip(alone[i], together[i]):
            assert r1.status == r2.status and r1.status in usable
            assert np.array_equal(r1.u, r2.u) and r1.iterations == r2.iterations
            assert r1.cost == r2.cost or (np.isnan(r1.cost) and np.isnan(r2.cost))
    assert np.max(np.abs(alone[0][-1].u - alone[1][-1].u)) > 1e-3
