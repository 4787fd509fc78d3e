"""Does a build depend on how this CPU rounds? Rebuild with other rounding and compare.

    python benchmarks/rounding_check.py [--examples paper_input paper_state paper_kalman]
                                        [--kernels SandyBridge Nehalem] [--steps 20]

For every example, the nlp controller is built three ways besides the plain build:

- under each of OpenBLAS's other CPU kernels (``OPENBLAS_CORETYPE``, in a subprocess of
  ``pacgen build``): the LAPACK/BLAS calls of the design then round as on another CPU; x86-64
  only (elsewhere these builds are skipped, and the reason is printed);
- in this process with the result of every LAPACK-backed call of the design (Riccati, Lyapunov,
  null spaces, eigenvalues, LPs: ``PERTURBED_CALLS``) moved by one ulp up or down (seeded): a
  stand-in for any other CPU. (Moving the problem's own data instead would change the problem:
  A = I + 1 ulp is no longer an integrator, and the reference set loses a dimension.)

Each build must agree with the plain one in the sense of the golden test of generated/ (same
text; numbers within ``pgbuild.NUMBER_RTOL``, tests/c/pgbuild.py), paper_input's also with the
committed generated/paper_input_nlp/, and its controller must give the same inputs as the plain
one within 1e-9 at the states, estimates and covariances of the plain controller's closed loop.
Exits 1 when any check fails. tests/test_rounding.py runs it on paper_input with one kernel.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import os
import platform
import subprocess
import sys
import tempfile
import weakref
from collections import OrderedDict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests" / "c"))
import pgbuild  # noqa: E402

import pacgen  # noqa: E402
from pacgen import backends  # noqa: E402
from pacgen.analysis.simulate import simulate  # noqa: E402
from pacgen.design import synthesis  # noqa: E402
from pacgen.problem import spec  # noqa: E402

INPUT_TOL = 1e-9
KERNELS = ("SandyBridge", "Nehalem")   # OpenBLAS kernels any x86-64 with AVX / SSE4.2 runs
EXAMPLES = ("paper_input", "paper_state", "paper_kalman")
GENERATED = REPO / "generated"


# the LAPACK-backed calls of the design stage and of the model it uses, where each is looked up
PERTURBED_CALLS = (("scipy.linalg", "solve_discrete_are"), ("scipy.linalg", "solve_discrete_lyapunov"),
                   ("scipy.linalg", "null_space"), ("numpy.linalg", "solve"), ("numpy.linalg", "eigh"),
                   ("numpy.linalg", "eigvals"), ("pacgen.design.sets", "linprog"),
                   ("pacgen.design.synthesis", "linprog"), ("pacgen.design.synthesis", "minimize"))


def _ulp(value, rng):
    """``value`` with every nonzero float moved one ulp up or down (tuples and LP results inside)."""
    if isinstance(value, tuple):
        return type(value)(_ulp(v, rng) for v in value) if not hasattr(value, "_fields") else \
            type(value)(*(_ulp(v, rng) for v in value))
    if isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.size:
        moved = np.where(rng.random(value.shape) < 0.5, np.nextafter(value, np.inf), np.nextafter(value, -np.inf))
        return np.where((value != 0) & np.isfinite(value), moved, value)
    if isinstance(value, float) and value != 0 and np.isfinite(value):
        return float(np.nextafter(value, np.inf if rng.random() < 0.5 else -np.inf))
    if hasattr(value, "x") and hasattr(value, "fun"):           # scipy's OptimizeResult
        value.x, value.fun = _ulp(np.asarray(value.x, float), rng), _ulp(float(value.fun), rng)
    return value


@contextlib.contextmanager
def ulp_kernels(seed: int = 0):
    """Every call of PERTURBED_CALLS returns its result moved one ulp (seeded), and the design
    caches start empty: as if another CPU's kernels had rounded each result the other way.

    Zeros stay zeros: a structural nonzero would change the CasADi graph, which is not rounding."""
    rng = np.random.default_rng(seed)
    saved = []
    for module, name in PERTURBED_CALLS:
        mod = importlib.import_module(module)
        original = getattr(mod, name)
        saved.append((mod, name, original))
        setattr(mod, name, functools.wraps(original)(lambda *a, _f=original, **k: _ulp(_f(*a, **k), rng)))
    caches = synthesis._CACHE, synthesis._CONTENT_CACHE
    synthesis._CACHE, synthesis._CONTENT_CACHE = weakref.WeakKeyDictionary(), OrderedDict()
    try:
        yield
    finally:
        for mod, name, original in saved:
            setattr(mod, name, original)
        synthesis._CACHE, synthesis._CONTENT_CACHE = caches


def ulp_build(name: str, out: Path) -> Path:
    with ulp_kernels():
        return backends.build(spec.load(name), "nlp", out).directory


def kernel_available() -> bool:
    return platform.machine() in ("x86_64", "AMD64")


def kernel_build(name: str, kernel: str, out: Path) -> Path:
    """``pacgen build NAME --no-validate`` with OpenBLAS's kernel ``kernel``, in a subprocess."""
    env = {**os.environ, "OPENBLAS_CORETYPE": kernel}
    cmd = [sys.executable, "-m", "pacgen", "build", name, "--no-validate", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} (OPENBLAS_CORETYPE={kernel}) failed:\n{proc.stderr[-2000:]}")
    return out / f"{name}_nlp"


def closed_loop_inputs(problem, directory: Path, visits=None, steps: int = 20):
    """(visits, inputs): the controller of ``directory`` along its own closed loop (visits None) or
    at the given (x, mu, Sigma) visits, in order (so that its warm starts follow the same path)."""
    ctrl = pacgen.load_controller(directory)
    if visits is None:
        tr = simulate(problem, ctrl, steps=steps, seed=0)
        visits = [(tr.x[k], tr.mu[k], tr.Sigma[k]) for k in range(steps)]
        return visits, tr.u
    ctrl.reset()
    return visits, np.array([ctrl.solve(x, mu, S).u for x, mu, S in visits])


def check(name: str, work: Path, kernels=KERNELS, steps: int = 20, base: Path | None = None) -> list:
    """Rows (example, variant, file differences, max |du|, passed) of one example: the differences
    are {} for byte-identical files, None for files equal within the golden test's tolerance, else
    pgbuild.source_differences; ``base`` is a plain build's directory when the caller has one."""
    problem = spec.load(name)
    if base is None:
        base = backends.build(problem, "nlp", work / "plain").directory
    # compared without the certificate's verdict, which the CLI writes after a build and Python does not
    plain = pgbuild.without_certificate(pgbuild.source_files(base))
    visits, u0 = closed_loop_inputs(problem, base, steps=steps)
    variants = [(f"OPENBLAS_CORETYPE={k}", lambda k=k: kernel_build(name, k, work / f"kernel_{k}"))
                for k in (kernels if kernel_available() else ())]
    variants.append(("1-ulp kernel results", lambda: ulp_build(name, work / "ulp")))
    rows = []
    committed = GENERATED / f"{name}_nlp"
    if committed.is_dir():
        files = pgbuild.without_certificate(pgbuild.source_files(committed))
        differ = pgbuild.source_differences(files, plain) or ({} if files == plain else None)
        rows.append((name, "committed generated/", differ, 0.0, not differ))
    for label, make in variants:
        directory = make()
        files = pgbuild.without_certificate(pgbuild.source_files(directory))
        differ = pgbuild.source_differences(plain, files) or ({} if files == plain else None)
        _, u = closed_loop_inputs(problem, directory, visits)
        du = float(np.max(np.abs(u - u0)))
        rows.append((name, label, differ, du, not differ and du <= INPUT_TOL))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", nargs="+", default=list(EXAMPLES))
    ap.add_argument("--kernels", nargs="*", default=list(KERNELS))
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args(argv)
    if not kernel_available():
        print(f"OpenBLAS kernel builds skipped: {platform.machine()} is not x86-64")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.examples:
            for ex, label, differ, du, passed in check(name, Path(tmp) / name, args.kernels, args.steps):
                ok &= passed
                same = "identical" if differ == {} else "equal within tolerance" if differ is None else differ
                print(f"{ex:14s} {label:29s} files {same}  "
                      f"max |du| {du:.1e}  {'PASS' if passed else 'FAIL'}")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
