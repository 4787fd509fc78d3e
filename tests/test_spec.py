"""Problem specification and the restricted expression parser for C^e, D^e (19b)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import base_dict

from pacgen.errors import SpecError
from pacgen.model import Model
from pacgen.problem import expr, spec

# ----------------------------------------------------------------------------- loading

def test_builtins_load_and_are_frozen(paper_input, paper_state):
    assert {"paper_input", "paper_state"} <= set(spec.BUILTIN)
    for name in spec.BUILTIN:  # every shipped example is a valid spec named after its file
        assert spec.load(name).name == name
    p = paper_input
    assert (p.name, p.horizon, p.nx, p.nu, p.ne, p.nye, p.nc) == ("paper_input", 10, 2, 2, 2, 2, 2)
    assert (paper_state.nx, paper_state.nu) == (2, 1)  # Section V: perception input removed
    assert p.options["tightening"] == "predicted"  # the paper's (8g) is the default
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.horizon = 3
    with pytest.raises(ValueError):
        p.A[0, 0] = 5.0  # arrays are read-only
    np.testing.assert_array_equal(p.A, [[1, 1], [0, 1]])
    np.testing.assert_array_equal(p.B, [[0.5, 0], [1, 0]])


def test_load_from_file_equals_builtin(tmp_path, paper_input):
    path = tmp_path / "p.toml"
    path.write_text(spec.builtin_text("paper_input"))
    q = spec.load(path)
    for f in dataclasses.fields(q):
        a, b = getattr(q, f.name), getattr(paper_input, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, f.name


def test_load_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(SpecError) as exc:
        spec.load(tmp_path / "nope.toml")
    assert exc.value.field == "SPEC"
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(SpecError, match="not valid TOML"):
        spec.load(bad)


def test_replace_revalidates(paper_input):
    q = paper_input.replace(horizon=5)
    assert q.horizon == 5 and paper_input.horizon == 10
    with pytest.raises(SpecError) as exc:
        paper_input.replace(horizon=0)
    assert exc.value.field == "horizon"


def test_python_callable_sensing_equals_string_form(paper_input):
    """The model can be written in Python: D^e of (19b) as a callable of CasADi symbols."""
    d = base_dict()
    beta = d["parameters"]["beta"]
    d["environment"]["D"] = lambda x, u, xe: 0.5 * (1 - beta * u[1]) * ca.DM.eye(2)
    d["environment"]["C"] = lambda x, u, xe: ca.DM.eye(2)
    q = spec.from_dict(d)
    xs, us, xes = [0.3, -1.0], [1.2, 0.7], [3.0, 3.5]
    for a, b in zip(Model(q).sensing_np(xs, us, xes), Model(paper_input).sensing_np(xs, us, xes)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    del d["estimator"]["Sigma_y"]
    with pytest.raises(SpecError) as exc:
        spec.from_dict(d)
    assert exc.value.field == "estimator.Sigma_y"


# ----------------------------------------------------------------------------- bad specs

def _set(path, value):
    """A mutation that sets d[path...] = value (path items are keys or list indices)."""
    def mutate(d):
        target = d
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return mutate


def _delete(path):
    def mutate(d):
        target = d
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
    return mutate


BAD = [
    # wrong shapes
    ("A-not-square", _set(("system", "A"), [[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]), "system.A", "shape"),
    ("B-rows", _set(("system", "B"), [[0.5, 0.0], [1.0, 0.0], [0.0, 0.0]]), "system.B", "shape"),
    ("E-cols", _set(("system", "E"), [[1.0, 0.0, 0.0]]), "system.E", "columns"),
    ("x_min-length", _set(("system", "x_min"), [-10.0]), "system.x_min", "length"),
    ("A-ragged", _set(("system", "A"), [[1.0, 1.0], [0.0]]), "system.A", "matrix"),
    ("Ae-not-square", _set(("environment", "A"), [[1.0, 0.0]]), "environment.A", "shape"),
    ("C-shape", _set(("environment", "C"), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "environment.C", "shape"),
    ("D-shape", _set(("environment", "D"), [[0.5], [0.5]]), "environment.D", "shape"),
    ("L-shape", _set(("estimator", "L"), [[-0.45, 0.0]]), "estimator.L", "shape"),
    ("h_s-length", _set(("chance_constraints", 0, "h_s"), [1.0, 0.0, 0.0]), "chance_constraints[0].h_s", "length"),
    ("h_e-length", _set(("chance_constraints", 1, "h_e"), [-1.0]), "chance_constraints[1].h_e", "length"),
    ("Q-shape", _set(("cost", "Q"), [[0.1]]), "cost.Q", "shape"),
    ("R-shape", _set(("cost", "R"), [[0.1, 0.0, 0.0]] * 3), "cost.R", "shape"),
    ("ref-x-length", _set(("reference", "x"), [2.0, 0.0, 0.0]), "reference.x", "length"),
    ("Sigma0-shape", _set(("simulation", "Sigma0"), [[4.0]]), "simulation.Sigma0", "shape"),
    ("mu0-length", _set(("simulation", "mu0"), [3.2]), "simulation.mu0", "length"),
    ("A-tall", _set(("system", "A"), [[1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]), "system.A", "shape"),
    ("Sigma_zeta-size", _set(("environment", "Sigma_zeta"), [[1.0]]), "environment.mu_zeta", "length"),
    # unknown keys, top level and nested
    ("unknown-top", _set(("horizn",), 10), "horizn", "unknown key"),
    ("unknown-system", _set(("system", "Aa"), [[1.0]]), "system.Aa", "unknown key"),
    ("unknown-cost", _set(("cost", "q"), 1.0), "cost.q", "unknown key"),
    ("unknown-options", _set(("options", "tighten"), "causal"), "options.tighten", "unknown key"),
    ("unknown-chance", _set(("chance_constraints", 1, "eps"), 0.1), "chance_constraints[1].eps", "unknown key"),
    ("unknown-simulation", _set(("simulation", "x_0"), [0.0, 0.0]), "simulation.x_0", "unknown key"),
    # non-symmetric and non-PSD covariances
    ("Sigma_zeta-asym", _set(("environment", "Sigma_zeta"), [[1.0, 0.5], [0.0, 1.0]]),
     "environment.Sigma_zeta", "symmetric"),
    ("Sigma_psi-asym", _set(("environment", "Sigma_psi"), [[1.0, 0.0], [0.2, 1.0]]),
     "environment.Sigma_psi", "symmetric"),
    ("Sigma0-asym", _set(("simulation", "Sigma0"), [[4.0, 1.0], [0.0, 4.0]]), "simulation.Sigma0", "symmetric"),
    ("Sigma_y-asym", _set(("estimator", "Sigma_y"), [[0.0, 0.1], [0.0, 0.0]]), "estimator.Sigma_y", "symmetric"),
    ("Sigma_zeta-indef", _set(("environment", "Sigma_zeta"), [[1.0, 2.0], [2.0, 1.0]]),
     "environment.Sigma_zeta", "positive semidefinite"),
    ("Sigma_psi-neg", _set(("environment", "Sigma_psi"), [[1.0, 0.0], [0.0, -1e-3]]),
     "environment.Sigma_psi", "positive semidefinite"),
    ("Sigma0-indef", _set(("simulation", "Sigma0"), [[1.0, 3.0], [3.0, 1.0]]),
     "simulation.Sigma0", "positive semidefinite"),
    ("Sigma_y-neg", _set(("estimator", "Sigma_y"), [[-0.1, 0.0], [0.0, 0.0]]),
     "estimator.Sigma_y", "positive semidefinite"),
    ("Q-indef", _set(("cost", "Q"), [[0.1, 0.0], [0.0, -0.01]]), "cost.Q", "positive definite"),
    # epsilon outside (0, 0.5)
    ("eps-zero", _set(("chance_constraints", 0, "epsilon"), 0.0), "chance_constraints[0].epsilon", "(0, 0.5)"),
    ("eps-half", _set(("chance_constraints", 1, "epsilon"), 0.5), "chance_constraints[1].epsilon", "(0, 0.5)"),
    ("eps-neg", _set(("chance_constraints", 0, "epsilon"), -0.05), "chance_constraints[0].epsilon", "(0, 0.5)"),
    ("eps-big", _set(("chance_constraints", 1, "epsilon"), 0.95), "chance_constraints[1].epsilon", "(0, 0.5)"),
    ("eps-string", _set(("chance_constraints", 0, "epsilon"), "5%"), "chance_constraints[0].epsilon", "number"),
    # reference not a steady state: A r^x + B r^u != r^x (11a)
    ("ref-moving", _set(("reference", "x"), [2.0, 1.0]), "reference.x", "steady state"),
    ("ref-pushing", _set(("reference", "u"), [0.5, 0.0]), "reference.x", "steady state"),
    # expressions: unknown name, unknown function, disallowed syntax
    ("expr-unknown-name", _set(("environment", "D", 0, 0), "0.5*(1 - gamma*u[1])"),
     "environment.D[0][0]", "unknown name 'gamma'"),
    ("expr-unknown-function", _set(("environment", "D", 1, 1), "0.5*floor(u[1])"),
     "environment.D[1][1]", "unknown function 'floor'"),
    ("expr-import", _set(("environment", "C", 0, 1), "__import__('os')"),
     "environment.C[0][1]", "unknown function '__import__'"),
    ("expr-index-range", _set(("environment", "D", 0, 0), "u[2]"), "environment.D[0][0]", "out of range"),
    ("expr-syntax", _set(("environment", "D", 0, 0), "0.5*(1 - "), "environment.D[0][0]", "cannot parse"),
    # a diagonal D^e holds standard deviations (19b): none negative
    ("D-negative-expression", _set(("environment", "D", 1, 1), "-0.5*(1 - beta*u[1])"),
     "environment.D[1][1]", "standard deviation"),
    ("D-negative-number", _set(("environment", "D", 0, 0), -0.3), "environment.D[0][0]", "must not be negative"),
    # names that are not C identifiers ([a-z][a-z0-9_]*, the C symbol prefix)
    ("name-upper", _set(("name",), "Paper"), "name", "C identifier"),
    ("name-digit", _set(("name",), "1paper"), "name", "C identifier"),
    ("name-dash", _set(("name",), "paper-input"), "name", "C identifier"),
    ("name-space", _set(("name",), "paper input"), "name", "C identifier"),
    ("name-empty", _set(("name",), ""), "name", "C identifier"),
    ("name-not-string", _set(("name",), 3), "name", "C identifier"),
    ("param-not-identifier", _set(("parameters", "2beta"), 1.0), "parameters.2beta", "identifier"),
    ("param-shadows-x", _set(("parameters", "x"), 1.0), "parameters.x", "identifier"),
    # other fields
    ("missing-system", _delete(("system",)), "system", "missing"),
    ("no-chance-constraints", _set(("chance_constraints",), []), "chance_constraints", "at least one"),
    ("luenberger-without-L", _delete(("estimator", "L")), "estimator.L", "required"),
    ("kalman-with-L", _set(("estimator", "gain"), "kalman"), "estimator.L", "omitted"),
    ("gain-unknown", _set(("estimator", "gain"), "ukf"), "estimator.gain", "luenberger"),
    ("tightening-unknown", _set(("options", "tightening"), "robust"), "options.tightening", "causal"),
    ("design-boxes-zero", _set(("options", "design_boxes"), 0), "options.design_boxes", "positive integer"),
    ("design-boxes-float", _set(("options", "design_boxes"), 1e5), "options.design_boxes", "positive integer"),
    ("design-boxes-bool", _set(("options", "design_boxes"), True), "options.design_boxes", "positive integer"),
    ("design-sigmas-zero", _set(("options", "design_sigmas"), 0.0), "options.design_sigmas", "positive"),
    ("design-sigmas-string", _set(("options", "design_sigmas"), "3"), "options.design_sigmas", "positive"),
    ("horizon-zero", _set(("horizon",), 0), "horizon", "positive"),
    ("horizon-float", _set(("horizon",), 2.5), "horizon", "positive integer"),
    ("steps-negative", _set(("simulation", "steps"), -1), "simulation.steps", "positive"),
    ("S-negative", _set(("cost", "S"), -1.0), "cost.S", "positive"),
    ("W-zero", _set(("cost", "W"), 0.0), "cost.W", "positive"),
    ("P-bad-string", _set(("cost", "P"), "dare"), "cost.P", "matrix"),
    ("u-bounds-crossed", _set(("system", "u_min"), [6.0, 0.0]), "system.u_min", "exceed"),
    ("param-string", _set(("parameters", "beta"), "0.8"), "parameters.beta", "number"),
    ("table-not-table", _set(("cost",), 3), "cost", "table"),
    # sampling time, names and units of the coordinates
    ("dt-zero", _set(("dt",), 0.0), "dt", "positive"),
    ("dt-string", _set(("dt",), "0.1 s"), "dt", "positive"),
    ("dt-bool", _set(("dt",), True), "dt", "positive"),
    ("state-names-length", _set(("system", "state_names"), ["p"]), "system.state_names", "nx = 2 from system.A"),
    ("input-units-length", _set(("system", "input_units"), ["m"] * 3), "system.input_units", "nu = 2 from system.B"),
    ("env-names-length", _set(("environment", "names"), ["wall"]), "environment.names", "ne = 2 from environment.A"),
    ("env-units-not-strings", _set(("environment", "units"), [1.0, 2.0]), "environment.units", "strings"),
    ("state-name-empty", _set(("system", "state_names"), ["p", ""]), "system.state_names[1]", "non-empty"),
    ("input-name-comment", _set(("system", "input_names"), ["a */ b", "c"]), "system.input_names[0]", "*/"),
    ("state-unit-long", _set(("system", "state_units"), ["m" * 41, "m"]), "system.state_units[0]", "40"),
]


@pytest.mark.parametrize("mutate,field,reason", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_spec_names_field_and_reason(mutate, field, reason):
    d = base_dict()
    mutate(d)
    with pytest.raises(SpecError) as exc:
        spec.from_dict(d)
    assert exc.value.field == field, str(exc.value)
    assert reason.lower() in exc.value.reason.lower(), str(exc.value)
    assert str(exc.value).startswith(field + ": ")


def test_unmutated_base_and_boundary_values_are_accepted():
    spec.from_dict(base_dict())
    d = base_dict()
    d["chance_constraints"][0]["epsilon"] = 0.499
    d["chance_constraints"][1]["epsilon"] = 1e-6
    d["environment"]["Sigma_zeta"] = [[1.0, 1.0], [1.0, 1.0]]  # singular PSD is a valid covariance
    d["reference"]["x"] = [-3.0, 0.0]  # any (x1, 0) is a steady state of the double integrator
    d["name"] = "a_1"
    spec.from_dict(d)


def test_dt_names_and_units_default_load_and_round_trip():
    p = spec.from_dict(base_dict())
    assert p.dt is None and p.state_names == ("x[0]", "x[1]") and p.input_units == ("", "")
    assert p.env_names == ("xe[0]", "xe[1]") and p.label("state", 1) == "x[1]"
    d = base_dict()
    d["dt"] = 1
    d["system"].update(state_names=["p", "v"], state_units=["m", "m/s"], input_names=["a", "look"])
    d["environment"].update(names=["wall", "post"], units=["m", ""])
    q = spec.from_dict(d)
    assert q.dt == 1.0 and q.label("state", 1) == "v [m/s]" and q.label("input", 1) == "look"
    assert q.label("env", 0) == "wall [m]" and q.label("env", 1) == "post"
    again = spec.from_dict(__import__("tomllib").loads(spec.to_toml(q)))
    assert again.to_dict() == q.to_dict()


def _uncommented(text: str, mark: str) -> str:
    return "\n".join(line[len(mark):] if line.startswith(mark) else line for line in text.splitlines())


def test_init_template_loads_with_and_without_every_optional_key():
    """The template of ``pacgen init`` loads as it is; with its commented-out keys switched on it
    still loads and then holds every key of SCHEMA; its Kalman lines replace the Luenberger gain."""
    import tomllib

    text = spec.template()
    plain = spec.from_dict(tomllib.loads(text))
    assert plain.name == "my_problem" and plain.dt is None and plain.K_f is None
    full = tomllib.loads(_uncommented(text, spec.OPTIONAL_MARK))
    for table, keys in spec.SCHEMA.items():
        for entries in (full[table] if table == "chance_constraints" else [full.get(table, full)] if table else [full]):
            assert keys <= set(entries), (table, keys - set(entries))
    p = spec.from_dict(full)
    assert p.dt == 0.1 and p.K_f is not None and p.Hx.shape == (1, 2) and p.env_units == ("m",)
    assert p.r_x_max[0] > p.r_x[0] > p.r_x_min[0]          # the reference set of (14) is a box
    kalman = [line for line in text.splitlines()
              if not (line.startswith("gain = ") or line.startswith("L = "))]
    k = spec.from_dict(tomllib.loads(_uncommented("\n".join(kalman), spec.KALMAN_MARK)))
    assert k.gain == "kalman" and k.L is None


def test_a_negative_standard_deviation_exits_2_naming_the_field(tmp_path, capsys):
    """`pacgen design` on a spec whose diagonal D^e goes negative: exit 2, the entry named, no
    traceback; a full D^e (mixing the noises) may have negative entries."""
    from pacgen import cli

    text = spec.builtin_text("paper_input")
    path = tmp_path / "negative.toml"
    path.write_text(text.replace('[0.0, "0.5*(1 - beta*u[1])"]', '[0.0, "-0.5*(1 - beta*u[1])"]', 1))
    assert path.read_text() != text
    assert cli.main(["design", str(path)]) == 2
    err = capsys.readouterr().err
    assert "environment.D[1][1]" in err and "standard deviation" in err and "Traceback" not in err
    d = base_dict()
    d["environment"]["D"][0][1] = -0.1
    d["environment"]["D"][1][0] = "-0.1*u[1]"
    spec.from_dict(d)


def test_bad_spec_from_toml_file(tmp_path):
    text = spec.builtin_text("paper_input").replace("[cost]", "[cost]\nQc = 1.0")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as exc:
        spec.load(path)
    assert exc.value.field == "cost.Qc"


# ----------------------------------------------------------------------------- expression parser

SYMS = {"x": ca.SX.sym("x", 2), "u": ca.SX.sym("u", 2), "xe": ca.SX.sym("xe", 2)}
PARAMS = {"beta": 0.8, "l_L": 2.0}
XV, UV, XEV = [0.7, -1.3], [1.5, 0.25], [3.0, 3.5]


def _evaluate(text):
    e = expr.parse(text, "environment.D[0][0]", SYMS, PARAMS)
    f = ca.Function("f", [SYMS["x"], SYMS["u"], SYMS["xe"]], [ca.SX(e)])
    return float(f(XV, UV, XEV))


x, u, xe, beta, l_L = XV, UV, XEV, PARAMS["beta"], PARAMS["l_L"]
GOOD = [
    ("1.5", 1.5),
    ("2", 2.0),
    ("1e-3", 1e-3),
    ("beta", beta),
    ("x[0]", x[0]),
    ("u[1]", u[1]),
    ("xe[1]", xe[1]),
    ("x[0] + u[1]", x[0] + u[1]),
    ("x[1] - xe[0]", x[1] - xe[0]),
    ("beta*u[0]", beta * u[0]),
    ("xe[1]/u[0]", xe[1] / u[0]),
    ("u[0]**3", u[0] ** 3),
    ("2**-1", 0.5),
    ("-x[1]", -x[1]),
    ("+x[1]", x[1]),
    ("--x[1]", x[1]),
    ("0.5*(1 - beta*u[1])", 0.5 * (1 - beta * u[1])),
    ("1 - 2 - 3", -4.0),        # left associative
    ("2**3**2", 512.0),         # right associative
    ("8/4/2", 1.0),
    ("-2**2", -4.0),            # unary minus binds weaker than **
    ("sqrt(xe[0])", math.sqrt(xe[0])),
    ("exp(x[0])", math.exp(x[0])),
    ("log(u[0])", math.log(u[0])),
    ("abs(x[1])", abs(x[1])),
    ("sin(x[1])", math.sin(x[1])),
    ("cos(x[1])", math.cos(x[1])),
    ("tanh(x[0])", math.tanh(x[0])),
    ("fmin(x[0], u[1])", min(x[0], u[1])),
    ("fmax(x[0], u[1])", max(x[0], u[1])),
    ("0.2*(0.05 + abs((x[0] - xe[0])/l_L)**2.0)", 0.2 * (0.05 + abs((x[0] - xe[0]) / l_L) ** 2.0)),
    ("fmax(sqrt(abs(x[1])), exp(-u[0]))*cos(xe[0])",
     max(math.sqrt(abs(x[1])), math.exp(-u[0])) * math.cos(xe[0])),
]


@pytest.mark.parametrize("text,value", GOOD, ids=[g[0] for g in GOOD])
def test_parser_evaluates_allowed_syntax(text, value):
    assert _evaluate(text) == pytest.approx(value, rel=1e-14, abs=1e-15)


REJECT = [
    ("__import__('os')", "unknown function"),
    ("__import__('os').system('touch /tmp/pacgen_pwned')", "unknown function"),
    ("x.real", "not allowed"),
    ("beta.__class__", "not allowed"),
    ("().__class__.__bases__", "not allowed"),
    ("lambda: 1", "not allowed"),
    ("[1, 2]", "not allowed"),
    ("{'a': 1}", "not allowed"),
    ("1 if x[0] else 2", "not allowed"),
    ("x[0] < 1", "not allowed"),
    ("1 and 2", "not allowed"),
    ("not 1", "not allowed"),
    ("~1", "not allowed"),
    ("5 % 2", "not allowed"),
    ("5 // 2", "not allowed"),
    ("'text'", "not a number"),
    ("True", "not a number"),
    ("1j", "not a number"),
    ("open('f')", "unknown function"),
    ("eval('1')", "unknown function"),
    ("math.sqrt(2)", "unknown function"),
    ("sqrt(1, 2)", "argument"),
    ("fmin(1)", "argument"),
    ("sqrt(x=1)", "argument"),
    ("gamma", "unknown name"),
    ("x", "must be indexed"),
    ("x[2]", "out of range"),
    ("x[-1]", "integer literal"),  # -1 is a UnaryOp, not a literal
    ("x[beta]", "integer literal"),
    ("x[0:1]", "integer literal"),
    ("x[0.0]", "integer literal"),
    ("y[0]", "indexes something other"),
    ("x[0][0]", "indexes something other"),
    ("(lambda: 0)()", "unknown function"),
    ("x[0] +", "cannot parse"),
    ("x[0]; 1", "cannot parse"),
    ("import os", "cannot parse"),
]


@pytest.mark.parametrize("text,reason", REJECT, ids=[r[0] for r in REJECT])
def test_parser_rejects(text, reason):
    with pytest.raises(SpecError) as exc:
        expr.parse(text, "environment.C[1][0]", SYMS, PARAMS)
    assert exc.value.field == "environment.C[1][0]"
    assert reason in exc.value.reason


def test_parser_never_executes_code():
    marker = Path("/tmp/pacgen_pwned")
    marker.unlink(missing_ok=True)
    for text in ("__import__('os').system('touch /tmp/pacgen_pwned')",
                 "sqrt(__import__('os').system('touch /tmp/pacgen_pwned'))"):
        with pytest.raises(SpecError):
            expr.parse(text, "environment.D[0][0]", SYMS, PARAMS)
    assert not marker.exists()


def test_names_used():
    assert expr.names_used("0.5*(1 - beta*u[1])") == {"u"}
    assert expr.names_used("abs(x[0] - xe[0]) + 1") == {"x", "xe"}
    assert expr.names_used("2.0") == set()


@pytest.mark.parametrize("path, wrong, right", [(("horizn",), "horizn", "horizon"),
                                                (("options", "tighten"), "options.tighten", "tightening"),
                                                (("cost", "q"), "cost.q", "Q"),
                                                (("simulation", "x_0"), "simulation.x_0", "x0")])
def test_unknown_key_names_the_nearest(path, wrong, right):
    """An unknown key is reported with the allowed key it most resembles (difflib, or case)."""
    data = base_dict()
    _set(path, 1.0)(data)
    with pytest.raises(SpecError) as exc:
        spec.from_dict(data)
    assert exc.value.field == wrong and f"did you mean {right!r}?" in str(exc.value), str(exc.value)
