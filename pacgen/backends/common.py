"""What every backend's code generation shares: C formatting and templates, the problem data of
the glue, the build files and the compiler call.

Output is deterministic: no timestamps, floats ``%.17g``. The shared C core ``pacgen_rt.h`` is
copied unchanged from this package's ``c_runtime`` folder next to the generated sources.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import string
import subprocess
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from pacgen.backends import precision
from pacgen.controllers import fallback
from pacgen.controllers import status as st
from pacgen.design import Terminal
from pacgen.errors import SolverError
from pacgen.ocp import OCP
from pacgen.problem import identity
from pacgen.problem.scenario import Noise, sqrt_psd
from pacgen.problem.spec import Problem
from pacgen.version import __version__

RUNTIME_DIR = Path(__file__).resolve().parent / "c_runtime"

# CasADi's generated C warns under -Wextra about these; silenced for that file only (documented in Makefile).
GEN_SILENCE = ["-Wno-unused-parameter", "-Wno-unused-variable", "-Wno-unused-but-set-variable",
               "-Wno-unused-function", "-Wno-sign-compare", "-Wno-maybe-uninitialized"]

def casadi_source(funcs, out_dir: Path, name: str, real: str = "double", header: bool = False) -> None:
    """CasADi's C code of ``funcs`` (an iterable of Functions) as ``out_dir/<name>.c`` (and
    ``<name>.h`` with ``header``), with the precision's ``casadi_real`` and ``casadi_int``."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": header, "casadi_real": real,
                                         "casadi_int": precision.CASADI_INT})
    for f in funcs:
        gen.add(f)
    gen.generate(str(out_dir) + "/")


def fmt(values) -> str:
    """C initializer text for an array: %.17g, infinities as INFINITY (math.h)."""
    out = []
    for v in np.asarray(values, float).ravel():
        out.append("INFINITY" if v == np.inf else "-INFINITY" if v == -np.inf else "%.17g" % v)
    return ", ".join(out) if out else "0"


def plant_values(problem: Problem) -> dict:
    """The plant (11a) and the environment (19a) as C initializers: A, B, Ae, Be (every template
    that steps or predicts the true system reads them from here)."""
    p = problem
    return dict(A=fmt(p.A), B=fmt(p.B), Ae=fmt(p.Ae), Be=fmt(p.Be))


def render(template: str, **values) -> str:
    text = resources.files("pacgen.backends.templates").joinpath(template).read_text()
    return string.Template(text).substitute(values)


def glue_source(template: str | tuple, values: dict) -> str:
    """A backend's glue ``<prefix>.c``: the part every backend shares (glue_core.c, with the
    fallback of fallback.c), the backend's part ``template`` (one template, or several in order),
    which defines the hooks glue_core.c declares, and the API functions every backend shares
    (api_common.c)."""
    parts = (template,) if isinstance(template, str) else tuple(template)
    return "\n".join(render(name, **values) for name in ("glue_core.c", *parts, "api_common.c"))


def _runtime_file(name: str) -> Path:
    path = RUNTIME_DIR / name
    if not path.is_file():
        raise SolverError(f"the C runtime {path} is missing: the pacgen installation is incomplete")
    return path


def runtime_header() -> Path:
    return _runtime_file("pacgen_rt.h")


def qp_header() -> Path:
    """The stage QP core ``pacgen_qp.h`` (docs/qp_core.md), copied next to a controller that uses it."""
    return _runtime_file("pacgen_qp.h")


def fallback_source(stage1: ca.Function, prefix: str) -> str:
    """The glue's fallback and its projection (templates/fallback.c, pacgen.controllers.fallback)."""
    return render("fallback.c", prefix=prefix, m1=stage1.size1_out(0), project_sweeps=fallback.SWEEPS,
                  project_step_tol="%.17g" % fallback.STEP_TOL)


@dataclasses.dataclass(frozen=True)
class FallbackRules:
    """What the fallback of a backend's glue does where the backends differ.

    keep_expired_plan: a plan too old to shift (N fallbacks in a row) stays for the next solve's
        guess (else it is dropped, and the next solve starts from the terminal controller's rollout).
    """

    keep_expired_plan: bool


def glue_values(problem: Problem, terminal: Terminal, ocp: OCP, prefix: str, funcs: dict, rules: FallbackRules) -> dict:
    """The values of the templates every backend's glue shares (glue_core.c, fallback.c, api_common.c).

    Parameters
    ----------
    problem, terminal, ocp, prefix
        The problem, its terminal ingredients, the OCP (8) of the build and the C prefix.
    funcs : dict
        The CasADi functions of the build by C name; they include "sigma_ref", "guess", "stage1"
        and "sensing".
    rules : FallbackRules
        Where the backend's fallback differs from the others'.
    """
    p, sens = problem, funcs["sensing"]
    return dict(ns=ocp.ns, nw=ocp.nw, ng=int(ocp.g_sym.shape[0]), np=ocp.np_, nt=ocp.n_terminal, stage=ocp.stage,
                K_f=fmt(terminal.K_f), F_f=fmt(terminal.F_f), **plant_values(p),
                u_min=fmt(p.u_min), u_max=fmt(p.u_max), r_x=fmt(p.r_x), r_u=fmt(p.r_u),
                r_min=fmt(np.concatenate([p.r_x_min, p.r_u_min])), r_max=fmt(np.concatenate([p.r_x_max, p.r_u_max])),
                sigma_r_uses_mu=int(ocp.model.sensing_uses_xe), keep_expired_plan=int(rules.keep_expired_plan),
                fallback=fallback_source(funcs["stage1"], prefix), status_cases=status_cases(),
                sensing_sz_arg=max(1, sens.sz_arg()), sensing_sz_res=max(1, sens.sz_res()),
                sensing_sz_iw=max(1, sens.sz_iw()), sensing_sz_w=max(1, sens.sz_w()))


def problem_json(problem: Problem, terminal: Terminal, backend: str, variant: str, extra: dict) -> str:
    """The build's ``problem.json``: the problem, the design, the backend and its variant (the solver
    stack, ``Backend.variant``), the problem's digest (``pacgen.problem.identity``, also in the library) and
    the backend's own facts (``extra``)."""
    data = {"pacgen_version": __version__, "backend": backend, "variant": variant, "problem": problem.to_dict(),
            "digest": identity.digest(problem), "label": f"{backend} ({variant})",
            "design": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                       for k, v in dataclasses.asdict(terminal).items()}, **extra}
    return json.dumps(data, indent=1, sort_keys=True, default=float) + "\n"


def status_cases() -> str:
    codes = [0, 1, 2] + [c for c in range(-1, -7, -1)] + [c + st.TERMINAL_OFFSET for c in range(-1, -6, -1)]
    return "\n".join(f'    case {c}: return "{st.message(c)}";' for c in codes)


def detail_cases() -> str:
    """The cases of ``P_detail_message``: the texts of pacgen.controllers.status.DETAILS."""
    return "\n".join(f'    case {c}: return "{st.detail_message(c)}";' for c in sorted(st.DETAILS))


def detail_defines(prefix: str) -> str:
    """The header's ``P_DETAIL_*`` macros, one per entry of pacgen.controllers.status.DETAILS."""
    width = max(len(name) for name, _ in st.DETAILS.values())
    return "\n".join(f"#define {prefix}_DETAIL_{name.ljust(width)} {c}" for c, (name, _) in sorted(st.DETAILS.items()))



def common_values(problem: Problem, prefix: str, backend: str, variant: str, real: str = "double") -> dict:
    """The values of the header and the glue every backend shares; ``digest`` and ``label`` are the
    build's identity (``<prefix>_problem_digest()``, ``<prefix>_variant()``), as in problem.json."""
    p = problem
    values = dict(precision.template_values(real), prefix=prefix, name=p.name, version=__version__, backend=backend,
                  digest=identity.digest(p), label=f"{backend} ({variant})",
                  nx=p.nx, nu=p.nu, ne=p.ne, nye=p.nye, N=p.horizon, nc=p.nc, nzeta=p.nzeta, npsi=p.npsi,
                  detail_defines=detail_defines(prefix), detail_cases=detail_cases(),
                  coordinates=coordinates_comment(p))
    values["sim_api"] = render("sim_api.h", **values) if has_simulator(real) else ""
    return values


def coordinates_comment(p: Problem) -> str:
    """The header's comment lines naming every array entry (names and units of the spec) and the
    sampling time; the spec's strings cannot close a C comment (``spec.LABELS``)."""
    lines = [f" * Sampling time dt = {p.dt:g} s: a solve slower than dt misses its deadline." if p.dt is not None
             else " * Sampling time: not given in the spec (dt)."]
    for what, kind, stem, n in (("States x", "state", "x", p.nx), ("Inputs u", "input", "u", p.nu),
                                ("Environment xe (mu_e, Sigma_e)", "env", "xe", p.ne)):
        lines.append(f" * {what}:")
        lines += [f" *   {stem}[{i}]  {p.label(kind, i)}" for i in range(n)]
    return "\n".join(lines)


def has_simulator(real: str) -> bool:
    """Whether a build carries the batch simulator ``<prefix>_sim.c``: a host analysis tool (Monte
    Carlo in C, bit-identical to the Python loop in double), so double builds only; a ``--float``
    build's Monte Carlo runs the step-by-step loop."""
    return real == "double"


def loop_defines(problem: Problem, prefix: str) -> str:
    """The short dimension names of the example closed-loop programs (main.c, target_loop.c)."""
    p = problem
    return "\n".join([f"#define NX {prefix}_NX", f"#define NU {prefix}_NU", f"#define NE {prefix}_NE",
                      f"#define NY {prefix}_NYE", f"#define NZETA {p.nzeta}", f"#define NPSI {p.npsi}"])


def main_values(problem: Problem, prefix: str) -> dict:
    p = problem
    xe0 = Noise.draw(p, 1, p.seed).xe0
    return dict(loop_defines=loop_defines(p, prefix), **plant_values(p), mu_psi=fmt(p.mu_psi),
                sqrt_Sigma_psi=fmt(sqrt_psd(p.Sigma_psi)), mu_zeta=fmt(p.mu_zeta),
                sqrt_Sigma_zeta=fmt(sqrt_psd(p.Sigma_zeta)), x0=fmt(p.x0), mu0=fmt(p.mu0),
                Sigma0=fmt(p.Sigma0), xe0=fmt(xe0), steps=p.steps)


def sim_source(problem: Problem, prefix: str, values: dict) -> tuple:
    """The batch closed-loop simulator ``<prefix>_sim.c`` (templates/sim.c): its file name and text.

    It is one more of the controller's own sources (compiled with -Werror into the same library)
    and uses only the public API of ``<prefix>.h``.
    """
    p = problem
    text = render("sim.c", **values, **plant_values(p),
                  be_size=max(1, p.ne * p.npsi), h_s=fmt(p.h_s), h_e=fmt(p.h_e), h_b=fmt(p.h_b),
                  Q=fmt(p.Q), R=fmt(p.R), S="%.17g" % float(p.S))
    return f"{prefix}_sim.c", text


def compile_dir(out_dir: Path, prefix: str, timeout: float | None = None, make_args: tuple = ("all",)) -> float:
    """Run the generated Makefile (goals and variables ``make_args``); returns the seconds it took.

    Raises
    ------
    SolverError
        With the compiler's stderr when it fails, or when it runs longer than ``timeout`` seconds
        (the whole process group is then stopped, compilers included).
    """
    t0 = time.perf_counter()
    proc = subprocess.Popen(["make", "-s", "-C", str(out_dir), "-j2", *make_args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise SolverError(f"compiling {out_dir} took longer than {timeout:g} s (stopped)") from None
    if proc.returncode != 0:
        raise SolverError(f"compiling {out_dir} failed:\n{err.strip()}")
    return time.perf_counter() - t0


def plant_functions(ocp: OCP, prefix: str, rollout: bool = True) -> dict:
    """The CasADi functions of the glue an rti controller calls, by their glue_values names: the
    whole-horizon rollout of (8b)-(8d) (guess, unless ``rollout`` is False: the controller then rolls
    out with its stage functions), the estimator (20), Sigma^r of (22), the sensing model (19b) and
    the first-stage rows of the fallback."""
    p, model = ocp.problem, ocp.model
    useq = ca.SX.sym("useq", p.horizon * p.nu)
    x, u, y = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu), ca.SX.sym("y", p.nye)
    mu, Sigma, xe = ca.SX.sym("mu", p.ne), ca.SX.sym("Sigma", p.ne, p.ne), ca.SX.sym("xe", p.ne)
    guess = {"guess": ca.Function(f"{prefix}_cs_guess", [useq, ocp.p_sym], [ocp.rollout_expr(useq, ocp.p_sym)])}
    return {**(guess if rollout else {}),
            "estimator": ca.Function(f"{prefix}_cs_estimator", [x, u, y, mu, Sigma],
                                     model.estimator(x, u, y, mu, Sigma)),
            "sigma_ref": model.sigma_ref_function(f"{prefix}_cs_sigma_ref"),
            "sensing": ca.Function(f"{prefix}_cs_sensing", [x, u, xe], model.sensing(x, u, xe)),
            "stage1": fallback.first_stage_function(ocp, f"{prefix}_cs_stage1")}


def casadi_file(funcs: dict, out_dir: Path, prefix: str, real: str) -> str:
    """``<prefix>_casadi.c`` with ``funcs`` in the build's precision; returns its name without ``.c``."""
    cg_name = f"{prefix}_casadi"
    casadi_source(funcs.values(), out_dir, cg_name, real)
    if real == "float":
        cs_path = out_dir / f"{cg_name}.c"
        cs_path.write_text(precision.float_math(cs_path.read_text()))
    return cg_name
