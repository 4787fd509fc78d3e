"""The C code of the stage functions (pacgen.backends.structured.stage_code), called N times from C
(tests/c/stage_driver.c) with caller-owned work buffers: the same values as the CasADi functions
in Python, no heap allocation, bit-identical results from two threads at once, and no mutable
static storage in the generated file."""

from __future__ import annotations

import numpy as np
import pgbuild
import pytest

from pacgen import design, family, load_problem
from pacgen.backends import common
from pacgen.backends.structured import stage_code
from pacgen.model import vech_np
from pacgen.stages import Stages


def stage_point(st: Stages, rng):
    """A trajectory (S, U, P) of the stage variables and data: the spec's x0, Sigma_0, estimate and
    reference, inputs of the terminal controller (13) plus noise, the covariances of their rollout
    (positive definite, so every function is finite) and perturbed states on top."""
    p, N = st.problem, st.problem.horizon
    m = st.model
    P = st.data_trajectory(p.mu0, p.r_x, p.r_u, vech_np(m.sigma_ref(p.r_x, p.r_u, p.mu0)))
    S = [st.first_state(p.x0, vech_np(p.Sigma0))]
    U = []
    for k in range(N):
        x = S[-1][:p.nx]
        U.append(np.clip(st.terminal.control(x, p.r_x, p.r_u), p.u_min, p.u_max) + 0.2 * rng.standard_normal(p.nu))
        S.append(np.asarray(st.path.dyn(S[-1], U[-1], P[k])).ravel())
    S = np.array(S)
    S[1:, :p.nx] += 0.1 * rng.standard_normal((N, p.nx))
    return S, np.array(U), P


def python_values(st: Stages, S, U, P, lam_f, PI, NUK, NUN) -> np.ndarray:
    """The outputs stage_driver.c prints, in its order, from the CasADi functions in Python."""
    N, out = st.problem.horizon, []

    def add(f, *args):
        res = f(*args)
        for r in (res if isinstance(res, tuple) else (res,)):
            out.append(np.array(r).ravel(order="F"))

    for k in range(N):
        args = (S[k], U[k], P[k])
        add(st.path.dyn_jac, *args)
        add(st.path.cost_grad, *args)
        add(st.path.con_jac, *args)
        add(st.path.hess_exact, *args, lam_f, PI[k], NUK[k])
        add(st.hess_cvx_first if k == 0 else st.path.hess_cvx, *args, lam_f, PI[k], NUK[k])
    term = st.terminal_stage
    add(term.cost_grad, S[N], P[N])
    add(term.con_jac, S[N], P[N])
    add(term.hess_exact, S[N], P[N], lam_f, NUN)
    add(term.hess_cvx, S[N], P[N], lam_f, NUN)
    s = S[0]
    for k in range(N):
        s = np.asarray(st.path.dyn(s, U[k], P[k])).ravel()
        out.append(s)
    for k in range(N):
        out.append(np.asarray(st.mean_step(P[k][:st.problem.ne])).ravel())
    return np.concatenate(out)


CASES = [pytest.param("paper_input", id="paper_input"), pytest.param("paper_kalman", id="paper_kalman"),
         pytest.param(("small", 7), id="rand_small_7")]   # causal, Sigma^y != 0, Hx and Hu rows


@pytest.mark.parametrize("which", CASES)
def test_stage_functions_from_c(which, tmp_path):
    problem = load_problem(which) if isinstance(which, str) else family.load(which[1], which[0])
    st = Stages(problem, design.terminal(problem))
    prefix = "pk"
    files = stage_code.generate(st, tmp_path, prefix)
    assert files == [f"{prefix}_stages.c", f"{prefix}_stages.h"]
    assert stage_code.mutable_statics((tmp_path / files[0]).read_text()) == []
    rng = np.random.default_rng(4)
    N = problem.horizon
    S, U, P = stage_point(st, rng)
    lam_f = 1.0
    PI, NUK, NUN = 10 * rng.standard_normal((N, st.nxs)), 10 * rng.standard_normal((N, st.nc)), \
        10 * rng.standard_normal(st.nc_N)
    want = python_values(st, S, U, P, lam_f, PI, NUK, NUN)
    assert np.all(np.isfinite(want))
    obj = tmp_path / "stages.o"
    proc = pgbuild.run(["gcc", "-std=c99", "-O1", *common.GEN_SILENCE, "-c", tmp_path / files[0], "-o", obj])
    assert proc.returncode == 0, proc.stderr
    exe = pgbuild.compile_c(tmp_path / "driver", [pgbuild.HERE / "stage_driver.c", obj],
                            [f"-DPREFIX={prefix}", f'-DHEADER="{files[1]}"', f"-DN_MAX={N}",
                             f"-DOUT_MAX={want.size}", "-pthread", *pgbuild.ALLOC_WRAP], ["-pthread"], [tmp_path])
    data = tmp_path / "in.txt"
    data.write_text(f"{N}\n" + pgbuild.numbers(S, U, P, lam_f, PI, NUK, NUN))
    proc = pgbuild.run([exe, data])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()}
    assert "FAIL" not in proc.stdout, proc.stdout
    assert lines["work_ok"] == ["1"] and lines["allocations"] == ["0"] and lines["reentrant"] == ["1"], \
        {k: v for k, v in lines.items() if k != "values"}
    got = np.array([float(v) for v in lines["values"]])
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


def test_mutable_static_is_found():
    """The reentrancy check of the generated text sees a static buffer (and not const tables)."""
    text = ("static const casadi_real casadi_c0[2] = {1., 2.};\nstatic casadi_real buffer[4];\n"
            "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {\n"
            "  static int calls = 0;\n")
    assert stage_code.mutable_statics(text) == ["static casadi_real buffer[4];", "static int calls = 0;"]


def test_float_build_has_no_double_arithmetic(tmp_path):
    """With casadi_real float (pacgen build --float) the file computes in float only: no math call
    or literal promotes to double (gcc -Wdouble-promotion as an error)."""
    problem = load_problem("paper_kalman")
    files = stage_code.generate(Stages(problem, design.terminal(problem)), tmp_path, "pk", real="float")
    proc = pgbuild.run(["gcc", "-std=c99", "-fsyntax-only", *common.GEN_SILENCE, "-Wdouble-promotion",
                        "-Werror=double-promotion", tmp_path / files[0]])
    assert proc.returncode == 0, proc.stderr
    assert "#define casadi_real float" in (tmp_path / files[0]).read_text()
