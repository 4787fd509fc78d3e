"""The batch closed-loop simulator P_simulate (templates/sim.c): bit-identical to the step-by-step
Python loop, equal to pacgen.simulate's numpy loop up to rounding, and its error codes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rich_dict

from pacgen import backends
from pacgen.analysis import montecarlo as mc
from pacgen.analysis.batch import BatchLoop
from pacgen.analysis.simulate import simulate
from pacgen.controllers import status as st
from pacgen.controllers.cffi_loader import load_controller
from pacgen.problem import spec

STEPS = 12


def xe_sensing_problem():
    """rich_dict (npsi = 3 != ne, correlated noises, A^e != I) with C^e depending on xe: then
    Sigma^r of the stage cost (22) depends on mu_k."""
    d = rich_dict()
    d["environment"]["C"] = [["1 + 0.1*x[0]", "0.05*xe[0]"], [0.3, "1.0"]]
    d["name"] = "rich_xe"
    return spec.from_dict(d)


@pytest.fixture(scope="module")
def rti_input(paper_input, tmp_path_factory):
    return str(backends.build(paper_input, "rti", tmp_path_factory.mktemp("batch_rti")).directory)


@pytest.fixture(scope="module")
def rich_xe(tmp_path_factory):
    p = xe_sensing_problem()
    return p, str(backends.build(p, "rti", tmp_path_factory.mktemp("batch_rich")).directory)


def both_chunks(problem, directory, runs=6, keep=3, seed=5, backend="rti"):
    recipe = mc.ControllerRecipe(backend, problem, directory)
    fast = mc.Worker(recipe, STEPS, seed, keep, batch=True).run_chunk(0, runs)
    slow = mc.Worker(recipe, STEPS, seed, keep, batch=False).run_chunk(0, runs)
    return fast, slow


def assert_bit_identical(fast, slow):
    for key in ("violated", "status", "detail", "iterations", "cost"):
        assert fast[key].dtype == slow[key].dtype, key
        assert np.array_equal(fast[key], slow[key]), key
    assert fast["kept"].keys() == slow["kept"].keys()
    for i in fast["kept"]:
        for key in ("x", "xe", "u"):
            assert np.array_equal(fast["kept"][i][key], slow["kept"][i][key]), (i, key)


def test_batch_is_bit_identical_to_the_python_loop_rti(paper_input, rti_input):
    fast, slow = both_chunks(paper_input, rti_input, runs=40)
    assert_bit_identical(fast, slow)
    assert fast["violated"].any() and not fast["violated"].all()   # not a vacuous comparison


def test_batch_is_bit_identical_to_the_python_loop_nlp(paper_input, built_input):
    fast, slow = both_chunks(paper_input, str(built_input.directory), runs=3, keep=2, backend="nlp")
    assert_bit_identical(fast, slow)


def test_batch_is_bit_identical_when_sigma_ref_depends_on_the_estimate(rich_xe):
    problem, directory = rich_xe
    assert mc.Model(problem).sensing_uses_xe
    fast, slow = both_chunks(problem, directory)
    assert_bit_identical(fast, slow)


def test_batch_trajectories_match_pacgen_simulate(rich_xe):
    """Against the independent numpy loop of pacgen.simulate (A @ x, C @ xe + D @ zeta, scipy Sigma^r):
    the same draws give the same runs up to rounding, and the same stage costs (21a) + (22)."""
    problem, directory = rich_xe
    ctrl = load_controller(directory)
    loop = BatchLoop(problem, ctrl)
    worker = mc.Worker(mc.ControllerRecipe("rti", problem, directory), STEPS, 2, 0)
    noises = [mc.draw_noise(problem, STEPS, 2, i) for i in range(3)]
    out = loop.run(np.array([z.xe0 for z in noises]), np.array([z.psi for z in noises]),
                   np.array([z.zeta for z in noises]), None, trajectories=True)
    chunk = worker.run_chunk(0, 3)
    for j, noise in enumerate(noises):
        ref = simulate(problem, ctrl, steps=STEPS, noise=noise)
        for key in ("x", "xe", "mu", "Sigma", "u"):
            np.testing.assert_allclose(out[key][j], getattr(ref, key), rtol=1e-9, atol=1e-9, err_msg=key)
        assert np.array_equal(out["status"][j], ref.status)
        assert np.array_equal(out["violated"][j], ref.violated)
        assert chunk["cost"][j] == pytest.approx(ref.stage_cost.sum(), rel=1e-9)
    assert not np.allclose(out["xe"][0, -1], out["xe"][0, 0])   # B^e psi moves the environment


def test_stage_cost_in_c_equals_the_closed_form(paper_input, rti_input):
    """With Sigma^r constant, P_simulate's stage cost is l = ||x - r^x||_Q^2 + ||u - r^u||_R^2
    + S ||Sigma - Sigma^r||_F^2 (21a) + (22) of its own trajectories."""
    p = paper_input
    ctrl = load_controller(rti_input)
    loop = BatchLoop(p, ctrl)
    noise = mc.draw_noise(p, STEPS, 0, 1)
    sigma_r = mc.Model(p).sigma_ref(ctrl.r_x, ctrl.r_u, p.mu0)
    out = loop.run(noise.xe0[None], noise.psi[None], noise.zeta[None], sigma_r, trajectories=True)
    x, u, S = out["x"][0, :STEPS], out["u"][0], out["Sigma"][0, :STEPS]
    dx, du = x - ctrl.r_x, u - ctrl.r_u
    expected = (np.einsum("ki,ij,kj->k", dx, p.Q, dx) + np.einsum("ki,ij,kj->k", du, p.R, du)
                + p.S * ((S - sigma_r) ** 2).sum(axis=(1, 2)))
    np.testing.assert_allclose(out["stage_cost"][0], expected, rtol=1e-12)
    assert np.all(out["solve_time_s"] > 0)


def test_simulate_rejects_null_pointers_and_negative_sizes(paper_input, rti_input):
    ctrl = load_controller(rti_input)
    loop = BatchLoop(paper_input, ctrl)
    ffi, P = ctrl.ffi, ctrl.prefix
    simulate_c = getattr(ctrl.lib, f"{P}_simulate")
    noise = mc.draw_noise(paper_input, 2, 0, 0)
    keep = [np.ascontiguousarray(a, float).ravel() for a in
            (paper_input.x0, paper_input.mu0, paper_input.Sigma0, ctrl.r_x, ctrl.r_u, noise.xe0, noise.psi,
             noise.zeta)]
    names = ("x0", "mu0", "Sigma0", "r_x", "r_u", "xe0", "psi", "zeta")
    inp = ffi.new(f"{P}_sim_input *", {"runs": 1, "steps": 2, **{n: loop._ptr(a) for n, a in zip(names, keep)}})
    outs = {"violated": np.zeros(3 * paper_input.nc, np.uint8), "status": np.zeros(2, np.intc),
            "detail": np.zeros(2, np.intc), "iterations": np.zeros(2, np.intc), "solve_time_s": np.zeros(2)}
    rec = ffi.new(f"{P}_sim_record *", {k: loop._ptr(v) for k, v in outs.items()})
    assert simulate_c(ctrl.ws, inp, rec) == st.OK
    assert np.all(outs["iterations"] > 0)
    assert simulate_c(ffi.NULL, inp, rec) == st.NULL_POINTER
    assert simulate_c(ctrl.ws, ffi.NULL, rec) == st.NULL_POINTER
    rec.stage_cost = loop._ptr(np.zeros(2))                      # a stage cost needs Sigma_r
    assert simulate_c(ctrl.ws, inp, rec) == st.NULL_POINTER
    rec.stage_cost = ffi.NULL
    inp.steps = -1
    assert simulate_c(ctrl.ws, inp, rec) == st.NONFINITE_INPUT


def test_montecarlo_batch_and_python_loop_give_the_same_summary(paper_input, rti_input):
    a = mc.run(paper_input, "rti", runs=20, steps=6, jobs=1, seed=9, directory=rti_input, keep=2)
    b = mc.run(paper_input, "rti", runs=20, steps=6, jobs=1, seed=9, directory=rti_input, keep=2, batch=False)
    assert np.array_equal(a.counts, b.counts) and np.array_equal(a.bits, b.bits)
    assert a.status_steps.keys() == b.status_steps.keys()
    assert all(np.array_equal(a.status_steps[c], b.status_steps[c]) for c in a.status_steps)
    assert a.status_runs == b.status_runs and a.fallback_details == b.fallback_details
    assert a.mean_cost == b.mean_cost and a.std_cost == b.std_cost
    assert a.solve_time_s > 0 and a.workers == 1 and a.overhead_ratio > 0
