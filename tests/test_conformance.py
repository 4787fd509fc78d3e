"""``pacgen conformance`` over the random problem family: bad input, the campaign's arithmetic, and
a CI-sized slice that fails when a backend falls back where IPOPT solved."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pgbuild
import pytest

import pacgen
from pacgen import backends, cli
from pacgen.analysis import conformance
from pacgen.backends.cache import controller_digest
from pacgen.controllers.result import SolveResult
from pacgen.errors import SpecError


@pytest.mark.parametrize("argv, option", [
    (["--problems", "0"], "--problems"),
    (["--seed", "-1"], "--seed"),
    (["--steps", "0"], "--steps"),
    (["--jobs", "0"], "--jobs"),
])
def test_bad_input_exits_2_naming_the_option(argv, option, capsys):
    rc = cli.main(["conformance", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and option in err and "Traceback" not in err, err


def test_unknown_backend_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["conformance", "--backend", "qp"])
    assert exc.value.code == 2 and "--backend" in capsys.readouterr().err


def _outcome(seed, du, ref_solved, fallback, cost, passed, tol=1e-5):
    du = list(du)
    return conformance.ProblemOutcome(seed, None, [conformance.BackendOutcome(
        "nlp", seed, len(du) + fallback, ref_solved, fallback, len(du), sum(d <= tol for d in du), du, cost,
        passed, [{"seed": seed, "step": 3, "status": -15, "reason": "the solver failed", "abs_du": 0.1}]
        if fallback else [], tol, details={"INFEASIBLE": fallback} if fallback else {})])


def test_summary_against_numpy():
    rng = np.random.default_rng(3)
    outs = [_outcome(s, rng.exponential(1e-6, 30), 31, s % 2, 0.01 * s, s % 2 == 0) for s in range(7)]
    b = conformance.summarize_backend("nlp", outs)
    du = np.concatenate([o.backends[0].du_both_solved for o in outs])
    assert b["steps"] == sum(30 + s % 2 for s in range(7))
    assert b["fallback_where_reference_solved"] == 3
    assert b["agree_steps"] == int(np.sum(du <= 1e-5))
    assert b["agree_fraction"] == pytest.approx(np.mean(du <= 1e-5))
    assert b["max_abs_du_p99"] == pytest.approx(np.percentile(du, 99))
    assert b["cost_increase_p95"] == pytest.approx(np.percentile(0.01 * np.arange(7), 95))
    assert b["problems_passed"] == 4
    assert [f["seed"] for f in b["problems_failed"]] == [1, 3, 5]
    assert b["worst"][0]["status"] == -15 and b["worst"][0]["reason"]
    assert b["fallback_details"] == {"INFEASIBLE": 3}


def test_reproduce_commands_name_the_seed_and_backend():
    cmds = conformance.reproduce(17, "rti", 40)
    assert cmds == ["pacgen random-spec --seed 17 --out rand_17.toml",
                    "pacgen validate rand_17.toml --backend rti --steps 40"]


def test_bad_build_timeout_exits_2(capsys):
    rc = cli.main(["conformance", "--build-timeout", "0"])
    assert rc == 2 and "--build-timeout" in capsys.readouterr().err


def test_compile_timeout_stops_the_compiler(tmp_path):
    """A build that runs past its time is stopped, with a reason that says so (no orphan compiler)."""
    import time
    from pathlib import Path

    from pacgen.backends.common import compile_dir
    from pacgen.errors import SolverError

    (tmp_path / "Makefile").write_text("all:\n\techo $$$$ > pid; exec sleep 30\n")
    with pytest.raises(SolverError, match="took longer than 0.5 s"):
        compile_dir(tmp_path, "x", timeout=0.5)
    pid = int((tmp_path / "pid").read_text())
    stat = Path(f"/proc/{pid}/stat")
    for _ in range(100):    # the compiler's process is gone (or a zombie) once compile_dir returns
        if not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] == "Z":
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"the build's process {pid} still runs: an orphan compiler")


def test_reproduce_commands_of_the_small_class():
    assert conformance.reproduce(3, "nlp", 15, "small") == [
        "pacgen random-spec --seed 3 --scale small --out rand_small_3.toml",
        "pacgen validate rand_small_3.toml --backend nlp --steps 15"]


def test_unknown_scale_is_a_spec_error():
    from pacgen.errors import SpecError

    with pytest.raises(SpecError, match="--scale"):
        conformance.run(1, scale="huge")


@pytest.mark.slow
def test_ci_slice_no_backend_falls_back_where_ipopt_solved():
    """12 problems of the small class x 15 steps, both backends (the full campaign, 200 problems of
    the full class x 40 steps, is benchmarks/conformance.py; its table is in docs/conformance.md)."""
    result = conformance.run(12, seed=0, steps=15, jobs=2, scale="small")
    assert result["problems"] == 12
    for b in result["backends"]:
        assert b["steps_reference_solved"] > 0
        assert b["fallback_where_reference_solved"] == 0, (b["backend"], b["worst"])
        assert b["problems_passed"] == 12, (b["backend"], b["problems_failed"])
    nlp = next(b for b in result["backends"] if b["backend"] == "nlp")
    assert nlp["agree_fraction"] >= 0.99, nlp["worst"]
    json.dumps(result)   # the --json output is plain JSON


def test_a_build_failure_is_a_failed_problem_with_its_reason(monkeypatch):
    """A backend that cannot be built counts against the backend, with the compiler's reason."""
    from pacgen import backends
    from pacgen.errors import SolverError

    def broken(*a, **k):
        raise SolverError("compiling x took longer than 1 s (stopped)")

    monkeypatch.setattr(backends, "build", broken)
    out = conformance.check_problem(1, 3, ("nlp",), scale="small")
    (b,) = out.backends
    assert out.discarded is None and not b.passed and b.error
    assert b.fallback_where_reference_solved == b.reference_solved == 3
    assert b.failures[0]["reason"].startswith("build: compiling x took longer")
    s = conformance.summarize_backend("nlp", [out])
    assert s["problems_failed"] == [{"seed": 1, "why": "compiling x took longer than 1 s (stopped)"}]


def test_the_reference_closed_loop_is_computed_once_per_problem_with_a_cache(tmp_path, monkeypatch):
    """With a build cache, a problem's IPOPT closed loop is kept there: a second check of the same
    problem (another variant, or a rerun) takes it from the cache and gives the same outcome; a
    different step count is another entry."""
    from pacgen.analysis import validate

    calls = []
    real = validate.reference_runs

    def counted(problem, steps, seeds, *a, **k):
        calls.append(steps)
        return real(problem, steps, seeds, *a, **k)

    monkeypatch.setattr(validate, "reference_runs", counted)
    first = conformance.check_problem(1, 4, ("rti",), scale="small", cache=tmp_path)
    again = conformance.check_problem(1, 4, ("rti",), scale="small", cache=tmp_path)
    assert calls == [4] and first.discarded is None
    assert json.dumps(dataclasses.asdict(first)) == json.dumps(dataclasses.asdict(again))
    conformance.check_problem(1, 3, ("rti",), scale="small", cache=tmp_path)
    assert calls == [4, 3]
    assert len([p for p in tmp_path.iterdir() if p.name.startswith("reference-")]) == 2


def test_log_keeps_every_outcome_as_it_arrives(tmp_path):
    log = tmp_path / "c.jsonl"
    result = conformance.run(1, seed=0, steps=2, names=("rti",), scale="small", log=log)
    header, *rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert header["campaign"] == {"first_seed": 0, "steps": 2, "scale": "small", "backends": ["rti"],
                                  "build_timeout_s": None, "variants": {"rti": backends.label("rti")},
                                  "options": {"rti": {}}, "pacgen": pacgen.__version__,
                                  "solvers": controller_digest()}
    assert [r["seed"] for r in rows if r["discarded"] is None] == result["seeds"]
    assert rows[-1]["backends"][0]["backend"] == "rti"


def test_read_log_gives_back_the_summary(tmp_path):
    log = tmp_path / "c.jsonl"
    result = conformance.run(1, seed=0, steps=2, names=("rti",), scale="small", log=log)
    kept, discarded = conformance.read_log(log)
    again = conformance.summary(kept, discarded, 0, 2, ["rti"], "small", None, result["wall_s"])
    assert again == result


class _Replayer:
    """A stand-in controller that returns the reference's inputs with chosen statuses."""

    backend, meta = "nlp", {}

    def __init__(self, ref, statuses):
        self.ref, self.statuses, self.k = ref, statuses, 0

    def reset(self):
        self.k = 0

    def solve(self, x, mu, Sigma):
        k, self.k = self.k, self.k + 1
        return SolveResult(u=self.ref.u[k].copy(), status=int(self.statuses[k]), iterations=1,
                           cost=0.0, solve_time_s=0.0)


def test_validate_fails_a_fallback_only_where_the_reference_solved():
    """Where IPOPT fell back too, the backend's fallback with the same input is agreement; a
    fallback where IPOPT solved fails validate and is counted."""
    import dataclasses

    from pacgen.analysis.validate import validate_backend
    noise, ref = pgbuild.reference_run("paper_input")
    problem = pgbuild.problem("paper_input")
    failed_ref = dataclasses.replace(ref, status=np.where(np.arange(ref.status.size) == 3, -5, ref.status))
    statuses = np.where(np.arange(ref.status.size) == 3, -5, 0)
    same = validate_backend(problem, _Replayer(failed_ref, statuses), [(noise, failed_ref)])
    assert same.passed and same.extra["fallback_where_reference_solved"] == 0 and same.statuses["-5"] == 1
    worse = validate_backend(problem, _Replayer(ref, statuses), [(noise, ref)])
    assert not worse.passed and worse.extra["fallback_where_reference_solved"] == 1
    assert "1 fallback(s) where IPOPT solved" in conformance.validate_failure(worse)


@pytest.mark.slow
def test_conformance_on_dask_equals_the_process_pool():
    """--scheduler local:2 runs the same problems as --jobs 2 and gives the same outcomes (wall
    times apart): each problem is drawn and built from its seed alone."""
    def outcome(res):
        return [{k: v for k, v in b.items() if k != "wall_s"} for b in res["backends"]], res["seeds"]

    kw = dict(seed=3, steps=3, names=("nlp",), scale="small")
    dask = conformance.run(2, scheduler="local:2", **kw)
    pool = conformance.run(2, jobs=2, **kw)
    assert outcome(dask) == outcome(pool)


@pytest.mark.parametrize("kw, option", [(dict(scheduler="local:0"), "--scheduler"),
                                        (dict(scheduler="local:2", jobs=2), "--jobs")])
def test_conformance_scheduler_is_checked_before_any_work(kw, option):
    with pytest.raises(SpecError, match=option):
        conformance.run(1, **kw)


def _fake_problem(calls):
    """A stand-in for check_problem (every third seed discarded) that records the seeds it ran."""
    def check(seed, steps, names, build_timeout=None, scale="full", cache=None, options=None):
        calls.append(seed)
        if seed % 3 == 2:
            return conformance.ProblemOutcome(seed, "design: no terminal set")
        outs = [conformance.BackendOutcome(name, seed, steps, steps, 0, steps, steps, [1e-7 * seed] * steps,
                                           0.01 * seed, True, [], 1e-5) for name in names]
        return conformance.ProblemOutcome(seed, None, outs)
    return check


def test_resume_runs_only_the_seeds_the_log_lacks_and_gives_the_same_result(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(conformance, "check_problem", _fake_problem(calls))
    whole = conformance.run(6, seed=0, steps=3, names=("nlp",), scale="small", log=tmp_path / "whole.jsonl")
    assert calls == list(range(0, 8))
    # a campaign stopped after its first four outcomes (settings line + 4 rows)
    lines = (tmp_path / "whole.jsonl").read_text().splitlines()
    (tmp_path / "stopped.jsonl").write_text("\n".join(lines[:5]) + "\n")
    calls.clear()
    again = conformance.run(6, seed=0, steps=3, names=("nlp",), scale="small", log=tmp_path / "stopped.jsonl",
                            resume=True)
    assert calls == list(range(4, 8))
    whole.pop("wall_s"), again.pop("wall_s")
    assert again == whole
    kept, discarded = conformance.read_log(tmp_path / "stopped.jsonl")
    assert [o.seed for o in kept] == whole["seeds"] and len(discarded) == whole["discarded"]


@pytest.mark.parametrize("change, word", [({"steps": 4}, "steps"), ({"scale": "full"}, "scale"),
                                          ({"names": ("rti",)}, "backends"), ({"seed": 1}, "first_seed"),
                                          ({"options": {"nlp": {"solver": backends.get("nlp").variants()[1]}}}, "variants")])
def test_resume_refuses_a_log_of_another_campaign(tmp_path, monkeypatch, change, word):
    monkeypatch.setattr(conformance, "check_problem", _fake_problem([]))
    log = tmp_path / "c.jsonl"
    args = dict(seed=0, steps=3, names=("nlp",), scale="small", log=log)
    conformance.run(2, **args)
    with pytest.raises(SpecError, match=word) as err:
        conformance.run(2, **dict(args, **change), resume=True)
    assert err.value.field == "--resume"


def test_resume_refuses_a_log_of_other_solver_code(tmp_path, monkeypatch):
    """A log records pacgen's version and the digest of its controller code; a resumed campaign whose
    solvers changed since refuses it (its figures would mix two versions), and the log is untouched."""
    monkeypatch.setattr(conformance, "check_problem", _fake_problem([]))
    log = tmp_path / "c.jsonl"
    args = dict(seed=0, steps=3, names=("nlp",), scale="small", log=log)
    conformance.run(2, **args)
    written = conformance.log_settings(log)
    assert written["solvers"] == controller_digest() and written["pacgen"] == pacgen.__version__
    conformance.run(2, **args, resume=True)                   # the same code: resumable
    before = log.read_text()
    monkeypatch.setattr(conformance, "controller_digest", lambda: "0" * 64)
    with pytest.raises(SpecError, match="other solver code") as err:
        conformance.run(2, **args, resume=True)
    assert err.value.field == "--resume" and log.read_text() == before


def test_an_existing_log_needs_resume(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(conformance, "check_problem", _fake_problem([]))
    log = tmp_path / "c.jsonl"
    conformance.run(1, seed=0, steps=3, names=("nlp",), scale="small", log=log)
    before = log.read_text()
    code = cli.main(["conformance", "--problems", "1", "--steps", "3", "--scale", "small", "--backend", "nlp",
                     "--log", str(log), "--quiet"])
    assert code == 2 and "--log" in capsys.readouterr().err and log.read_text() == before
    with pytest.raises(SpecError, match="--log"):
        conformance.run(1, seed=0, steps=3, names=("nlp",), scale="small", resume=True)
