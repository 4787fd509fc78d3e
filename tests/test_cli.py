"""The ``pacgen`` command line, run as a user would: ``python -m pacgen ...`` in a subprocess."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

from pacgen import cli
from pacgen.problem import spec

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def pacgen(*args, cwd=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "pacgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def assert_clean_error(proc, code, *fragments):
    """Exit code, a message on stderr naming the field, and no traceback."""
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    assert proc.stderr.startswith("pacgen ") and "error:" in proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr


def test_examples():
    proc = pacgen("examples")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines if not line.startswith(" ")] == list(spec.BUILTIN)
    assert {"paper_input", "paper_state"} <= set(spec.BUILTIN)
    words = proc.stdout.split()
    for name in spec.BUILTIN:   # the whole leading comment of each spec, not its first line only
        header = []
        for line in spec.builtin_text(name).splitlines():
            if not line.startswith("#"):
                break
            header += line.lstrip("# ").split()
        header = header[3:] if header[:3] == ["pacgen", "problem", "spec:"] else header
        start = words.index(name) + 1
        assert len(header) > 5 and words[start:start + len(header)] == header, name


def test_init_then_simulate(tmp_path):
    path = tmp_path / "mine.toml"
    proc = pacgen("init", path)
    assert proc.returncode == 0, proc.stderr
    assert path.read_text() == spec.template()
    assert "#" in path.read_text()  # commented
    spec.load(path)  # a valid spec
    assert_clean_error(pacgen("init", path), 2, "exists", "--force")
    assert pacgen("init", path, "--force").returncode == 0
    out = tmp_path / "run.npz"
    proc = pacgen("simulate", path, "--steps", "6", "--seed", "3", "--save", out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("my_problem: 6 steps, seed 3")
    with np.load(out) as data:
        assert data["x"].shape == (7, 2) and data["u"].shape == (6, 2)


def test_simulate_json_default_example(runs):
    proc = pacgen("simulate", "--json")  # SPEC defaults to paper_input, 40 steps
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("x", "u", "mu", "Sigma", "status", "solve_time_s", "violations"):
        assert key in out, key
    assert np.shape(out["x"]) == (41, 2) and np.shape(out["u"]) == (40, 2)
    assert np.shape(out["mu"]) == (41, 2) and np.shape(out["Sigma"]) == (41, 2, 2)
    assert len(out["status"]) == len(out["solve_time_s"]) == 40
    assert isinstance(out["violations"], int) and out["violations"] == 0
    assert all(s == 0 for s in out["status"])
    assert out["status_messages"] == {"0": "success"}   # each status that occurred, with its message
    # the same run as in-process (seed 0 from the spec)
    tr = runs.get("input", 0)
    np.testing.assert_allclose(out["x"], tr.x, atol=1e-8)
    np.testing.assert_allclose(out["Sigma"], tr.Sigma, atol=1e-10)
    assert all(np.isfinite(t) and t > 0 for t in out["solve_time_s"])


def test_simulate_plot_without_region(tmp_path):
    png = tmp_path / "fig.png"
    proc = pacgen("simulate", "paper_state", "--steps", "8", "--plot", png, "--no-region")
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    assert f"plot written to {png}" in proc.stdout


@pytest.fixture(scope="module", autouse=True)
def region_plot(tmp_path_factory):
    """The default --plot also draws the Fig. 2 feasibility region (625 OCP solves, several seconds):
    started in the background when this module starts so that it overlaps the other CLI tests."""
    png = tmp_path_factory.mktemp("region") / "fig.png"
    proc = subprocess.Popen([sys.executable, "-m", "pacgen", "simulate", "paper_input", "--steps", "8",
                             "--x0", "0", "0", "--x0", "-2", "1", "--plot", str(png)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield proc, png
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def test_simulate_plot_with_region_and_several_starts(region_plot):
    proc, png = region_plot
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    assert f"plot written to {png}" in stdout


def test_bad_spec_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(spec.builtin_text("paper_input").replace("epsilon = 0.05", "epsilon = 0.7", 1))
    assert_clean_error(pacgen("simulate", bad), 2, "chance_constraints[0].epsilon", "(0, 0.5)")
    bad.write_text(spec.builtin_text("paper_input").replace('"0.5*(1 - beta*u[1])"', '"0.5*(1 - bta*u[1])"', 1))
    assert_clean_error(pacgen("simulate", bad), 2, "environment.D[0][0]", "unknown name 'bta'")


@pytest.mark.parametrize("args,fragments", [
    (("simulate", "no_such_spec"), ("SPEC", "neither a TOML file nor a built-in")),
    (("simulate", "paper_input", "--x0", "1", "2", "3"), ("--x0", "needs 2 numbers")),
])
def test_bad_arguments_exit_2(args, fragments):
    assert_clean_error(pacgen(*args), 2, *fragments)


def test_kalman_without_process_noise_exits_2(tmp_path):
    text = spec.builtin_text("paper_input")
    text = text.replace('gain = "luenberger"', 'gain = "kalman"').replace("L = [[-0.45, 0.0], [0.0, -0.45]]", "")
    path = tmp_path / "kalman.toml"
    path.write_text(text)
    spec.load(path)  # valid as a spec; the missing steady state shows when Sigma^r is needed
    assert_clean_error(pacgen("simulate", path, "--steps", "2"), 2, "estimator.gain", "no stabilizing")


def test_usage_error():
    proc = pacgen("frobnicate")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "usage" in proc.stderr


# ----------------------------------------------------------------------------- what a user reads

def test_version():
    from pacgen.version import __version__

    proc = pacgen("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"pacgen {__version__}", proc


HEAVY = ("numpy", "scipy", "casadi", "matplotlib", "cffi")


@pytest.mark.parametrize("args", [["--version"], ["--help"], [], ["frobnicate"]])
def test_the_command_list_and_version_import_no_numerical_library(args):
    """``pacgen``, ``--help`` and ``--version`` come from pacgen.cli.commands alone: no command's
    module, so none of numpy, scipy, CasADi (what makes them answer at once)."""
    code = ("import sys\nfrom pacgen import cli\ntry:\n    cli.main(%r)\nexcept SystemExit:\n    pass\n"
            "print('LOADED', sorted({m.split('.')[0] for m in sys.modules} & set(%r)))" % (args, HEAVY))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout.splitlines()[-1] == "LOADED []", proc.stdout


def test_every_command_of_the_list_is_registered_by_its_module_with_its_help():
    from pacgen.cli import commands

    full = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert list(full.choices) == list(commands.COMMANDS)
    helps = {a.dest: a.help for a in full._choices_actions}
    assert helps == {name: text for name, (_, text) in commands.COMMANDS.items()}
    for name in commands.COMMANDS:      # one command's parser alone: the same options as in the full one
        one = next(a for a in cli.build_parser(name)._actions if a.dest == "command").choices[name]
        assert [a.option_strings for a in one._actions] == [a.option_strings for a in full.choices[name]._actions]


def test_pacgen_alone_lists_every_command_on_one_line():
    proc = pacgen()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    listed = [line.split()[0] for line in proc.stdout.splitlines() if line.startswith("  ")]
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert listed == list(sub.choices), proc.stdout
    for line in proc.stdout.splitlines():
        if line.startswith("  "):
            assert len(line.split()) > 2, line      # the command and its one-line help


def _subcommands():
    parser = cli.build_parser()
    return next(a for a in parser._actions if a.dest == "command").choices


def test_every_stated_default_is_the_one_the_code_uses():
    """An option with a default says it, from the value argparse (and so the code) uses."""
    wrong = []
    for name, p in _subcommands().items():
        for a in p._actions:
            d = a.default[0] if isinstance(a.default, list) and len(a.default) == 1 else a.default
            if d is None or isinstance(d, bool) or d == argparse.SUPPRESS or not a.option_strings and a.dest != "spec":
                continue
            if f"default {d}" not in (a.help or ""):
                wrong.append((name, a.option_strings or a.dest, d, a.help))
    assert wrong == []


def test_budget_and_backend_option_defaults_in_help_are_the_code_constants():
    from pacgen.backends import nlp, rti

    for command in ("build", "validate", "target-test"):
        help_text = {tuple(a.option_strings): a.help for a in _subcommands()[command]._actions}
        budget = help_text[("--budget",)]
        for name, stack, unit in (("nlp", "stage", "interior-point iterations of the QP core"),
                                  ("nlp", "sqpmethod", "KKT factorizations of the QP solver"),
                                  ("rti", "riccati", "interior-point iterations of the QP core"),
                                  ("rti", "osqp", "ADMM iterations")):
            default = (nlp if name == "nlp" else rti).BUDGETS[stack]
            assert f"{name} ({stack}), {unit} (default {default})" in budget, budget
        assert help_text[("--rti-iterations",)].endswith(f"(default {rti.DEFAULTS['iterations']})")
        assert help_text[("--rti-startup-iterations",)].endswith(f"(default {rti.DEFAULTS['startup_iterations']})")
        assert help_text[("--rti-admm-cap",)].endswith(f"(default {rti.DEFAULTS['rti_max_iter']})")
        assert help_text[("--rti-startup-tol",)].endswith(f"(default {rti.DEFAULTS['startup_tol']:g})")


@pytest.mark.parametrize("option", ["--budget", "--rti-iterations", "--rti-admm-cap"])
def test_backend_option_below_one_is_named(option, capsys):
    assert cli.main(["build", "paper_input", "--backend", "rti", option, "0", "--out", "/nonexistent-never"]) == 2
    err = capsys.readouterr().err
    assert f"{option}: must be a positive integer, got 0" in err, err


@pytest.fixture()
def a_file(tmp_path):
    f = tmp_path / "FILE"
    f.write_text("not a folder")
    return f


@pytest.mark.parametrize("args,option", [
    (("build", "paper_input", "--out", "{file}/x"), "--out"),
    (("build", "paper_input", "--out", "/proc/pacgen-cannot-be-here"), "--out"),
    (("report", "paper_input", "--out", "{file}/x"), "--out"),
    (("target-test", "paper_input", "--keep", "{file}/x"), "--keep"),
    (("simulate", "paper_input", "--plot", "{file}/x.png"), "--plot"),
    (("simulate", "paper_input", "--plot", "{missing}/x.png"), "--plot"),
    (("simulate", "paper_input", "--save", "{file}/x.npz"), "--save"),
    (("simulate", "paper_input", "--save", "{folder}"), "--save"),
    (("bench", "paper_input", "--plot", "{file}/x.png"), "--plot"),
    (("montecarlo", "paper_input", "--plot", "{file}/x.png"), "--plot"),
    (("sweep", "paper_input", "--set", "cost.S=1,2", "--runs", "2", "--plot", "{file}/x.png"), "--plot"),
    (("conformance", "--log", "{file}/x.jsonl"), "--log"),
    (("random-spec", "--seed", "1", "--out", "{file}/x.toml"), "--out"),
])
def test_unwritable_output_fails_before_any_work(args, option, a_file, tmp_path, capsys, monkeypatch):
    """The path is checked before the spec is even read: exit 2, the option and the path named, and
    none of the work's entry points (reading a spec, drawing a problem, building, a campaign) ran."""
    from pacgen import backends, family
    from pacgen.analysis import conformance
    from pacgen.problem import spec as spec_module

    def work(*_, **__):
        raise AssertionError("the command started its work before checking the output path")

    for owner, name in ((spec_module, "load"), (family, "draw"), (family, "keep"), (backends, "build"),
                        (conformance, "run")):
        monkeypatch.setattr(owner, name, work)
    args = [a.format(file=a_file, missing=tmp_path / "missing", folder=tmp_path) for a in args]
    rc = cli.main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith(f"pacgen {args[0]}: error: {option}: "), err
    assert args[args.index(option) + 1] in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"], "nothing may be written"


def test_simulate_lists_the_steps_that_fell_back(capsys):
    """From x0 = (10, 10) the OCP (8) of paper_input is infeasible: every step falls back, and the
    output says which steps, with the status and the solver's reason in words."""
    from pacgen.controllers import status as st

    rc = cli.main(["simulate", "paper_input", "--steps", "3", "--x0", "10", "10"])
    out = capsys.readouterr().out
    assert rc == 1, out        # every step fell back
    assert "statuses 3 x SOLVER_FAILED+TERMINAL (-15)" in out, out
    assert "3 step(s) fell back:" in out
    assert f"steps 0-2: SOLVER_FAILED+TERMINAL (-15), INFEASIBLE: {st.detail_message(st.DETAIL_INFEASIBLE)}" in out, out
    assert f"(-15: {st.message(-15)})" in out
    assert "{" not in out, "no Python dict reprs"


def test_status_counts_in_words():
    from pacgen.controllers import status as st

    assert st.counts_text({"-5": 5, "0": 25}) == "25 x OK, 5 x SOLVER_FAILED (-5)"
    assert st.counts_text([0, 1, -15, 0]) == "2 x OK, 1 x ITERATION_LIMIT (1), 1 x SOLVER_FAILED+TERMINAL (-15)"
    assert st.counts_text({}) == "none"
    for code in (0, 1, 2, -1, -2, -3, -4, -5, -6, -11, -15):
        assert st.name(code) != "UNKNOWN" and st.message(code) != "unknown status", code


@pytest.mark.parametrize("edit,fragments", [
    (lambda t: t.replace("A = [[1.0, 1.0], [0.0, 1.0]]", "A = [[1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]", 1),
     ("system.A: must have shape (2, 2), got (3, 2) (nx = 2 from system.B)",)),
    (lambda t: t.replace("x0 = [0.0, 0.0]", "x0 = [0.0, 0.0, 0.0]"),
     ("simulation.x0: must be a vector of length 2, got shape (3,) (nx = 2 from system.A)",)),
    (lambda t: t.replace("h_s = [1.0, 0.0]", "h_s = [1.0, 0.0, 2.0]", 1),
     ("chance_constraints[0].h_s: must be a vector of length 2, got shape (3,) (nx = 2 from system.A)",)),
    (lambda t: t.replace("horizon = 10 ", "horizon = 0 ", 1), ("horizon: must be a positive integer, got 0",)),
    (lambda t: t.replace("horizon = 10 ", "horizon = 100000 ", 1), ("horizon: must be at most 1000, got 100000",)),
])
def test_shape_error_names_where_the_dimension_came_from(edit, fragments, tmp_path):
    text = spec.builtin_text("paper_input")
    path = tmp_path / "bad.toml"
    path.write_text(edit(text))
    assert path.read_text() != text, "the edit must apply"
    assert_clean_error(pacgen("design", path), 2, *fragments)
