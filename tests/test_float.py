"""`pacgen build --float`: the nlp backend computing in single precision behind the double API."""

import subprocess
import sys

import pytest

import pacgen
from pacgen import backends
from pacgen.analysis import validate


@pytest.fixture(scope="module")
def float_build(paper_input, tmp_path_factory):
    return paper_input, backends.build(paper_input, "nlp", tmp_path_factory.mktemp("float"), precision="float")


def test_float_changes_the_generated_code(float_build, built_input):
    _, built = float_build
    assert built.prefix == built_input.prefix
    f_src = (built.directory / f"{built.prefix}_casadi.c").read_text()
    d_src = (built_input.directory / f"{built.prefix}_casadi.c").read_text()
    assert "#define casadi_real float" in f_src and "#define casadi_real double" in d_src
    assert "float w[" in (built.directory / f"{built.prefix}.h").read_text()
    assert pacgen.load_controller(built.directory).meta["real"] == "float"


def test_float_controller_agrees_with_ipopt(float_build):
    problem, built = float_build
    controller = pacgen.load_controller(built.directory)
    report = validate.validate_backend(problem, controller, validate.reference_runs(problem, 40, 1))
    assert report.extra["tolerance_du"] == validate.FLOAT_DU_TOLERANCE
    assert report.passed
    assert report.max_abs_du < 1e-4          # measured 3e-6: float keeps about 7 digits
    assert report.max_abs_dx_closed_loop < 1e-4


def test_float_workspace_is_smaller(float_build, built_input):
    _, built = float_build
    assert built.workspace_bytes < built_input.workspace_bytes   # built_input: the default, double


def test_float_rejected_for_rti(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pacgen", "build", "--backend", "rti", "--float",
                           "--out", str(tmp_path), "--no-validate"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "--float" in proc.stderr and "Traceback" not in proc.stderr
    assert not any(tmp_path.iterdir())
