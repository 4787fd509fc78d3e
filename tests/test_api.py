"""The public API (``pacgen.__all__``, pacgen/api.py): keyword arguments from the registry, results with
short reprs and ``to_dict()``, errors that are pacgen's and name the argument, and libraries that know
the problem and variant they were built for (pacgen.problem.identity)."""

from __future__ import annotations

import inspect
import json
import shutil

import numpy as np
import pytest
from conftest import base_dict

import pacgen
from pacgen import api, backends, cli
from pacgen.analysis import statistics
from pacgen.controllers.cffi_loader import load_controller
from pacgen.errors import BuildMismatchError, PacgenError, SpecError, StatusError
from pacgen.problem import identity, spec


@pytest.fixture(scope="module")
def other_problem():
    """paper_input with another input weight R: the same sizes, another controller."""
    d = base_dict()
    d["cost"]["R"] = [[20.0, 0.0], [0.0, 20.0]]
    return spec.from_dict(d)


@pytest.fixture(scope="module")
def ctrl(built_input):
    return load_controller(built_input.directory)


# ----------------------------------------------------------------------------- the names of __all__

def test_every_public_name_has_a_docstring_and_type_hints():
    for name in pacgen.__all__:
        if name == "__version__":
            continue
        obj = getattr(pacgen, name)
        assert (obj.__doc__ or "").strip(), name
        if inspect.isfunction(obj):   # every argument and the return annotated (mypy checks them: .ci/run)
            sig = inspect.signature(obj)
            missing = [p.name for p in sig.parameters.values() if p.annotation is inspect.Parameter.empty]
            assert missing == [] and sig.return_annotation is not inspect.Signature.empty, (name, missing)


def test_option_keywords_are_the_registry_flags_of_the_command_line():
    """The keywords of the build options are the flags every controller command takes, without dashes."""
    parser = cli.build_parser("montecarlo")
    sub = next(a for a in parser._actions if a.dest == "command").choices["montecarlo"]
    flags = {a.dest for a in sub._actions}
    keywords = set(api.option_keywords())
    assert keywords <= flags
    assert keywords == {"budget"} | {o.dest for b in backends.REGISTRY.values() for o in b.cli_options}


@pytest.mark.parametrize("call, wrong, near", [
    (lambda p: pacgen.montecarlo(p, "nlp", runz=3), "runz", "runs"),
    (lambda p: pacgen.build(p, "rti", "/nonexistent", qpp="osqp"), "qpp", "qp"),
    (lambda p: pacgen.bench(p, "nlp", repaet=2), "repaet", "repeat"),
    (lambda p: pacgen.report(p, "/nonexistent", quik=True), "quik", "quick"),
    (lambda p: pacgen.conformance(2, backend="nlp"), "backend", "backends"),
])
def test_an_unknown_keyword_is_refused_naming_the_nearest(paper_input, call, wrong, near):
    with pytest.raises(SpecError) as exc:
        call(paper_input)
    assert exc.value.field == wrong and f"did you mean {near!r}" in str(exc.value)


def test_a_build_option_of_another_backend_is_refused_naming_the_keyword(paper_input):
    with pytest.raises(SpecError) as exc:
        pacgen.build(paper_input, "rti", "/nonexistent", solver="stage")
    assert exc.value.field == "solver" and "nlp backend" in str(exc.value)
    with pytest.raises(SpecError) as exc:
        pacgen.build(paper_input, "rti", "/nonexistent", qp="qpoases")
    assert exc.value.field == "qp" and "riccati" in str(exc.value)


def test_the_montecarlo_default_fallback_share_is_the_command_lines(paper_input):
    """The API and ``pacgen montecarlo --max-fallback`` default to the same share."""
    parser = cli.build_parser("montecarlo")
    sub = next(a for a in parser._actions if a.dest == "command").choices["montecarlo"]
    assert sub.get_default("max_fallback") == statistics.MAX_FALLBACK == api._max_fallback(None)
    with pytest.raises(SpecError, match="max_fallback"):
        pacgen.montecarlo(paper_input, "reference", max_fallback=2.0)


# ----------------------------------------------------------------------------- certify and reprs

def test_certify_returns_a_certificate_with_an_overall_verdict(paper_input):
    c = pacgen.certify(paper_input)
    assert c.passed is all(k.passed for k in c.conditions) and c.passed
    assert c.conditions and isinstance(c.notes, list)
    design, conditions, notes = c           # the tuple shape of earlier callers
    assert design is c.design and conditions == c.conditions and notes == c.notes
    assert len(repr(c)) < 300 and "passed=True" in repr(c)
    assert c.to_dict()["passed"] is True


def test_results_print_a_summary_and_keep_the_data_in_attributes(paper_input, ctrl):
    s = pacgen.montecarlo(paper_input, "nlp", runs=20, steps=4, jobs=1, seed=3, directory=ctrl.directory)
    assert len(repr(s)) < 400 and s.label in repr(s)
    assert isinstance(s.fallback_share, dict) and s.fallback_share["steps_share"] == s.fallback_steps / (20 * 4)
    assert s.to_dict()["fallback_share"] == s.fallback_share
    t = pacgen.simulate(paper_input, ctrl, steps=3)
    assert len(repr(t)) < 300 and t.x.shape == (4, paper_input.nx)
    r = ctrl.solve(paper_input.x0, paper_input.mu0, paper_input.Sigma0)
    assert len(repr(r)) < 200 and r.ok


# ----------------------------------------------------------------------------- boundary conventions

def test_environment_sensing_matrices_take_numpy_arrays():
    lists = base_dict()
    arrays = base_dict()
    arrays["environment"]["C"] = np.asarray(lists["environment"]["C"], dtype=object)
    arrays["environment"]["D"] = np.array(lists["environment"]["D"], dtype=object)
    for key in ("C", "D"):
        if all(not isinstance(v, str) for row in lists["environment"][key] for v in row):
            arrays["environment"][key] = np.array(lists["environment"][key], dtype=float)
    assert spec.from_dict(arrays).to_dict() == spec.from_dict(lists).to_dict()
    numeric = base_dict()
    numeric["environment"]["C"] = np.eye(2)
    assert spec.from_dict(numeric).C == ((1.0, 0.0), (0.0, 1.0))


def test_a_sensing_matrix_of_another_type_names_the_field():
    d = base_dict()
    d["environment"]["D"] = "0.5"
    with pytest.raises(SpecError) as exc:
        spec.from_dict(d)
    assert exc.value.field == "environment.D"


def test_a_wrong_input_matrix_is_reported_as_system_B():
    d = base_dict()
    d["system"]["B"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    with pytest.raises(SpecError) as exc:
        spec.from_dict(d)
    assert exc.value.field == "system.B" and "(2, 2)" in str(exc.value) and "(2, 3)" in str(exc.value)


def _controllers(ctrl, ctrl_input):
    return {"C": ctrl, "reference": ctrl_input}


@pytest.mark.parametrize("which", ["C", "reference"])
@pytest.mark.parametrize("argument, bad, shape", [
    ("x", [1.0, 2.0, 3.0], "(2,)"), ("mu_e", [0.0], "(2,)"), ("Sigma_e", np.eye(3), "(2, 2)"),
    ("x", ["a", "b"], "numbers"),
])
def test_solve_with_a_wrong_argument_raises_a_spec_error_naming_it(paper_input, ctrl, ctrl_input, which, argument,
                                                                 bad, shape):
    c = _controllers(ctrl, ctrl_input)[which]
    args = {"x": paper_input.x0, "mu_e": paper_input.mu0, "Sigma_e": paper_input.Sigma0, argument: bad}
    with pytest.raises(SpecError) as exc:
        c.solve(args["x"], args["mu_e"], args["Sigma_e"])
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, PacgenError)
    assert exc.value.field == argument and shape in str(exc.value)


def test_nested_lists_and_arrays_give_the_same_input(paper_input, ctrl):
    """The same numbers as arrays or nested lists give the same input (each solve from a reset
    controller: a warm start from an earlier solve of the shared controller moves the last digits)."""
    ctrl.reset()
    a = ctrl.solve(np.asarray(paper_input.x0), paper_input.mu0, np.asarray(paper_input.Sigma0)).u
    ctrl.reset()
    b = ctrl.solve(list(paper_input.x0), list(paper_input.mu0), np.asarray(paper_input.Sigma0).tolist()).u
    assert np.array_equal(a, b)


@pytest.mark.parametrize("method, args, argument", [
    ("estimate", lambda p: ([0.0] * 3, [0.0] * p.nu, [0.0] * p.nye, p.mu0, p.Sigma0), "x"),
    ("estimate", lambda p: (p.x0, [0.0] * p.nu, [0.0] * (p.nye + 1), p.mu0, p.Sigma0), "y_e"),
    ("estimate", lambda p: (p.x0, [0.0] * p.nu, [0.0] * p.nye, p.mu0, np.eye(p.ne + 1)), "Sigma_e"),
    ("sensing", lambda p: (p.x0, [0.0] * (p.nu + 1), p.mu0), "u"),
    ("sensing", lambda p: (p.x0, [0.0] * p.nu, [0.0]), "xe"),
])
def test_estimate_and_sensing_name_the_wrong_argument(paper_input, ctrl, method, args, argument):
    with pytest.raises(SpecError) as exc:
        getattr(ctrl, method)(*args(paper_input))
    assert exc.value.field == argument


@pytest.mark.parametrize("which", ["C", "reference"])
@pytest.mark.parametrize("bad", ["nan_x", "indefinite_Sigma"])
def test_a_negative_status_raises_on_request(paper_input, ctrl, ctrl_input, which, bad):
    """NaN in x and a Sigma that is not PSD are statuses (as in C); ``check()`` and
    ``raise_on_status`` turn them into a StatusError that keeps the fallback result."""
    x, Sigma = np.array(paper_input.x0, float), np.array(paper_input.Sigma0, float)
    if bad == "nan_x":
        x[0] = np.nan
    else:
        Sigma = -np.eye(paper_input.ne)
    c = _controllers(ctrl, ctrl_input)[which]
    res = c.solve(x, paper_input.mu0, Sigma)
    assert res.status < 0 and not res.ok
    with pytest.raises(StatusError) as exc:
        res.check()
    assert exc.value.status == res.status and str(res.status) in str(exc.value)
    assert np.all(res.u >= paper_input.u_min) and np.all(res.u <= paper_input.u_max)   # the fallback input
    strict = load_controller(ctrl.directory, raise_on_status=True) if which == "C" else \
        pacgen.reference_controller(paper_input, raise_on_status=True)
    with pytest.raises(StatusError):
        strict.solve(x, paper_input.mu0, Sigma)
    assert strict.solve(paper_input.x0, paper_input.mu0, paper_input.Sigma0).ok


# ----------------------------------------------------------------------------- a library knows its problem

def test_the_digest_leaves_out_the_name_and_the_scenario_only(paper_input, other_problem):
    moved = paper_input.replace(x0=np.array(paper_input.x0) + 1.0, steps=paper_input.steps + 3, seed=9,
                                name="renamed")
    assert identity.digest(moved) == identity.digest(paper_input)
    assert identity.digest(other_problem) != identity.digest(paper_input)
    assert identity.differences(json.loads(json.dumps(paper_input.to_dict(), default=float)), other_problem) == ["R"]


@pytest.mark.parametrize("name", ["paper_input", "paper_state", "paper_kalman"])
def test_the_digest_does_not_depend_on_how_the_matrices_were_given(name):
    """Nested lists, tuples and numpy arrays of the same numbers are the same problem."""
    lists = base_dict(name)
    arrays = base_dict(name)
    for table in arrays.values():
        if isinstance(table, dict):
            for key, value in table.items():
                if isinstance(value, list) and value and all(isinstance(r, list) for r in value) and \
                        all(not isinstance(v, str) for r in value for v in r):
                    table[key] = np.array(value, dtype=float)
    assert identity.digest(spec.from_dict(arrays)) == identity.digest(spec.from_dict(lists)) == \
        identity.digest(spec.load(name))


def test_the_library_records_the_digest_and_variant_of_problem_json(paper_input, ctrl):
    meta = json.loads((ctrl.directory / "problem.json").read_text())
    assert ctrl.digest == meta["digest"] == identity.digest(paper_input)
    assert ctrl.label == meta["label"] == backends.label("nlp") and ctrl.variant == backends.variant("nlp")
    header = (ctrl.directory / f"{ctrl.prefix}.h").read_text()
    assert f"{ctrl.prefix}_problem_digest(void)" in header


def _refused(exc, *names):
    assert isinstance(exc.value, BuildMismatchError) and isinstance(exc.value, PacgenError)
    for n in names:
        assert n in str(exc.value), (n, str(exc.value))


def test_every_entry_point_refuses_a_library_of_another_problem(paper_input, other_problem, ctrl):
    mine, theirs = ctrl.digest[:identity.SHOWN], identity.digest(other_problem)[:identity.SHOWN]
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.load_controller(ctrl.directory, problem=other_problem)
    _refused(exc, mine, theirs, "R")
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.montecarlo(other_problem, "nlp", runs=2, steps=2, jobs=1, directory=ctrl.directory)
    _refused(exc, mine, theirs)
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.validate(other_problem, ctrl, steps=2)
    _refused(exc, mine, theirs)
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.simulate(other_problem, ctrl, steps=2)
    _refused(exc, mine, theirs)
    with pytest.raises(BuildMismatchError):
        pacgen.montecarlo(paper_input, "nlp", runs=2, steps=2, jobs=1, directory=ctrl.directory,
                          tightening="none")   # the override is another problem too


def test_every_entry_point_refuses_a_library_of_another_backend_or_variant(paper_input, ctrl):
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.load_controller(ctrl.directory, backend="rti")
    _refused(exc, ctrl.label, "rti")
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.montecarlo(paper_input, "rti", runs=2, steps=2, jobs=1, directory=ctrl.directory)
    _refused(exc, ctrl.label, "rti")
    other = next(v for v in backends.get("nlp").variants() if v != ctrl.variant)
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.montecarlo(paper_input, "nlp", runs=2, steps=2, jobs=1, directory=ctrl.directory, solver=other)
    _refused(exc, ctrl.label, other)


def test_the_command_line_refuses_a_library_of_another_problem_or_backend(ctrl, capsys):
    cases = [["montecarlo", "paper_state", "--dir", ctrl.directory, "--runs", "2", "--steps", "2", "--quiet"],
             ["montecarlo", "paper_input", "--backend", "rti", "--dir", ctrl.directory, "--runs", "2", "--quiet"],
             ["validate", "paper_state", "--dir", ctrl.directory, "--steps", "2"],
             ["validate", "paper_input", "--backend", "rti", "--dir", ctrl.directory, "--steps", "2"]]
    for argv in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "built for" in err or "not the rti" in err, err
        assert "Traceback" not in err


@pytest.mark.parametrize("command", ["montecarlo", "validate"])
def test_dir_that_is_no_build_exits_2_naming_it(command, tmp_path, capsys):
    assert cli.main([command, "paper_input", "--dir", tmp_path]) == 2
    err = capsys.readouterr().err
    assert "--dir" in err and "problem.json" in err and "Traceback" not in err


def test_a_folder_that_mixes_two_builds_is_refused(tmp_path, ctrl):
    mixed = tmp_path / "mixed"
    shutil.copytree(ctrl.directory, mixed)
    meta = json.loads((mixed / "problem.json").read_text())
    meta["digest"] = "0" * 64
    (mixed / "problem.json").write_text(json.dumps(meta))
    with pytest.raises(BuildMismatchError) as exc:
        pacgen.load_controller(mixed)
    _refused(exc, ctrl.digest[:identity.SHOWN], "000000000000")


def test_estimate_and_sensing_agree_with_the_model(paper_input, ctrl):
    """The C estimator (20) and sensing (19b) against pacgen.model's numpy versions, at random points."""
    from pacgen.model import Model

    m, p, rng = Model(paper_input), paper_input, np.random.default_rng(4)
    for _ in range(5):
        x, u = rng.uniform(-2, 2, p.nx), rng.uniform(p.u_min, p.u_max)
        xe, y, mu = rng.normal(size=p.ne), rng.normal(size=p.nye), rng.normal(size=p.ne)
        G = rng.normal(size=(p.ne, p.ne))
        Sigma = G @ G.T + np.eye(p.ne)
        status, C, D = ctrl.sensing(x, u, xe)
        C_ref, D_ref = m.sensing_np(x, u, xe)
        assert status == 0 and np.allclose(C, C_ref, atol=1e-12) and np.allclose(D, D_ref, atol=1e-12)
        status, mu_next, Sigma_next = ctrl.estimate(x, u, y, mu, Sigma)
        mu_ref, Sigma_ref = m.estimate(x, u, y, mu, Sigma)
        assert status == 0 and np.allclose(mu_next, mu_ref, atol=1e-10) and np.allclose(Sigma_next, Sigma_ref, atol=1e-10)


def test_build_takes_the_cache_and_the_registry_keywords(paper_input, tmp_path):
    first = pacgen.build(paper_input, "rti", tmp_path / "a", cache=tmp_path / "cache", qp="riccati", budget=60)
    again = pacgen.build(paper_input, "rti", tmp_path / "b", cache=tmp_path / "cache", qp="riccati", budget=60)
    assert not first.cached and again.cached and again.cache_key == first.cache_key
    ctrl = pacgen.load_controller(again.directory, problem=paper_input, backend="rti", variant="riccati")
    assert ctrl.label == backends.label("rti", {"qp": "riccati"})
    assert len(repr(again)) < 200 and "cache" in repr(again)


def test_bench_returns_its_record_as_an_object(paper_input):
    b = pacgen.bench(paper_input, "reference", steps=3, repeat=1, warmup=0, cores=None)
    assert [r["backend"] for r in b.results] == ["reference"]
    assert set(b.to_dict()) == {"machine", "settings", "results"} and b.growth is None and len(repr(b)) < 200
    assert "reference" in b.table()


def test_what_the_digest_leaves_out_does_not_enter_the_library(paper_input, tmp_path):
    """The scenario (x0, mu0, Sigma0, xe, steps, seed) and dt change no source of the library: only
    the example closed loop main.c, problem.json and the comment on dt in the header."""
    moved = paper_input.replace(x0=np.array([1.0, -1.0]), mu0=np.array([2.0, 2.5]), Sigma0=2.0 * np.eye(2),
                                xe=np.array([1.0, 1.5]), steps=7, seed=3, dt=0.05)
    assert identity.digest(moved) == identity.digest(paper_input)
    a = pacgen.build(paper_input, "rti", tmp_path / "a", compile=False)
    b = pacgen.build(moved, "rti", tmp_path / "b", compile=False)
    assert a.files == b.files

    def text(build, name):
        return [line for line in (build.directory / name).read_text().splitlines() if "Sampling time" not in line]

    differ = [f for f in a.files if text(a, f) != text(b, f)]
    assert differ == ["main.c", "problem.json"]


def test_conformance_takes_the_registry_keywords_and_returns_its_record(tmp_path):
    r = pacgen.conformance(1, steps=3, scale="small", backends="rti", qp="riccati", cache=tmp_path / "cache")
    assert r.problems == 1 and [b["label"] for b in r.backends] == [backends.label("rti", {"qp": "riccati"})]
    assert r.passed is not any(b["fallback_where_reference_solved"] or b["problems_passed"] < 1 for b in r.backends)
    assert r.to_dict()["backends"] == r.backends and len(repr(r)) < 200 and "rti" in r.text()
