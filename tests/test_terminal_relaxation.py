"""When the terminal set (8h) is infeasible (here: r^x is not admissible for the true environment,
xe1 = 1.5 < r^x_1 = 2), every controller drops (8h), keeps the chance constraints (8g) and reports
status 2 (TERMINAL_RELAXED); the C controller agrees with the reference."""

import numpy as np
import pytest

import pacgen
from pacgen import backends
from pacgen.analysis import validate
from pacgen.analysis.simulate import Noise, simulate
from pacgen.controllers import status as st
from pacgen.controllers.reference import ReferenceController


@pytest.fixture(scope="module")
def scenario(paper_input):
    problem = paper_input.replace(xe=np.array([1.5, 3.5]))
    noise = Noise.draw(problem, 40, problem.seed)
    ref = simulate(problem, ReferenceController(problem), steps=40, noise=noise)
    return problem, noise, ref


def test_reference_relaxes_terminal_set_and_keeps_constraints(scenario):
    problem, _, ref = scenario
    assert st.TERMINAL_RELAXED in ref.status            # (8h) was dropped at some steps ...
    assert np.all(ref.status >= 0)                      # ... and never needed a fallback
    assert ref.violations == 0                          # (4) kept: x1 stays below xe1
    assert ref.x[-1, 0] < 1.5 - 0.3                     # it settles short of r^x, below xe1
    assert "terminal constraint (8h)" in st.message(st.TERMINAL_RELAXED)
    details = np.array([r.detail for r in ref.plans])
    assert np.array_equal(details == st.DETAIL_TERMINAL_RELAXED, ref.status == st.TERMINAL_RELAXED)


def test_nlp_backend_relaxes_like_the_reference(scenario, tmp_path):
    problem, noise, ref = scenario
    built = backends.build(problem, "nlp", tmp_path)
    ctrl = pacgen.load_controller(built.directory)
    own = simulate(problem, ctrl, steps=40, noise=noise)
    assert np.array_equal(own.status, ref.status)
    assert [r.detail for r in own.plans] == [r.detail for r in ref.plans]
    # its own loop: each step's solver tolerance feeds back into the next state
    assert np.max(np.abs(own.u - ref.u)) < 1e-3
    # fed the reference's states, every step agrees to validate's tolerance or is a plan as good on (8)
    report = validate.validate_backend(problem, ctrl, [(noise, ref)])
    assert report.passed and [r.status for r in report.replay] == list(ref.status), report.extra
    assert ctrl.status_message(st.TERMINAL_RELAXED) == st.message(st.TERMINAL_RELAXED)


def test_rti_backend_relaxes_and_keeps_constraints(scenario, tmp_path):
    problem, noise, ref = scenario
    built = backends.build(problem, "rti", tmp_path)
    own = simulate(problem, pacgen.load_controller(built.directory), steps=40, noise=noise)
    assert st.TERMINAL_RELAXED in own.status
    relaxed = [r.detail for r in own.plans if r.status == st.TERMINAL_RELAXED]
    assert relaxed and set(relaxed) == {st.DETAIL_TERMINAL_RELAXED}
    assert all(r.detail != st.DETAIL_NONE for r in own.plans if r.status < 0)
    assert np.mean(own.status >= 0) >= 0.9              # (8h) no longer forces fallbacks (measured: 3 of 40)
    assert own.violations == 0
    # settles near the reference (measured 0.037: one QP per step lags the active constraint (9))
    assert abs(own.x[-1, 0] - ref.x[-1, 0]) < 0.05
