"""`pacgen build --float`: both backends computing in single precision, the API included;
`validate` and `bench` take the same --float, and an exact controller at its iteration limit
where IPOPT converged fails validation in double and float alike."""

import dataclasses
import json
import re

import pytest

import pacgen
from pacgen import backends, cli
from pacgen.analysis import validate
from pacgen.backends import precision
from pacgen.controllers import cffi_loader
from pacgen.controllers import status as st


@pytest.fixture(scope="module")
def float_build(paper_input, tmp_path_factory):
    return paper_input, backends.build(paper_input, "nlp", tmp_path_factory.mktemp("float"), precision="float")


def test_float_changes_the_generated_code(float_build, built_input):
    _, built = float_build
    assert built.prefix == built_input.prefix
    f_src = (built.directory / f"{built.prefix}_casadi.c").read_text()
    d_src = (built_input.directory / f"{built.prefix}_casadi.c").read_text()
    assert "#define casadi_real float" in f_src and "#define casadi_real double" in d_src
    header = (built.directory / f"{built.prefix}.h").read_text()
    assert f"typedef float {built.prefix}_real;" in header and f"{built.prefix}_real w[" in header
    assert "sqrt(" not in f_src.replace("casadi_sqrt(", "") and "sqrtf(" in f_src
    assert pacgen.load_controller(built.directory).meta["real"] == "float"


@pytest.fixture(scope="module")
def float_report(float_build):
    """validate of the float nlp build of paper_input over 40 steps."""
    problem, built = float_build
    controller = pacgen.load_controller(built.directory)
    return validate.validate_backend(problem, controller, validate.reference_runs(problem, 40, 1))


def test_float_controller_agrees_with_ipopt(float_report):
    report = float_report
    assert report.extra["tolerance_du"] == validate.FLOAT_DU_TOLERANCE
    assert report.extra["fallback_where_reference_solved"] == 0
    assert report.max_abs_du < 5e-4          # float keeps about 7 digits, the stage QP's float tolerances fewer
    assert report.max_abs_dx_closed_loop < 1e-4


def test_float_controller_converges_where_ipopt_does(float_report):
    assert float_report.extra["iteration_limit_where_reference_converged"] == 0
    assert float_report.passed


def test_float_workspace_is_smaller(float_build, built_input):
    _, built = float_build
    assert built.workspace_bytes < built_input.workspace_bytes   # built_input: the default, double


def test_osqp_rti_float_agrees_with_ipopt(paper_input, tmp_path):
    built = backends.build(paper_input, "rti", tmp_path, precision="float", options={"qp": "osqp"})
    assert "#define OSQP_USE_FLOAT" in (built.directory / "osqp" / "osqp_configure.h").read_text()
    controller = pacgen.load_controller(built.directory)
    assert controller.dtype.__name__ == "float32"
    report = validate.validate_backend(paper_input, controller, validate.reference_runs(paper_input, 40, 1))
    assert report.passed
    assert report.max_abs_du < 5e-4          # measured 4e-5


def test_unknown_precision_is_rejected(paper_input, tmp_path):
    with pytest.raises(pacgen.SpecError, match="precision"):
        backends.build(paper_input, "nlp", tmp_path, precision="half")


def test_float_math_rewrites_calls_and_literals():
    src = ('/* sqrt(2.5) */ casadi_real a = sqrt(x) * 2.5e-3 + fmax(1., y) - casadi_fmax(z, 3);\n'
           'const char *s = "1.5"; casadi_int n = 10; b = pow(a, 2.0) + .5 + 1e3 + x1.y;\n')
    out = precision.float_math(src)
    assert out == ('/* sqrt(2.5) */ casadi_real a = sqrtf(x) * 2.5e-3f + fmaxf(1.f, y) - casadi_fmax(z, 3);\n'
                   'const char *s = "1.5"; casadi_int n = 10; b = powf(a, 2.0f) + .5f + 1e3f + x1.y;\n')
    assert precision.float_math(out) == out   # suffixed literals and float calls are left alone


FLOAT_RUNTIME = r"""
#include "pacgen_rt.h"
int main(void) {
    static const pg_real A[4] = {PGRT_R(0.9), PGRT_R(0.2), PGRT_R(0.1), PGRT_R(0.7)};
    static const pg_real B[2] = {PGRT_R(0.3), PGRT_R(0.7)};
    pg_real r_x[2] = {PGRT_R(7.6666667), PGRT_R(3.3333333)}, r_u[1] = {PGRT_R(0.33333333)}; /* steady, rounded */
    pg_real lo[3] = {-10, -10, -10}, hi[3] = {10, 10, 10}, big[2] = {PGRT_R(2.0), FLT_MAX};
    pg_real v[3] = {NAN, INFINITY, -INFINITY}, vlo[3] = {-INFINITY, PGRT_R(-1.0), -INFINITY};
    pg_real vhi[3] = {PGRT_R(2.0), INFINITY, INFINITY}, s[2] = {NAN, PGRT_R(3.0)};
    int bad = 0;
    bad |= !pgrt_reference_admissible(A, B, r_x, r_u, 2, 1, lo, hi, PGRT_R(1e-5));  /* the float glue's tolerance */
    bad |= pgrt_reference_admissible(A, B, r_x, r_u, 2, 1, lo, hi, PGRT_R(1e-8)) << 1;  /* float rounding exceeds 1e-8 */
    bad |= pgrt_reference_admissible(A, B, big, r_u, 2, 1, lo, hi, PGRT_R(1e-5)) << 2;
    pgrt_clip(v, vlo, vhi, 3);
    bad |= !(v[0] == PGRT_R(2.0) && v[1] == FLT_MAX && v[2] == -FLT_MAX) << 3;
    pgrt_clip_scalar(s, 2, PGRT_R(-1.0), PGRT_R(1.0));
    bad |= !(s[0] == PGRT_R(-1.0) && s[1] == PGRT_R(1.0)) << 4;
    return bad;
}
"""


def test_float_runtime_clip_and_admissible_reference(tmp_path):
    """The no-NaN clip and the admissible-reference check in single precision (PACGEN_FLOAT, no
    double promotion): infinities clip to +-FLT_MAX, and a steady state rounded to float passes at
    the float glue's tolerance (1e-5) where float rounding exceeds the double one (1e-8)."""
    import pgbuild

    src = tmp_path / "float_runtime.c"
    src.write_text(FLOAT_RUNTIME)
    exe = pgbuild.compile_c(tmp_path / "float_runtime", [src], ["-DPACGEN_FLOAT", "-Wdouble-promotion",
                                                               "-Wno-unused-function"], includes=[pgbuild.RUNTIME])
    proc = pgbuild.run([exe])
    assert proc.returncode == 0, f"failed checks (bit mask): {proc.returncode}"


# ----------------------------------------------------------------------------- the iteration limit

LIMITED_STEP = 1     # the replayed step at which LimitAt reports the iteration limit


class LimitAt:
    """A C controller that reports ITERATION_LIMIT (its input unchanged) at step ``step`` after each
    reset where it solved: what an exact controller that stops short of (8)'s tolerance returns."""

    def __init__(self, controller, step: int = LIMITED_STEP):
        self.controller, self.step, self.k = controller, step, 0

    def reset(self):
        self.k = 0
        self.controller.reset()

    def solve(self, x, mu, Sigma):
        res = self.controller.solve(x, mu, Sigma)
        self.k += 1
        if self.k - 1 == self.step and res.status == st.OK:
            res = dataclasses.replace(res, status=st.ITERATION_LIMIT, detail=st.DETAIL_ITERATION_LIMIT)
        return res

    def __getattr__(self, name):
        return getattr(self.controller, name)


@pytest.fixture
def limited(monkeypatch):
    """Every controller the CLI loads reports the iteration limit at LIMITED_STEP."""
    load = cffi_loader.load_controller
    monkeypatch.setattr(cffi_loader, "load_controller", lambda *a, **k: LimitAt(load(*a, **k)))


@pytest.mark.parametrize("real", ["double", "float"])
def test_an_iteration_limit_where_ipopt_converged_fails_validation(real, float_build, built_input):
    """The same controller passes as built and fails once it reports ITERATION_LIMIT at a step where
    IPOPT converged (the reference's statuses, counted independently), in either precision; its
    |du| is unchanged, so the iteration-limit criterion decides."""
    problem, built = float_build if real == "float" else (float_build[0], built_input)
    runs = validate.reference_runs(problem, 4, 1)
    (_, ref), = runs
    controller = pacgen.load_controller(built.directory)
    assert validate.validate_backend(problem, controller, runs).passed
    report = pacgen.validate(problem, LimitAt(controller), steps=4)   # the public API, the same runs
    expected = int(ref.status[LIMITED_STEP] in (st.OK, st.TERMINAL_RELAXED))
    assert expected == 1
    assert report.extra["iteration_limit_where_reference_converged"] == expected
    assert report.extra["precision"] == real
    assert not report.passed and report.extra["decided_by"] == "iteration_limit_where_reference_converged"
    assert report.verdict_text == "FAIL: 1 step(s) at the iteration limit where IPOPT converged"


def test_validate_cli_fails_on_the_iteration_limit_in_double_and_float(limited, float_build, built_input, capsys):
    """`pacgen validate --dir`: exit 1 and a first line naming the criterion, in the text and the
    JSON, for the double and the float build; the float one is named as such."""
    for built, name in ((built_input, "nlp (stage)"), (float_build[1], "nlp (stage), float")):
        args = ["validate", "paper_input", "--steps", "3", "--dir", built.directory]
        assert cli.main(args) == 1
        first = capsys.readouterr().out.splitlines()[0]
        assert first == f"{name}: FAIL: 1 step(s) at the iteration limit where IPOPT converged", first
        assert cli.main(args + ["--json"]) == 1
        rep, = json.loads(capsys.readouterr().out)["backends"]
        assert rep["decided_by"] == "iteration_limit_where_reference_converged"
        assert rep["precision"] == ("float" if "float" in name else "double")


def test_validate_float_builds_a_float_controller_that_passes(capsys):
    """`pacgen validate --float` on paper_input: a float build (its tolerance the float one) that passes."""
    assert cli.main(["validate", "paper_input", "--float", "--steps", "3", "--json"]) == 0
    rep, = json.loads(capsys.readouterr().out)["backends"]
    assert rep["precision"] == "float" and rep["tolerance_du"] == backends.FLOAT_DU_TOLERANCE and rep["passed"]
    assert rep["iteration_limit_where_reference_converged"] == 0


def test_validate_float_with_dir_is_refused(built_input, capsys):
    assert cli.main(["validate", "paper_input", "--float", "--dir", built_input.directory]) == 2
    assert "--float" in capsys.readouterr().err


def test_build_float_quick_check_fails_on_the_iteration_limit(limited, tmp_path, capsys):
    """`pacgen build --float`: its quick validation fails (exit 1) when the float controller stops at
    its iteration limit where IPOPT converged, and names the criterion and the rerun with --float."""
    assert cli.main(["build", "paper_input", "--float", "--out", tmp_path]) == 1
    out, err = capsys.readouterr()
    assert re.search(r"quick validation of paper_input_nlp, nlp \(stage\) .*: FAIL: 1 step\(s\) at the "
                     r"iteration limit where IPOPT converged", out), out
    assert "FAILED (exit 1)" in err and "--float" in err


# ----------------------------------------------------------------------------- bench --float

def test_bench_float_times_a_float_build(built_input, capsys):
    """`pacgen bench --float` and ``pacgen.bench(precision="float")``: the C controller is the
    float build (its workspace is smaller than the double build's), the settings say so."""
    assert cli.main(["bench", "--backend", "nlp", "--float", "--steps", "3", "--repeat", "1", "--warmup", "0",
                     "--cores", "all", "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    row, = out["results"]
    assert out["settings"]["precision"] == "float"
    assert row["workspace_bytes"] < built_input.workspace_bytes
    assert set(row["statuses"]) <= {"0", "1", "2"}


def test_bench_precision_is_checked(paper_input):
    with pytest.raises(pacgen.SpecError, match="precision"):
        pacgen.bench(paper_input, "nlp", precision="half", steps=3, repeat=1, warmup=0, cores=None)
