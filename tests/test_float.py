"""`pacgen build --float`: both backends computing in single precision, the API included."""

import pytest

import pacgen
from pacgen import backends
from pacgen.analysis import validate
from pacgen.backends import precision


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


def test_float_controller_agrees_with_ipopt(float_build):
    problem, built = float_build
    controller = pacgen.load_controller(built.directory)
    report = validate.validate_backend(problem, controller, validate.reference_runs(problem, 40, 1))
    assert report.extra["tolerance_du"] == validate.FLOAT_DU_TOLERANCE
    assert report.passed
    assert report.max_abs_du < 5e-4          # float keeps about 7 digits, the stage QP's float tolerances fewer
    assert report.max_abs_dx_closed_loop < 1e-4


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
