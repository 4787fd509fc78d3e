"""What every backend's code generation shares: C formatting and templates, the problem data of
the glue, Sigma^r (22) for C, the build files and the compiler call.

Output is deterministic: no timestamps, floats ``%.17g``. The shared C core ``pacgen_rt.h`` is
copied unchanged from this package's ``c_runtime`` folder next to the generated sources.
"""

from __future__ import annotations

import dataclasses
import json
import string
import subprocess
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from pacgen.controllers import fallback
from pacgen.controllers import status as st
from pacgen.design import Terminal
from pacgen.errors import SolverError, SpecError
from pacgen.model import Model
from pacgen.problem.scenario import Noise, sqrt_psd
from pacgen.problem.spec import NAME_RE, Problem
from pacgen.version import __version__

RUNTIME_DIR = Path(__file__).resolve().parent / "c_runtime"

# CasADi's generated C warns under -Wextra about these; silenced for that file only (documented in Makefile).
GEN_SILENCE = ["-Wno-unused-parameter", "-Wno-unused-variable", "-Wno-unused-but-set-variable",
               "-Wno-unused-function", "-Wno-sign-compare", "-Wno-maybe-uninitialized"]

RICCATI_ITERATIONS = 400


def fmt(values) -> str:
    """C initializer text for an array: %.17g, infinities as INFINITY (math.h)."""
    out = []
    for v in np.asarray(values, float).ravel():
        out.append("INFINITY" if v == np.inf else "-INFINITY" if v == -np.inf else "%.17g" % v)
    return ", ".join(out) if out else "0"


def render(template: str, **values) -> str:
    text = resources.files("pacgen.backends.templates").joinpath(template).read_text()
    return string.Template(text).substitute(values)


def glue_source(template: str, values: dict) -> str:
    """A backend's glue followed by the API functions every backend shares (api_common.c)."""
    return render(template, **values) + "\n" + render("api_common.c", **values)


def runtime_header() -> Path:
    path = RUNTIME_DIR / "pacgen_rt.h"
    if not path.is_file():
        raise SolverError(f"the C runtime {path} is missing: the pacgen installation is incomplete")
    return path


def sigma_ref_function(model: Model, name: str) -> ca.Function:
    """(r_x, r_u, mu) -> Sigma^r of (22), for C: Luenberger by the Kronecker linear solve of the
    Lyapunov equation, Kalman by RICCATI_ITERATIONS filter Riccati steps (checked against scipy)."""
    p = model.problem
    Qe = ca.DM(p.Be @ p.Sigma_psi @ p.Be.T)
    if p.gain == "luenberger":
        r_x, r_u, mu = ca.SX.sym("r_x", p.nx), ca.SX.sym("r_u", p.nu), ca.SX.sym("mu", p.ne)
        C, D = model.sensing(r_x, r_u, mu)
        L = ca.DM(p.L)
        Lam = ca.DM(p.Ae) + L @ C
        rhs = ca.vec(Qe + L @ D @ ca.DM(p.Sigma_zeta) @ D.T @ L.T)
        Sig = ca.reshape(ca.solve(ca.DM.eye(p.ne ** 2) - ca.kron(Lam, Lam), rhs), p.ne, p.ne)
    else:
        S, Cs = ca.SX.sym("S", p.ne, p.ne), ca.SX.sym("C", p.nye, p.ne)
        Rs = ca.SX.sym("R", p.nye, p.nye)
        Ae = ca.DM(p.Ae)
        gain = Ae @ S @ Cs.T @ ca.inv(Cs @ S @ Cs.T + Rs)
        step = ca.Function(f"{name}_step", [S, Cs, Rs], [Ae @ S @ Ae.T + Qe - gain @ Cs @ S @ Ae.T])
        r_x, r_u, mu = ca.MX.sym("r_x", p.nx), ca.MX.sym("r_u", p.nu), ca.MX.sym("mu", p.ne)
        C, D = model.sensing(r_x, r_u, mu)
        Rz = D @ ca.DM(p.Sigma_zeta) @ D.T
        Sig = ca.MX(ca.DM.eye(p.ne) * (1.0 + float(np.trace(p.Be @ p.Sigma_psi @ p.Be.T))))
        for _ in range(RICCATI_ITERATIONS):  # a chain of calls: compact generated code
            Sig = step(Sig, C, Rz)
    Sig = 0.5 * (Sig + Sig.T)
    return ca.Function(name, [r_x, r_u, mu], [Sig], ["r_x", "r_u", "mu"], ["Sigma_r"])


def fallback_source(stage1: ca.Function, prefix: str, call_stage1: str, lost_plan: str = "") -> str:
    """The glue's fallback and its projection (templates/fallback.c, pacgen.fallback); ``lost_plan``:
    statements run when the plan is too old to shift."""
    return render("fallback.c", P=prefix, m1=stage1.size1_out(0), project_sweeps=fallback.SWEEPS,
                  project_step_tol="%.17g" % fallback.STEP_TOL, call_stage1=call_stage1, lost_plan=lost_plan)


@dataclasses.dataclass
class BuildResult:
    directory: Path
    prefix: str
    files: list
    compile_time_s: float
    library_bytes: int
    workspace_bytes: int


def default_prefix(problem: Problem, backend: str) -> str:
    return f"{problem.name}_{backend}"


def check_prefix(prefix: str) -> str:
    if not NAME_RE.match(prefix):
        raise SpecError("--name", f"{prefix!r} is not a C identifier prefix: use [a-z][a-z0-9_]*")
    return prefix


def problem_json(problem: Problem, terminal: Terminal, backend: str, extra: dict) -> str:
    data = {"pacgen_version": __version__, "backend": backend, "problem": problem.to_dict(),
            "design": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in dataclasses.asdict(terminal).items()}, **extra}
    return json.dumps(data, indent=1, sort_keys=True, default=float) + "\n"


def status_cases() -> str:
    codes = [0, 1, 2] + [c for c in range(-1, -6, -1)] + [c + st.TERMINAL_OFFSET for c in range(-1, -6, -1)]
    return "\n".join(f'    case {c}: return "{st.message(c)}";' for c in codes)


def common_values(problem: Problem, prefix: str, backend: str) -> dict:
    p = problem
    return dict(prefix=prefix, P=prefix, name=p.name, version=__version__, backend=backend,
                nx=p.nx, nu=p.nu, ne=p.ne, nye=p.nye, N=p.horizon, nc=p.nc, nzeta=p.nzeta, npsi=p.npsi)


def io_sizes(funcs: dict) -> str:
    """C arrays IO_<name> = {n_in, n_out, nonzeros of each input, of each output} per function."""
    lines = []
    for key, f in funcs.items():
        nz = [f.n_in(), f.n_out()] + [f.nnz_in(i) for i in range(f.n_in())] + \
            [f.nnz_out(i) for i in range(f.n_out())]
        lines.append(f"static const int IO_{key}[] = {{{', '.join(map(str, nz))}}};")
    return "\n".join(lines)


def conversion_buffer(funcs: dict) -> int:
    """Scratch size for ``call``: the largest total of a function's input and output nonzeros."""
    return max(sum(f.nnz_in(i) for i in range(f.n_in())) + sum(f.nnz_out(i) for i in range(f.n_out()))
               for f in funcs.values())


def main_values(problem: Problem) -> dict:
    p = problem
    xe0 = Noise.draw(p, 1, p.seed).xe0
    return dict(A=fmt(p.A), B=fmt(p.B), Ae=fmt(p.Ae), Be=fmt(p.Be), mu_psi=fmt(p.mu_psi),
                sqrt_Sigma_psi=fmt(sqrt_psd(p.Sigma_psi)), mu_zeta=fmt(p.mu_zeta),
                sqrt_Sigma_zeta=fmt(sqrt_psd(p.Sigma_zeta)), x0=fmt(p.x0), mu0=fmt(p.mu0),
                Sigma0=fmt(p.Sigma0), xe0=fmt(xe0), steps=p.steps)


def check_sigma_ref(model: Model, f: ca.Function) -> None:
    """The C-side Sigma^r must equal the scipy solution (Luenberger solve, Kalman iterations)."""
    p = model.problem
    mu = p.mu0
    ref = model.sigma_ref(p.r_x, p.r_u, mu)
    got = np.asarray(f(p.r_x, p.r_u, mu))
    if not np.allclose(got, ref, rtol=1e-9, atol=1e-12):
        raise SolverError(f"Sigma^r for C differs from scipy's by {np.max(np.abs(got - ref)):.3g}; "
                          "the Riccati iteration did not converge")


def compile_dir(out_dir: Path, prefix: str) -> float:
    """Run the generated Makefile; raise with the compiler's stderr on failure. Returns seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run(["make", "-s", "-C", str(out_dir), "-j2", "all"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SolverError(f"compiling {out_dir} failed:\n{proc.stderr.strip()}")
    return time.perf_counter() - t0
