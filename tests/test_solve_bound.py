"""pacgen.backends.structured.solve_bound: the worst-case instructions of one solve, counted from the stage dimensions.

The check of a run against the bound is in tests/test_embedded.py (QEMU); here the counts' properties.
"""

import dataclasses
import json

import pytest

from pacgen.analysis import target_test
from pacgen.backends.structured import solve_bound as sb


def dims(N, nx=12, nu=4, ng=10, ng_N=40):
    return {"nx": [nx] * (N + 1), "nu": [nu] * N + [0], "ng": [ng] * N + [ng_N]}


def test_iteration_work_is_linear_in_the_horizon():
    a, b = sb.iteration_ops(sb.stages_of(dims(30))), sb.iteration_ops(sb.stages_of(dims(60)))
    # the same stages twice over and one terminal stage: exactly affine in N
    c = sb.iteration_ops(sb.stages_of(dims(90)))
    assert c - b == b - a > 0


def test_iteration_work_grows_with_each_dimension():
    base = sb.iteration_ops(sb.stages_of(dims(10)))
    for kw in ({"nx": 13}, {"nu": 5}, {"ng": 11}):
        assert sb.iteration_ops(sb.stages_of(dims(10, **kw))) > base, kw
    # the Cholesky of the [u; x] stage matrix dominates at large stages: cubic growth
    small, big = sb.factor_ops(sb.Stage(10, 4, 0, 10, False)), sb.factor_ops(sb.Stage(40, 16, 0, 40, False))
    assert big > 30 * small


def test_worst_case_iteration_covers_the_safeguards():
    st = sb.stages_of(dims(5))
    one = sum(sb.factor_ops(s) for s in st)
    assert sb.iteration_ops(st) > (1 + sb.REG_TRIES) * one


def test_line_search_trials_reach_the_smallest_step():
    assert 0.5 ** (sb.LINE_SEARCH_TRIALS - 1) < 1e-8 <= 0.5 ** (sb.LINE_SEARCH_TRIALS - 2)


def test_bound_is_monotone_in_the_budget():
    b = sb.Bound("float", 100, 60, 40, 1000, 500, 2000, 300, 6.0)
    assert b.instructions == 1000 + 60 * 500 + 100 * 2000
    small, large = b.for_budget(10), b.for_budget(10_000)
    assert small.instructions == 1000 + 10 * 500 + 10 * 2000
    assert large.iterations == 60 * 40 and large.qps == 60
    assert small.instructions < b.instructions < large.instructions


def test_build_states_the_bound_in_header_and_problem_json(stage_builds):
    """Both stage controllers write the bound into the header and problem.json, the same numbers."""
    for built in stage_builds:
        meta = json.loads((built.directory / "problem.json").read_text())
        bound = meta["solve_bound"]
        header = (built.directory / f"{built.prefix}.h").read_text()
        assert f"#define {built.prefix}_WCET_INSTRUCTIONS {bound['instructions']}UL" in header
        assert f"#define {built.prefix}_WCET_PER_ITERATION {bound['per_iteration']}UL" in header
        assert bound["instructions"] == bound["fixed"] + bound["qps"] * bound["per_qp"] + \
            bound["iterations"] * bound["per_iteration"]
        assert bound["iterations"] <= bound["budget"] and bound["qps"] <= bound["budget"]


def test_report_flags_a_solve_over_the_bound():
    bound = {"instructions": 1000, "fixed": 100, "per_qp": 10, "per_iteration": 20, "qps": 5, "iterations": 40,
             "budget": 40}
    r = target_test.TargetReport("cortex-m4", "rti", "float", 3, 1e-4, [0, 0, 0], [0, 0, 0],
                                 {"startup": 900, "median": 100, "max": 120}, 1, 1, 1, 0, 1e-3, bound=bound,
                                 budget_used=[3, 1, 1])
    assert r.within_bound and r.as_json()["bound"]["within"] and r.as_json()["bound"]["over_median"] == 10
    over = dataclasses.replace(r, instructions={"startup": 1001, "median": 100, "max": 120})
    assert not over.within_bound and not over.as_json()["bound"]["within"]
    assert dataclasses.replace(r, bound=None).within_bound and r.passed


@pytest.fixture(scope="module")
def stage_builds(tmp_path_factory):
    from pacgen import backends
    from pacgen.problem import spec

    problem = spec.load("paper_input")
    out = tmp_path_factory.mktemp("bound")
    return [backends.build(problem, "rti", out, options={"qp": "riccati"}, compile=False),
            backends.build(problem, "nlp", out, options={"solver": "stage"}, compile=False)]
