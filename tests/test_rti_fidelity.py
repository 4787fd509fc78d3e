"""The OSQP rti closed loop (`--qp osqp`) follows the IPOPT reference where one QP per step does not:
the further QPs of a step (`rti_max_qps`, `--rti-max-qps`, docs/rti.md "Fidelity").

On family draws where the terminal set (8h) becomes active or is dropped, the plan of one QP is far
from the fixed point of the iteration (the relative step of that QP is large) and the closed loop
ends farther from the reference's than `validate` allows. With further QPs, each linearized at the
last solution, the closed loop ends within that tolerance; with them off (`rti_max_qps = 1`) the
same draw fails, so the test can fail. The step's ADMM budget still bounds every step.
"""

from __future__ import annotations

import argparse
import json
import shutil

import pytest

import pacgen
from pacgen import backends, family
from pacgen.analysis import validate
from pacgen.backends import rti as codegen_rti
from pacgen.cli import common as cli_common
from pacgen.controllers import status as st
from pacgen.errors import SpecError

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not on PATH"), pytest.mark.slow]

STEPS = 40
# Family draws whose OSQP rti closed loop, with validate's step-by-step noise, ends more than validate's
# 1e-3 from the reference's with one QP per step and within it with the further QPs (draws 10000-10044
# searched: these two are the ones where the further QPs decide it).
DRAWS = (10008, 10042)
ALLOWED = {st.OK, st.ITERATION_LIMIT, st.TERMINAL_RELAXED}


def _run(problem, runs, directory, options):
    """validate's report of the rti build with ``options``, and the replayed steps' results."""
    built = backends.build(problem, "rti", directory, options=options)
    ctrl = pacgen.load_controller(built.directory)
    report = validate.validate_backend(problem, ctrl, runs)
    _, ref = runs[0]
    ctrl.reset()
    results = [ctrl.solve(ref.x[k], ref.mu[k], ref.Sigma[k]) for k in range(ref.u.shape[0])]
    return report, results


@pytest.fixture(scope="module", params=DRAWS)
def outcome(request, tmp_path_factory):
    """Per draw: (report, replayed results) of the OSQP build and of it with rti_max_qps = 1."""
    problem = family.load(request.param)
    runs = validate.reference_runs(problem, STEPS, 1)
    d = tmp_path_factory.mktemp(f"fidelity_{request.param}")
    return {"on": _run(problem, runs, d / "on", {"qp": "osqp"}),
            "off": _run(problem, runs, d / "off", {"qp": "osqp", "rti_max_qps": 1})}


def test_further_qps_follow_the_reference(outcome):
    rule = backends.REGISTRY["rti"].closed_loop
    (off, off_steps), (on, on_steps) = outcome["off"], outcome["on"]
    # one QP per step: the closed loop ends outside validate's tolerance (what the further QPs repair)
    assert off.extra["final_state_error"] > rule.final_tolerance and not off.passed
    assert on.extra["final_state_error"] <= rule.final_tolerance, on.extra
    assert on.passed, on.extra
    assert all(r.iterations == 1 for r in off_steps[1:] if r.status == st.OK)
    assert any(r.iterations > 1 for r in on_steps[1:] if r.status >= 0)   # the further QPs ran


def test_further_qps_stay_inside_the_step_budget(outcome):
    opts = codegen_rti.RtiOptions.make(qp="osqp")
    iterations, max_qps = int(opts["iterations"]), int(opts["rti_max_qps"])
    for _, steps in outcome.values():
        assert {r.status for r in steps} <= ALLOWED
        for r in steps[1:]:   # step 0 is the start-up (its own QP count and budget)
            assert r.budget_used <= int(opts["rti_step_budget"]) * iterations
            # the attempt that gave the plan has at most max_qps QPs; a failed first attempt adds its own
            assert r.iterations <= max_qps + 2 * iterations


def test_option_reaches_the_c_and_is_checked(tmp_path, paper_input):
    base = backends.build(paper_input, "rti", tmp_path / "base", compile=False)
    glue = (base.directory / "paper_input_rti.c").read_text()
    assert f"#define MAX_QPS {codegen_rti.DEFAULTS['rti_max_qps']}\n" in glue
    for key, value in (("rti_max_qps", 3), ("rti_extra_tol", 1e-3)):
        changed = backends.build(paper_input, "rti", tmp_path / key, compile=False, options={key: value})
        assert (changed.directory / "paper_input_rti.c").read_text() != glue, key
        assert json.loads((changed.directory / "problem.json").read_text())["rti"][key] == value
    for bad in ({"rti_max_qps": 0}, {"rti_extra_tol": 1.0}, {"rti_extra_tol": -1e-3}):
        with pytest.raises(SpecError):
            codegen_rti.RtiOptions.make(**bad)


def test_cli_flag_sets_the_option():
    parser = argparse.ArgumentParser()
    cli_common.add_backend_options(parser)
    args = parser.parse_args(["--rti-max-qps", "2"])
    assert cli_common.backend_options("rti", args) == {"rti_max_qps": 2}
    with pytest.raises(SpecError):
        cli_common.backend_options("rti", parser.parse_args(["--rti-max-qps", "0"]))
