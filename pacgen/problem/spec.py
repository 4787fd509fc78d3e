"""The problem specification: one frozen ``Problem`` built from TOML or Python and checked once.

Everything downstream (model, design, OCP, code generation, validation) reads
this object and never re-validates it. Equation numbers refer to the paper (On the Stability
Properties of Perception-aware Chance-constrained MPC in Uncertain Environments).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import keyword
import math
import re
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from pacgen.errors import SpecError

NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
PARAMETER_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\Z")
Entry = float | str
Sensing = tuple | Callable  # tuple of tuples of Entry, or f(x, u, xe) -> CasADi matrix

BUILTIN = ("paper_input", "paper_state", "paper_kalman", "quadrotor", "quadrotor_kalman")

# Allowed keys per table; anything else is rejected so that a typo never goes unnoticed.
SCHEMA = {
    "": {"name", "horizon", "dt", "system", "parameters", "environment", "estimator",
         "chance_constraints", "cost", "reference", "options", "simulation", "terminal"},
    "system": {"A", "B", "E", "x_min", "x_max", "u_min", "u_max", "Hx", "Kx", "Hu", "Ku",
               "state_names", "state_units", "input_names", "input_units"},
    "environment": {"A", "B", "C", "D", "mu_psi", "Sigma_psi", "mu_zeta", "Sigma_zeta", "names", "units"},
    "estimator": {"gain", "L", "Sigma_y"},
    "chance_constraints": {"h_s", "h_e", "h_b", "epsilon"},
    "cost": {"Q", "R", "S", "W", "P"},
    "reference": {"x", "u", "x_min", "x_max", "u_min", "u_max"},
    "options": {"tightening", "ipopt_tol", "ipopt_max_iter", "sigma_floor", "terminal_set", "design_boxes",
                "design_sigmas"},
    "simulation": {"x0", "mu0", "Sigma0", "xe", "steps", "seed"},
    "terminal": {"K_f"},
}
# "none" drops the back-off of (9) (certainty equivalence: (8g) on the mean): a controller that is
# known to break the chance constraints (4), the negative control of a Monte Carlo check
TIGHTENINGS = ("predicted", "causal", "none")
# design_boxes: the box budget of the interval bound of (23a) per fit of the synthesis
# (pacgen.design.sound): it decides the design (M_c is refitted on the points the search finds), so
# it is part of the spec, as the design and the controller built from it must agree; design_sigmas:
# where C^e/D^e involve xe, Corollary 3 is certified for the estimates in mu0 +- design_sigmas
# sqrt(diag Sigma0) (a smaller box is a smaller Z_f domain: a certificate over fewer estimates)
OPTION_DEFAULTS = {"tightening": "predicted", "ipopt_tol": 1e-10, "ipopt_max_iter": 500,
                   "sigma_floor": 1e-6, "terminal_set": True, "design_boxes": 60_000, "design_sigmas": 3.0}
# Size limits, checked before any computation so that a hostile spec fails fast: rows or columns of
# any matrix, the environment states (PGRT_MAX_NE of the C runtime), the horizon, steps and seed.
MAX_ENTRIES = 256
MAX_FILE_BYTES = 4 * 2**20
BOUNDS = ("x_min", "x_max", "u_min", "u_max")   # the only entries that may be infinite (no bound)
# Names and units of the coordinates (plots, the report, the C header's comment): printable ASCII
# that cannot end a C comment. Problem field -> (spec field, dimension, default name stem).
MAX_LABEL = 40
LABELS = {"state_names": ("system.state_names", "nx", "x"), "state_units": ("system.state_units", "nx", None),
          "input_names": ("system.input_names", "nu", "u"), "input_units": ("system.input_units", "nu", None),
          "env_names": ("environment.names", "ne", "xe"), "env_units": ("environment.units", "ne", None)}
MAX_DIMENSION = {"ne": 16, "horizon": 1000, "steps": 1_000_000, "seed": 2**63 - 1}


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _dimension(field: str, axis: int, what: str) -> property:
    """A read-only dimension of the problem: ``getattr(problem, field).shape[axis]``."""
    return property(lambda self: int(getattr(self, field).shape[axis]), doc=f"number of {what}")


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A PAC-MPC problem: system (11)-(12), environment (19), estimator (20), ICCs (4), cost (21)-(22)."""

    name: str
    horizon: int
    dt: float | None          # sampling time in seconds (None: not given; deadline misses need it)
    # system (11)-(12)
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    Hx: np.ndarray
    Kx: np.ndarray
    Hu: np.ndarray
    Ku: np.ndarray
    parameters: dict
    # environment (19)
    Ae: np.ndarray
    Be: np.ndarray
    C: Sensing
    D: Sensing
    mu_psi: np.ndarray
    Sigma_psi: np.ndarray
    mu_zeta: np.ndarray
    Sigma_zeta: np.ndarray
    # estimator (20) and predictor (6)
    gain: str
    L: np.ndarray | None
    Sigma_y: np.ndarray
    # chance constraints (4): rows h_s x + h_e xe <= h_b with probability 1 - eps
    h_s: np.ndarray
    h_e: np.ndarray
    h_b: np.ndarray
    epsilon: np.ndarray
    # cost (21)-(22)
    Q: np.ndarray
    R: np.ndarray
    S: float
    W: float | str
    P: np.ndarray | str
    # reference (steady state) and admissible reference box H^r r <= K^r of (14)
    r_x: np.ndarray
    r_u: np.ndarray
    r_x_min: np.ndarray
    r_x_max: np.ndarray
    r_u_min: np.ndarray
    r_u_max: np.ndarray
    K_f: np.ndarray | None
    options: dict
    # closed-loop scenario
    x0: np.ndarray
    mu0: np.ndarray
    Sigma0: np.ndarray
    xe: np.ndarray | None
    steps: int
    seed: int
    # names and units of x, u and xe (tuples of strings; a unit may be "")
    state_names: tuple
    state_units: tuple
    input_names: tuple
    input_units: tuple
    env_names: tuple
    env_units: tuple

    # dimensions, read off the matrices that define them
    nx = _dimension("A", 0, "states of (11)")
    nu = _dimension("B", 1, "inputs of (11)")
    ne = _dimension("Ae", 0, "environment states of (19)")
    nye = _dimension("Sigma_y", 0, "environment measurements of (19b)")
    nc = _dimension("h_s", 0, "chance constraints (4)")
    npsi = _dimension("Be", 1, "process-noise entries psi of (19a)")
    nzeta = _dimension("Sigma_zeta", 0, "measurement-noise entries zeta of (19b)")

    def label(self, kind: str, i: int) -> str:
        """The name of coordinate ``i`` of ``kind`` ("state", "input" or "env") with its unit:
        ``p_x [m]``, or the name alone when the unit is empty."""
        name, unit = getattr(self, f"{kind}_names")[i], getattr(self, f"{kind}_units")[i]
        return f"{name} [{unit}]" if unit else name

    def replace(self, **changes) -> "Problem":
        """A new validated problem with some fields changed (e.g. horizon for a sweep)."""
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        data.update(changes)
        return _checked(data)

    def with_options(self, **changes) -> "Problem":
        """This problem with some ``options`` entries changed (itself when none changes)."""
        opts = {**self.options, **changes}
        return self if opts == self.options else self.replace(options=opts)

    def to_dict(self) -> dict:
        """A JSON-ready canonical form (floats as numbers, sensing entries as strings)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif callable(value):
                value = f"<python callable {getattr(value, '__name__', 'function')}>"
            elif isinstance(value, tuple):
                value = [list(row) if isinstance(row, tuple) else row for row in value]
            out[f.name] = value
        return out


# ----------------------------------------------------------------------------- loading

def load(source: str | Path) -> Problem:
    """A built-in example name or a TOML path -> validated ``Problem``."""
    text, origin = _read_source(str(source))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(origin, f"not valid TOML: {exc}") from None
    except (RecursionError, MemoryError):
        raise SpecError(origin, "not usable TOML: nested too deeply") from None
    return from_dict(data)


def builtin_text(name: str) -> str:
    return resources.files("pacgen.problem.examples").joinpath(f"{name}.toml").read_text()


def _read_source(source: str) -> tuple[str, str]:
    if source in BUILTIN:
        return builtin_text(source), source
    path = Path(source)
    if not path.is_file():
        raise SpecError("SPEC", f"'{source}' is neither a TOML file nor a built-in example "
                        f"({', '.join(BUILTIN)})")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SpecError(str(path), f"{path.stat().st_size} bytes: a spec has at most {MAX_FILE_BYTES}")
    try:
        return path.read_text(encoding="utf-8"), str(path)
    except UnicodeDecodeError as exc:
        raise SpecError(str(path), f"not UTF-8 text (byte {exc.start})") from None


def from_dict(data: dict) -> Problem:
    """Build a ``Problem`` from the TOML schema (docs/spec.md), as a Python dict.

    Parameters
    ----------
    data : dict
        The tables of a spec. Every matrix may be a nested list or a numpy array; the sensing
        matrices C^e, D^e of (19b) may also hold expression strings (an object array or lists) or
        be Python callables ``f(x, u, xe)``.

    Returns
    -------
    Problem
        Frozen and checked.

    Raises
    ------
    SpecError
        Naming the field that is wrong (``system.B``, ``environment.C[0][1]``, ...).
    """
    _check_keys(data, "")
    for table in ("system", "environment", "estimator", "cost", "reference", "options",
                  "simulation", "terminal", "parameters"):
        if table in data and not isinstance(data[table], dict):
            raise SpecError(table, "must be a table")
        if table in SCHEMA and table in data:
            _check_keys(data[table], table)
    if not isinstance(data.get("chance_constraints", []), list):
        raise SpecError("chance_constraints", "must be an array of tables ([[chance_constraints]])")
    for i, cc in enumerate(data.get("chance_constraints", [])):
        if not isinstance(cc, dict):
            raise SpecError(f"chance_constraints[{i}]", "must be a table")
        _check_keys(cc, "chance_constraints", f"chance_constraints[{i}]")

    sys_ = _require(data, "system")
    env = _require(data, "environment")
    est = data.get("estimator", {})
    cost = _require(data, "cost")
    ref = _require(data, "reference")
    sim = data.get("simulation", {})
    opts = {**OPTION_DEFAULTS, **data.get("options", {})}
    ccs = data.get("chance_constraints", [])
    if not ccs:
        raise SpecError("chance_constraints", "at least one [[chance_constraints]] entry is required")

    A = _matrix(sys_, "A", "system.A")
    B = _matrix(sys_, "B", "system.B")
    _square(A, "system.A", "nx", B, "system.B")  # square first: every other size derives from it
    nx = _Size(A.shape[0], "nx", "system.A")
    if B.shape[0] != nx:
        raise SpecError("system.B", f"must have {nx} rows, got shape {B.shape} ({nx.origin})")
    _check_input_columns(B, sys_, cost, ref)
    nu = _Size(B.shape[1], "nu", "system.B")
    Ae = _matrix(env, "A", "environment.A")
    _square(Ae, "environment.A", "ne", _matrix(env, "B", "environment.B") if "B" in env else None, "environment.B")
    ne = _Size(Ae.shape[0], "ne", "environment.A")
    if ne > MAX_DIMENSION["ne"]:
        raise SpecError("environment.A", f"{ne} environment states: at most {MAX_DIMENSION['ne']} (the C runtime's limit)")
    Be = _matrix(env, "B", "environment.B", default=np.zeros((ne, ne)))
    npsi = _Size(Be.shape[1], "npsi", "environment.B")
    Sigma_zeta = _matrix(env, "Sigma_zeta", "environment.Sigma_zeta")
    C = _sensing(env, "C", "environment.C")
    D = _sensing(env, "D", "environment.D")
    nye = _sensing_shape(C, "environment.C")[0] if not callable(C) else None

    def vec(table, key, field, n, default=None):
        return _vector(table, key, field, n, default, infinite_ok=field.startswith("system.") and key in BOUNDS)

    parameters = data.get("parameters", {})
    for key, value in parameters.items():
        if not isinstance(key, str) or not PARAMETER_RE.match(key) or keyword.iskeyword(key) or key in ("x", "u", "xe"):
            raise SpecError(f"parameters.{_key(key)}",
                            "parameter names must be ASCII identifiers ([A-Za-z_][A-Za-z0-9_]*) other than "
                            "x, u, xe and Python keywords")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"parameters.{key}", "must be a number")

    r_x = vec(ref, "x", "reference.x", nx)
    r_u = vec(ref, "u", "reference.u", nu)
    out = dict(
        name=data.get("name", "pacgen_problem"),
        horizon=data.get("horizon", 10),
        dt=data.get("dt"),
        A=A, B=B, E=_matrix(sys_, "E", "system.E", default=np.eye(nx)),
        x_min=vec(sys_, "x_min", "system.x_min", nx, -np.inf), x_max=vec(sys_, "x_max", "system.x_max", nx, np.inf),
        u_min=vec(sys_, "u_min", "system.u_min", nu, -np.inf), u_max=vec(sys_, "u_max", "system.u_max", nu, np.inf),
        Hx=_matrix(sys_, "Hx", "system.Hx", default=np.zeros((0, nx))),
        Kx=vec(sys_, "Kx", "system.Kx", None, np.zeros(0)),
        Hu=_matrix(sys_, "Hu", "system.Hu", default=np.zeros((0, nu))),
        Ku=vec(sys_, "Ku", "system.Ku", None, np.zeros(0)),
        parameters={k: float(v) for k, v in parameters.items()},
        Ae=Ae, Be=Be, C=C, D=D,
        mu_psi=vec(env, "mu_psi", "environment.mu_psi", npsi, 0.0),
        Sigma_psi=_matrix(env, "Sigma_psi", "environment.Sigma_psi", default=np.eye(npsi)),
        mu_zeta=vec(env, "mu_zeta", "environment.mu_zeta", _Size(Sigma_zeta.shape[0], "nzeta", "environment.Sigma_zeta"),
                    0.0),
        Sigma_zeta=Sigma_zeta,
        gain=est.get("gain", "luenberger"),
        L=_matrix(est, "L", "estimator.L") if "L" in est else None,
        Sigma_y=_matrix(est, "Sigma_y", "estimator.Sigma_y",
                        default=np.zeros((nye, nye)) if nye else None),
        h_s=np.array([_vector(cc, "h_s", f"chance_constraints[{i}].h_s", nx) for i, cc in enumerate(ccs)]),
        h_e=np.array([_vector(cc, "h_e", f"chance_constraints[{i}].h_e", ne) for i, cc in enumerate(ccs)]),
        h_b=np.array([_scalar(cc, "h_b", f"chance_constraints[{i}].h_b", 0.0) for i, cc in enumerate(ccs)]),
        epsilon=np.array([_scalar(cc, "epsilon", f"chance_constraints[{i}].epsilon") for i, cc in enumerate(ccs)]),
        Q=_matrix(cost, "Q", "cost.Q"), R=_matrix(cost, "R", "cost.R"),
        S=_scalar(cost, "S", "cost.S", 1.0),
        W=cost.get("W", "auto") if cost.get("W", "auto") == "auto" else _scalar(cost, "W", "cost.W"),
        P=cost.get("P", "auto") if cost.get("P", "auto") == "auto" else _matrix(cost, "P", "cost.P"),
        r_x=r_x, r_u=r_u,
        r_x_min=vec(ref, "x_min", "reference.x_min", nx, r_x), r_x_max=vec(ref, "x_max", "reference.x_max", nx, r_x),
        r_u_min=vec(ref, "u_min", "reference.u_min", nu, r_u), r_u_max=vec(ref, "u_max", "reference.u_max", nu, r_u),
        K_f=_matrix(data.get("terminal", {}), "K_f", "terminal.K_f") if "K_f" in data.get("terminal", {}) else None,
        options=opts,
        x0=vec(sim, "x0", "simulation.x0", nx, 0.0),
        mu0=vec(sim, "mu0", "simulation.mu0", ne, 0.0),
        Sigma0=_matrix(sim, "Sigma0", "simulation.Sigma0", default=np.eye(ne)),
        xe=vec(sim, "xe", "simulation.xe", ne) if "xe" in sim else None,
        steps=sim.get("steps", 40), seed=sim.get("seed", 0),
        **{field: (env if spec_field.startswith("environment") else sys_).get(spec_field.split(".")[1])
           for field, (spec_field, _, _) in LABELS.items()},
    )
    if out["Sigma_y"] is None:  # callable C: measurement size known only from Sigma_y
        raise SpecError("estimator.Sigma_y", "required when environment.C is a Python callable")
    return _checked(out)


# ----------------------------------------------------------------------------- validation

def _checked(d: dict) -> Problem:
    """Check every cross-field rule, freeze arrays, build the Problem."""
    if not isinstance(d["name"], str) or not NAME_RE.match(d["name"]):
        raise SpecError("name", f"{d['name']!r} is not a C identifier prefix: use [a-z][a-z0-9_]*")
    for key in ("horizon", "steps", "seed"):
        field = key if key == "horizon" else f"simulation.{key}"
        if isinstance(d[key], bool) or not isinstance(d[key], int) or d[key] < (0 if key == "seed" else 1):
            raise SpecError(field, ("must be a positive integer" if key != "seed" else "must be a non-negative integer")
                            + f", got {d[key]!r}")
        if d[key] > MAX_DIMENSION[key]:
            raise SpecError(field, f"must be at most {MAX_DIMENSION[key]}, got {d[key]}")
    nx, nu, ne = d["A"].shape[0], d["B"].shape[1], d["Ae"].shape[0]
    dims = _Dims(nx=(nx, "system.A"), nu=(nu, "system.B"), ne=(ne, "environment.A"))
    if d["dt"] is not None:
        if isinstance(d["dt"], bool) or not isinstance(d["dt"], (int, float)) or not 0 < d["dt"] < math.inf:
            raise SpecError("dt", f"must be a positive number of seconds, got {_shown(d['dt'])}")
        d["dt"] = float(d["dt"])
    for field, (spec_field, dim, stem) in LABELS.items():
        d[field] = _labels(d[field], spec_field, dims, dim, stem)
    dims.check(d["A"], ("nx", "nx"), "system.A")
    dims.check(d["B"], ("nx", "nu"), "system.B")
    if d["E"].ndim != 2 or d["E"].shape[1] != nx:
        raise SpecError("system.E", f"must have {nx} columns, got shape {d['E'].shape} ({dims.origin('nx')})")
    if np.any(d["x_min"] > d["x_max"]):
        raise SpecError("system.x_min", "must not exceed system.x_max")
    if np.any(d["u_min"] > d["u_max"]):
        raise SpecError("system.u_min", "must not exceed system.u_max")
    dims.add(kx=(d["Kx"].shape[0], "system.Kx"), ku=(d["Ku"].shape[0], "system.Ku"))
    dims.check(d["Hx"], ("kx", "nx"), "system.Hx")
    dims.check(d["Hu"], ("ku", "nu"), "system.Hu")
    dims.check(d["Ae"], ("ne", "ne"), "environment.A")
    if d["Be"].shape[0] != ne:
        raise SpecError("environment.B", f"must have {ne} rows, got shape {d['Be'].shape} ({dims.origin('ne')})")
    npsi = d["Be"].shape[1]
    nzeta = d["Sigma_zeta"].shape[0]
    nye = d["Sigma_y"].shape[0]
    dims.add(npsi=(npsi, "environment.B"), nzeta=(nzeta, "environment.Sigma_zeta"), nye=(nye, "estimator.Sigma_y"))
    _covariance(d["Sigma_psi"], npsi, "environment.Sigma_psi", dims, "npsi")
    dims.check(d["mu_psi"], ("npsi",), "environment.mu_psi")
    _covariance(d["Sigma_zeta"], nzeta, "environment.Sigma_zeta")
    if not callable(d["C"]):
        _shape_of_sensing(d["C"], ("nye", "ne"), "environment.C", dims)
        dims.add(nye=(nye, "environment.C"))
    if not callable(d["D"]):
        _shape_of_sensing(d["D"], ("nye", "nzeta"), "environment.D", dims)
    _covariance(d["Sigma_y"], nye, "estimator.Sigma_y")
    sensing = _parse_sensing(d, nx, nu, ne)
    if d["gain"] not in ("luenberger", "kalman"):
        raise SpecError("estimator.gain", f"must be 'luenberger' or 'kalman', got {d['gain']!r}")
    if d["gain"] == "luenberger":
        if d["L"] is None:
            raise SpecError("estimator.L", "required when estimator.gain = 'luenberger'")
        dims.check(d["L"], ("ne", "nye"), "estimator.L")
    elif d["L"] is not None:
        raise SpecError("estimator.L", "must be omitted when estimator.gain = 'kalman' (L comes from Sigma_k)")
    nc = d["h_s"].shape[0]
    for i in range(nc):
        if not 0.0 < d["epsilon"][i] < 0.5:
            raise SpecError(f"chance_constraints[{i}].epsilon",
                            f"must lie in (0, 0.5), got {d['epsilon'][i]}")
    dims.check(d["Q"], ("nx", "nx"), "cost.Q")
    dims.check(d["R"], ("nu", "nu"), "cost.R")
    _definite(d["Q"], "cost.Q")
    _definite(d["R"], "cost.R")
    if not d["S"] > 0:
        raise SpecError("cost.S", "must be positive")
    if d["W"] != "auto" and not d["W"] > 0:
        raise SpecError("cost.W", "must be positive or 'auto'")
    if not isinstance(d["P"], str):
        dims.check(d["P"], ("nx", "nx"), "cost.P")
        _definite(d["P"], "cost.P")
    elif d["P"] != "auto":
        raise SpecError("cost.P", "must be a matrix or 'auto'")
    if d["K_f"] is not None:
        dims.check(d["K_f"], ("nu", "nx"), "terminal.K_f")
    _steady_state(d["A"], d["B"], d["r_x"], d["r_u"], "reference")
    for key in ("x_min", "x_max", "u_min", "u_max"):
        dims.check(d["r_" + key], ("nx" if key[0] == "x" else "nu",), f"reference.{key}")
    if np.any(d["r_x_min"] > d["r_x"]) or np.any(d["r_x_max"] < d["r_x"]) or \
            np.any(d["r_u_min"] > d["r_u"]) or np.any(d["r_u_max"] < d["r_u"]):
        raise SpecError("reference", "the reference must lie inside its own x_min/x_max, u_min/u_max bounds")
    _check_options(d["options"])
    dims.check(d["x0"], ("nx",), "simulation.x0")
    dims.check(d["mu0"], ("ne",), "simulation.mu0")
    _covariance(d["Sigma0"], ne, "simulation.Sigma0", dims, "ne")
    if not callable(d["D"]):
        _standard_deviations(d, *sensing)
    for key, value in list(d.items()):
        if isinstance(value, np.ndarray):
            if not np.all(np.isfinite(value)) and key not in ("x_min", "x_max", "u_min", "u_max"):
                raise SpecError(key, "must be finite")
            d[key] = _frozen(value)
    d["options"] = dict(d["options"])
    return Problem(**d)


def _labels(value, field: str, dims: "_Dims", dim: str, stem: str | None) -> tuple:
    """Names (``stem`` set: default ``x[0]``, ...) or units (default "") of one kind of coordinate:
    one string per coordinate, printable ASCII of at most MAX_LABEL characters, no C comment mark."""
    n = dims.shape((dim,))[0]
    if value is None:
        return tuple(f"{stem}[{i}]" for i in range(n)) if stem else ("",) * n
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise SpecError(field, "must be an array of strings")
    if len(value) != n:
        raise SpecError(field, f"must have {n} entries, got {len(value)} ({dims.origin(dim)})")
    for i, v in enumerate(value):
        if (stem and not v) or len(v) > MAX_LABEL or not all(" " <= c <= "~" for c in v) or "*/" in v or "/*" in v:
            raise SpecError(f"{field}[{i}]", f"{_shown(v)}: {'a non-empty' if stem else 'a'} string of printable "
                            f"ASCII, at most {MAX_LABEL} characters, without /* or */")
    return tuple(value)


def _parse_sensing(d, nx, nu, ne):
    """Parse every expression once so that a bad name or function fails at load time."""
    import casadi as ca

    from pacgen.problem import expr

    symbols = {"x": ca.SX.sym("x", nx), "u": ca.SX.sym("u", nu), "xe": ca.SX.sym("xe", ne)}
    parsed = {}
    for key in ("C", "D"):
        if callable(d[key]):
            continue
        for i, row in enumerate(d[key]):
            for j, entry in enumerate(row):
                if isinstance(entry, str):
                    parsed[key, i, j] = expr.parse(entry, f"environment.{key}[{i}][{j}]", symbols, d["parameters"])
    return parsed, symbols


def _standard_deviations(d, parsed, symbols):
    """A diagonal D^e of (19b) is each measurement's noise standard deviation (per unit
    Sigma^zeta): a negative one, at the reference (x = r^x, u = r^u, xe = mu0) or at the start
    (x0), is a sign slip that D^e Sigma^zeta D^e^T would hide, so it is refused."""
    import casadi as ca

    D = d["D"]
    if any(i != j and (isinstance(v, str) or v != 0) for i, row in enumerate(D) for j, v in enumerate(row)):
        return      # a full D^e mixes the noises: its entries are no standard deviations
    points = (("the reference (x = r^x, u = r^u, xe = mu0)", d["r_x"]), ("the start (x = x0, u = r^u, xe = mu0)",
                                                                         d["x0"]))
    for i in range(min(len(D), len(D[0]) if D else 0)):
        entry = parsed.get(("D", i, i))
        for where, x in points:
            if entry is None:
                value = float(D[i][i])
            else:
                f = ca.Function("d", [symbols["x"], symbols["u"], symbols["xe"]], [entry])
                value = float(f(x, d["r_u"], d["mu0"]))
            if value < 0:
                raise SpecError(f"environment.D[{i}][{i}]", f"is the standard deviation of the noise of measurement "
                                f"{i} (a diagonal D^e, (19b)) and must not be negative: {value:.4g} at {where}")
            if entry is None:
                break


def _check_options(opts):
    if opts["tightening"] not in TIGHTENINGS:
        raise SpecError("options.tightening", f"must be one of {', '.join(map(repr, TIGHTENINGS))}, "
                        f"got {opts['tightening']!r}")
    for key in ("ipopt_tol", "sigma_floor", "design_sigmas"):
        if isinstance(opts[key], bool) or not isinstance(opts[key], (int, float)) or not 0 < opts[key] < math.inf:
            raise SpecError(f"options.{key}", "must be a positive finite number")
    if isinstance(opts["ipopt_max_iter"], bool) or not isinstance(opts["ipopt_max_iter"], int) \
            or opts["ipopt_max_iter"] < 1:
        raise SpecError("options.ipopt_max_iter", "must be a positive integer")
    if not isinstance(opts["terminal_set"], bool):
        raise SpecError("options.terminal_set", "must be true or false")
    if isinstance(opts["design_boxes"], bool) or not isinstance(opts["design_boxes"], int) \
            or opts["design_boxes"] < 1:
        raise SpecError("options.design_boxes", f"must be a positive integer, got {opts['design_boxes']!r}")


def _check_keys(table: dict, schema: str, where: str | None = None):
    unknown = sorted(set(table) - SCHEMA[schema], key=str)
    if unknown:
        prefix = (where or schema) + "." if (where or schema) else ""
        near = difflib.get_close_matches(str(unknown[0]), sorted(SCHEMA[schema]), n=1, cutoff=0.6) + \
            [k for k in sorted(SCHEMA[schema]) if k.lower() == str(unknown[0]).lower()]
        raise SpecError(prefix + _key(unknown[0]), "unknown key" + (f" (did you mean {near[-1]!r}?)" if near else "")
                        + " (allowed: " + ", ".join(sorted(SCHEMA[schema])) + ")")


def _key(key) -> str:
    """A key as it appears in a field name: as it is when printable ASCII, else by ascii()."""
    return key if isinstance(key, str) and key and all(" " <= c <= "~" for c in key) else ascii(key)


def _require(data, key):
    if key not in data:
        raise SpecError(key, "required table is missing")
    return data[key]


def _matrix(table, key, field, default=None) -> np.ndarray:
    if key not in table:
        if default is None:
            raise SpecError(field, "required")
        return np.asarray(default, dtype=float)
    value = table[key]
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SpecError(field, "must be a matrix of numbers (a list of equal-length rows)") from None
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 0)
    if a.ndim != 2:
        raise SpecError(field, f"must be a matrix (list of rows), got {a.ndim} dimension(s)")
    if max(a.shape) > MAX_ENTRIES:
        raise SpecError(field, f"shape {a.shape}: at most {MAX_ENTRIES} rows and columns")
    if not np.all(np.isfinite(a)):
        raise SpecError(field, "must be finite (no NaN or Inf)")
    return a


def _vector(table, key, field, n, default=None, infinite_ok=False) -> np.ndarray:
    if key not in table:
        if default is None:
            raise SpecError(field, "required")
        return np.broadcast_to(np.asarray(default, dtype=float), (n,) if n is not None else np.shape(default)).copy()
    try:
        a = np.array(table[key], dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SpecError(field, "must be a list of numbers") from None
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise SpecError(field, f"must be a vector of length {n}, got shape {a.shape}"
                        + (f" ({n.origin})" if isinstance(n, _Size) else ""))
    if a.shape[0] > MAX_ENTRIES:
        raise SpecError(field, f"length {a.shape[0]}: at most {MAX_ENTRIES} entries")
    if np.any(np.isnan(a)) or (not infinite_ok and not np.all(np.isfinite(a))):
        raise SpecError(field, "must be finite (no NaN" + (")" if infinite_ok else " or Inf)"))
    return a


def _scalar(table, key, field, default=None) -> float:
    if key not in table:
        if default is None:
            raise SpecError(field, "required")
        return float(default)
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(field, f"must be a number, got {_shown(value)}")
    if not (isinstance(value, int) and abs(value) < 2**1023) and not (isinstance(value, float) and math.isfinite(value)):
        raise SpecError(field, f"must be a finite number, got {_shown(value)}")
    return float(value)


def _shown(value) -> str:
    """A value for an error message: its repr, shortened."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _sensing(table, key, field) -> Sensing:
    if key not in table:
        raise SpecError(field, "required")
    value = table[key]
    if callable(value):
        return value
    if isinstance(value, np.ndarray):   # numbers, or an object array of numbers and expression strings
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, list):
        value = [list(r) if isinstance(r, (tuple, np.ndarray)) else r for r in value]
    if not isinstance(value, list) or not value or not all(isinstance(r, list) for r in value):
        raise SpecError(field, "must be a matrix (a list of rows or a 2-D array) whose entries are numbers or "
                        f"expression strings, or a Python callable; got {_shown(value)}")
    if len(value) > MAX_ENTRIES or any(len(r) > MAX_ENTRIES for r in value):
        raise SpecError(field, f"at most {MAX_ENTRIES} rows and columns")
    rows = []
    for i, row in enumerate(value):
        out = []
        for j, entry in enumerate(row):
            if isinstance(entry, bool) or not isinstance(entry, (int, float, str)):
                raise SpecError(f"{field}[{i}][{j}]", f"must be a number or an expression string, got {_shown(entry)}")
            if not isinstance(entry, str) and not (abs(entry) < 2**1023 and math.isfinite(float(entry))):
                raise SpecError(f"{field}[{i}][{j}]", "must be finite (no NaN or Inf)")
            out.append(entry if isinstance(entry, str) else float(entry))
        rows.append(tuple(out))
    if len({len(r) for r in rows}) != 1:
        raise SpecError(field, "rows must have equal length")
    return tuple(rows)


def _check_input_columns(B, sys_, cost, ref) -> None:
    """nu is read from the columns of system.B; when cost.R and reference.u both say otherwise, the
    error is system.B's, not that of the first field checked against it.

    Raises
    ------
    SpecError
        Naming system.B, its shape and the fields that agree on another nu.
    """
    others = {}
    try:
        R = np.asarray(cost.get("R"), dtype=float)
        if R.ndim == 2 and R.shape[0] == R.shape[1]:
            others["cost.R"] = R.shape[0]
        u = np.asarray(ref.get("u"), dtype=float)
        if u.ndim == 1:
            others["reference.u"] = u.size
        for key in ("u_min", "u_max"):
            if key in sys_ and np.ndim(sys_[key]) == 1:
                others[f"system.{key}"] = len(sys_[key])
    except (TypeError, ValueError):
        return   # those fields report their own errors
    if len(others) >= 2 and len(set(others.values())) == 1 and (nu := next(iter(others.values()))) != B.shape[1]:
        agree = ", ".join(f"{f} ({n})" for f, n in others.items())
        raise SpecError("system.B", f"must have shape ({B.shape[0]}, {nu}) (nx x nu), got {B.shape}: its {B.shape[1]} "
                        f"columns are nu = {B.shape[1]} inputs, but {agree} all have nu = {nu}")


def _sensing_shape(s, field):
    return (len(s), len(s[0]))


def _shape_of_sensing(s, names, field, dims):
    got = _sensing_shape(s, field)
    if got != dims.shape(names):
        raise SpecError(field, f"must have shape {dims.shape(names)}, got {got} ({dims.origin(*names)})")


def _shape(a, shape, field):
    if a.shape != shape:
        raise SpecError(field, f"must have shape {shape}, got {a.shape}")


class _Size(int):
    """A dimension that remembers where it was read from (``origin``: "nx = 3 from system.A")."""

    def __new__(cls, value: int, name: str, field: str):
        self = super().__new__(cls, value)
        self.origin = f"{name} = {value} from {field}"
        return self


class _Dims:
    """The problem's dimensions with the field each was read from, so that a shape error can say
    where the expected size came from: ``must have shape (3, 3), got (3, 2) (nx = 3 from system.B)``."""

    def __init__(self, **dims):
        self.dims = dict(dims)

    def add(self, **dims):
        self.dims.update(dims)

    def shape(self, names) -> tuple:
        return tuple(self.dims[n][0] for n in names)

    def origin(self, *names) -> str:
        return ", ".join(f"{n} = {self.dims[n][0]} from {self.dims[n][1]}" for n in dict.fromkeys(names))

    def check(self, a, names, field):
        """``a`` has the shape of the dimensions ``names`` (e.g. ("nx", "nu")), else a SpecError."""
        if a.shape != self.shape(names):
            raise SpecError(field, f"must have shape {self.shape(names)}, got {a.shape} ({self.origin(*names)})")


def _square(a, field, dim, other, other_field):
    """A square matrix; when it is not, the expected size is read from the rows of ``other``."""
    if a.ndim == 2 and a.shape[0] == a.shape[1]:
        return
    if other is not None and other.ndim == 2 and other.shape[0] > 0:
        n = other.shape[0]
        raise SpecError(field, f"must have shape {(n, n)}, got {a.shape} ({dim} = {n} from {other_field})")
    raise SpecError(field, f"must be square, got shape {a.shape}")


def _covariance(a, n, field, dims=None, name=None):
    """A symmetric positive semidefinite n x n matrix (``dims``/``name``: where n came from)."""
    if dims is not None:
        dims.check(a, (name, name), field)
    _shape(a, (n, n), field)
    scale = max(1.0, float(np.max(np.abs(a)))) if a.size else 1.0
    if not np.allclose(a, a.T, atol=1e-12 * scale, rtol=0):
        raise SpecError(field, "must be symmetric")
    if a.size and np.min(np.linalg.eigvalsh(a)) < -1e-12 * scale:
        raise SpecError(field, f"must be positive semidefinite (smallest eigenvalue "
                        f"{np.min(np.linalg.eigvalsh(a)):.3g})")


def _definite(a, field):
    if not np.allclose(a, a.T, atol=1e-12 * max(1.0, np.max(np.abs(a)))):
        raise SpecError(field, "must be symmetric")
    if np.min(np.linalg.eigvalsh(a)) <= 0:
        raise SpecError(field, "must be positive definite")


def _steady_state(A, B, x, u, field):
    residual = A @ x + B @ u - x
    if np.max(np.abs(residual)) > 1e-9 * max(1.0, np.max(np.abs(x))):
        raise SpecError(f"{field}.x", f"(x, u) is not a steady state: A x + B u - x = {residual.tolist()}")


# ----------------------------------------------------------------------------- writing

# Problem field -> (table, key) of the TOML schema; fields not listed are written by to_toml itself.
_TOML_FIELDS = {
    "A": ("system", "A"), "B": ("system", "B"), "E": ("system", "E"), "x_min": ("system", "x_min"),
    "x_max": ("system", "x_max"), "u_min": ("system", "u_min"), "u_max": ("system", "u_max"),
    "Hx": ("system", "Hx"), "Kx": ("system", "Kx"), "Hu": ("system", "Hu"), "Ku": ("system", "Ku"),
    "Ae": ("environment", "A"), "Be": ("environment", "B"), "C": ("environment", "C"), "D": ("environment", "D"),
    "mu_psi": ("environment", "mu_psi"), "Sigma_psi": ("environment", "Sigma_psi"),
    "mu_zeta": ("environment", "mu_zeta"), "Sigma_zeta": ("environment", "Sigma_zeta"),
    "gain": ("estimator", "gain"), "L": ("estimator", "L"), "Sigma_y": ("estimator", "Sigma_y"),
    "Q": ("cost", "Q"), "R": ("cost", "R"), "S": ("cost", "S"), "W": ("cost", "W"), "P": ("cost", "P"),
    "r_x": ("reference", "x"), "r_u": ("reference", "u"), "r_x_min": ("reference", "x_min"),
    "r_x_max": ("reference", "x_max"), "r_u_min": ("reference", "u_min"), "r_u_max": ("reference", "u_max"),
    "x0": ("simulation", "x0"), "mu0": ("simulation", "mu0"), "Sigma0": ("simulation", "Sigma0"),
    "xe": ("simulation", "xe"), "steps": ("simulation", "steps"), "seed": ("simulation", "seed"),
    "K_f": ("terminal", "K_f"),
    **{field: tuple(spec_field.split(".")) for field, (spec_field, _, _) in LABELS.items()},
}


def _toml_value(v) -> str:
    """TOML text of a number, string, bool or (nested) list: floats by repr (exact), strings escaped."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def to_toml(problem: Problem) -> str:
    """The TOML spec of ``problem``: ``from_dict(tomllib.loads(to_toml(p)))`` gives the same problem.

    Raises
    ------
    SpecError
        When C^e or D^e is a Python callable (it has no TOML form).
    """
    d = problem.to_dict()
    for key in ("C", "D"):
        if callable(getattr(problem, key)):
            raise SpecError(f"environment.{key}", "a Python callable cannot be written as TOML")
    tables = {t: {} for t in ("system", "parameters", "environment", "estimator", "cost", "reference",
                              "options", "simulation", "terminal")}
    for field, (table, key) in _TOML_FIELDS.items():
        value = d[field]
        if value is None or (isinstance(value, list) and not value):   # optional, or an empty polytope
            continue
        tables[table][key] = value
    tables["parameters"] = d["parameters"]
    tables["options"] = d["options"]
    lines = [f"name = {_toml_value(d['name'])}", f"horizon = {d['horizon']}"]
    if d["dt"] is not None:
        lines.append(f"dt = {_toml_value(d['dt'])}")
    for table, entries in tables.items():
        if entries:
            lines.append(f"\n[{table}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in entries.items()]
    for i in range(problem.nc):
        lines.append("\n[[chance_constraints]]")
        lines += [f"{k} = {_toml_value(d[k][i])}" for k in ("h_s", "h_e", "h_b", "epsilon")]
    return "\n".join(lines) + "\n"


TEMPLATE = "template"   # examples/template.toml: not a built-in example, the text of ``pacgen init``
OPTIONAL_MARK, KALMAN_MARK = "#> ", "#k "   # the template's commented-out keys, and its Kalman variant


def template() -> str:
    """The spec template of ``pacgen init``: a generic problem that loads as it is, with every
    optional key commented out (``OPTIONAL_MARK`` lines; the Kalman gain on ``KALMAN_MARK`` lines)."""
    return builtin_text(TEMPLATE)

