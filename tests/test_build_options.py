"""One set of build options in every command that builds or runs a controller, the variant named
in every record, and exit codes that mean what they say: a failed quick validation in ``build``,
a failed section of ``report``, a Monte Carlo campaign with too many fallback steps.

The parser tests only parse (no build); the command-line tests run ``python -m pacgen`` as a user
would, with the cheapest settings that still reach the verdict."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from pacgen import backends, cli
from pacgen.analysis import conformance, mc_report
from pacgen.analysis import statistics as S
from pacgen.cli import common
from pacgen.controllers import status as st
from pacgen.errors import SpecError
from pacgen.problem import spec

REQUIRED = {"sweep": ["--set", "horizon=5"]}   # a command's own required options
NO_SPEC = ("conformance",)                       # it draws its problems from the family


def pacgen(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "pacgen", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def subparsers() -> dict:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name.replace("-", "_"): p for name, p in sub.choices.items()}


def registry_options() -> list:
    """(backend, flag, key, a valid value other than the default) of every build option of the registry."""
    out = [(b.name, "--budget", "budget", 7) for b in backends.REGISTRY.values()]
    for b in backends.REGISTRY.values():
        for o in b.cli_options:
            if o.kind == "choice":
                value = next(c for c in o.choices if c != b.default(o.key))
            else:
                value = 0.25 if o.kind == "fraction" else 3
            out.append((b.name, o.flag, o.key, value))
    return out


def test_every_command_that_picks_a_controller_is_a_controller_command():
    """A command with --backend (it builds or runs a controller) takes the build options too."""
    parsers = subparsers()
    assert set(cli.CONTROLLER_COMMANDS) <= set(cli.MODULES) and set(parsers) == {
        name.replace("-", "_") for name in cli.COMMANDS}
    for name in parsers:
        flags = {f for a in parsers[name]._actions for f in a.option_strings}
        if "--backend" in flags:
            assert name in cli.CONTROLLER_COMMANDS, name


@pytest.mark.parametrize("command", cli.CONTROLLER_COMMANDS)
def test_every_controller_command_accepts_every_build_option_of_the_registry(command):
    parser = subparsers()[command]
    for backend, flag, key, value in registry_options():
        spec_arg = [] if command in NO_SPEC else ["paper_input"]
        args = parser.parse_args([*spec_arg, *REQUIRED.get(command, []), flag, str(value)])
        assert common.backend_options(backend, args) == {key: value}, (command, flag)
        other = [b for b in backends.NAMES if b != backend]
        if flag != "--budget":          # an option of one backend is not another's
            assert all(common.backend_options(b, args) is None for b in other)
        assert common.backend_options(backends.REFERENCE, args) is None


@pytest.mark.parametrize("command", [c for c in cli.CONTROLLER_COMMANDS if c != "bench"])
def test_a_second_variant_value_is_refused_naming_the_option(command, capsys):
    """Only bench compares variants: elsewhere two values of --solver exit 2 naming it, before any work."""
    b = backends.get("nlp")
    flag = next(o.flag for o in b.cli_options if o.key == b.variant_key)
    args = [command.replace("_", "-")] + ([] if command in NO_SPEC else ["paper_input"])
    args += ["--quiet"] if command == "report" else ["--backend", "nlp"]
    args += REQUIRED.get(command, [])
    assert cli.main([*args, flag, *b.variants()]) == 2
    err = capsys.readouterr().err
    assert flag in err and "bench" in err and "Traceback" not in err


@pytest.mark.parametrize("argv, flag", [
    (["montecarlo", "paper_input", "--backend", "rti", "--solver", "stage"], "--solver"),
    (["build", "paper_input", "--backend", "nlp", "--rti-iterations", "3"], "--rti-iterations"),
    (["validate", "paper_input", "--backend", "nlp", "--qp", "osqp"], "--qp"),
    (["montecarlo", "paper_input", "--backend", "reference", "--budget", "5"], "--budget"),
    (["bench", "paper_input", "--backend", "reference", "nlp", "--qp", "osqp", "riccati"], "--qp")])
def test_an_option_of_a_backend_the_command_does_not_run_is_refused(argv, flag, capsys):
    """Not silently ignored: exit 2 naming the flag, before any work."""
    assert cli.main([*argv, "--quiet"] if argv[0] in ("montecarlo", "bench") else argv) == 2
    err = capsys.readouterr().err
    assert f"{flag}:" in err and "Traceback" not in err


def test_bench_takes_the_variants_of_one_backend_side_by_side():
    parser = subparsers()["bench"]
    nlp, rti = backends.get("nlp"), backends.get("rti")
    solver = next(o.flag for o in nlp.cli_options if o.key == nlp.variant_key)
    qp = next(o.flag for o in rti.cli_options if o.key == rti.variant_key)
    args = parser.parse_args(["paper_input", solver, *nlp.variants(), qp, rti.variants()[0], "--budget", "9"])
    variants = common.backend_variants("nlp", args)
    assert [nlp.variant(v) for v in variants] == list(nlp.variants())
    assert all(v["budget"] == 9 for v in variants)
    assert [rti.label(v) for v in common.backend_variants("rti", args)] == [rti.label()]
    assert common.backend_variants(backends.REFERENCE, args) == [None]
    with pytest.raises(SpecError, match=solver):
        common.backend_variants("nlp", parser.parse_args([solver, nlp.variants()[0], nlp.variants()[0]]))
    with pytest.raises(SpecError, match=solver):
        common.backend_variants("nlp", parser.parse_args([solver, "ipopt"]))


def test_bench_times_two_nlp_variants_side_by_side(capsys):
    """Both solvers of nlp in one run, each row and the table named by its label."""
    nlp = backends.get("nlp")
    code = cli.main(["bench", "paper_input", "--backend", "nlp", "--solver", *nlp.variants(), "--steps", "3",
                     "--repeat", "1", "--warmup", "0", "--cores", "all", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    labels = [r["label"] for r in out["results"]]
    assert labels == [nlp.label({"solver": v}) for v in nlp.variants()]
    assert [r["variant"] for r in out["results"]] == list(nlp.variants())
    assert [v["label"] for v in out["settings"]["variants"]] == labels
    from pacgen.analysis import bench

    text = bench.table(out)
    assert all(label in text for label in labels)


def test_conformance_reproduces_with_the_build_options():
    flags = backends.get("rti").flags({"qp": "osqp", "budget": 50})
    assert flags == " --budget 50 --qp osqp"
    cmd = conformance.reproduce(3, "rti", 40, "small", {"qp": "osqp", "budget": 50})[1]
    assert cmd.startswith("pacgen validate ") and cmd.endswith("--backend rti --budget 50 --qp osqp --steps 40")


# ----------------------------------------------------------------------------- Monte Carlo: fallbacks

def _campaign(max_fallback=None):
    """100 runs x 10 steps: 20 runs fall back at step 5 (shifted plan), 10 of them again at step 6
    (terminal controller); 30 other runs drop the terminal set at steps 1-2."""
    runs, steps = 100, 10
    status = np.zeros((runs, steps), int)
    status[:20, 5] = st.SOLVER_FAILED
    status[:10, 6] = st.SOLVER_FAILED + st.TERMINAL_OFFSET
    status[50:80, 1:3] = st.TERMINAL_RELAXED
    detail = np.where(status < 0, st.DETAIL_INFEASIBLE, st.DETAIL_NONE)
    s = S.summarize(np.zeros((runs, steps + 1, 1), bool), 0.1, status, detail=detail, backend="rti")
    s.max_fallback = max_fallback
    return s


def test_coverage_counts_fallback_and_terminal_dropped_steps_and_runs():
    c = _campaign().coverage
    assert (c["fallback_steps"], c["fallback_runs"], c["terminal_controller_steps"]) == (30, 20, 10)
    assert (c["terminal_dropped_steps"], c["terminal_dropped_runs"], c["uncovered_runs"]) == (60, 30, 50)
    assert c["covered"] is False
    clean = S.summarize(np.zeros((5, 4, 1), bool), 0.1, np.zeros((5, 3), int))
    assert clean.coverage["covered"] is True and clean.coverage["uncovered_runs"] == 0


def test_max_fallback_fails_a_campaign_the_chance_constraints_pass():
    share = 30 / 1000
    for limit, passed in ((None, True), (1.0, True), (share, True), (share / 2, False), (0.0, False)):
        s = _campaign(limit)
        assert s.verdict.outcome == S.NOT_SHOWN                  # the per-cell verdict is untouched
        assert s.passed is passed and s.fallback_passed is passed, limit
        d = s.to_dict(per_step=False)
        assert d["passed"] is passed and d["fallback_check"] == {"max_fallback": limit, "steps_share": share,
                                                                 "passed": passed}
    text = mc_report.text_report(spec.load("paper_input"), _campaign(0.01))
    assert "FALLBACK CHECK FAILED: 3.00 % of the steps fell back" in text
    assert "does NOT cover 30 fallback steps in 20 runs" in text and "60 steps in 30 runs that dropped" in text
    assert "50 of 100 runs are not covered" in text
    assert "Fallback check: 3.00 %" in mc_report.text_report(spec.load("paper_input"), _campaign(0.05))


def test_cli_montecarlo_shows_fallbacks_and_max_fallback_decides_the_exit_code(tmp_path):
    """rti with a budget too small to solve: it falls back, the text and the JSON count the
    fallback and terminal-set-dropped steps, and --max-fallback alone turns that into exit 1."""
    common_args = ["montecarlo", "paper_input", "--backend", "rti", "--budget", "2", "--runs", "16", "--steps",
                   "6", "--jobs", "1", "--quiet"]
    proc = pacgen(*common_args)
    assert proc.returncode == 1, proc.stderr
    assert "FALLBACK CHECK FAILED" in proc.stdout and "CERTIFICATE:" in proc.stdout
    assert re.search(r"does NOT cover [\d,]+ fallback steps in [\d,]+ runs", proc.stdout)
    assert re.search(r"[\d,]+ steps in [\d,]+ runs that dropped the terminal set", proc.stdout)
    assert f"controller {backends.label('rti')}" in proc.stdout
    proc = pacgen(*common_args, "--json", "--max-fallback", "1")
    out = json.loads(proc.stdout)
    c = out["certificate_coverage"]
    assert c["fallback_steps"] == out["fallback_steps"] > 0 and c["covered"] is False
    assert set(c) >= {"terminal_dropped_runs", "terminal_dropped_steps", "uncovered_runs"}
    assert out["fallback_check"]["passed"] is True and out["label"] == backends.label("rti")
    assert proc.returncode == (1 if out["verdict"] == S.VIOLATED else 0)
    assert out["fallback_check"]["steps_share"] > S.MAX_FALLBACK       # the default would have failed it


def test_cli_max_fallback_out_of_range_is_named(capsys):
    assert cli.main(["montecarlo", "--backend", "reference", "--quiet", "--max-fallback", "1.5"]) == 2
    assert "--max-fallback" in capsys.readouterr().err


# ----------------------------------------------------------------------------- build

def test_build_exits_1_when_its_quick_validation_fails_and_keeps_the_library(tmp_path):
    proc = pacgen("build", "paper_input", "--backend", "nlp", "--budget", "1", "--out", tmp_path)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert "FAIL" in proc.stdout and "Traceback" not in proc.stderr
    lib = tmp_path / "paper_input_nlp" / "libpaper_input_nlp.a"
    assert lib.is_file()
    assert "the library stays in" in proc.stderr and "--no-validate" in proc.stderr
    assert "pacgen validate paper_input --backend nlp --budget 1" in proc.stderr
