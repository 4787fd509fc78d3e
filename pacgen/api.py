"""The public API: every job of the command line as a Python function (``pacgen.<name>``).

Each function takes the options of its command as keyword arguments: the command's own (``runs``,
``steps``, ...) and the build options of the backend registry (``pacgen.backends.REGISTRY``), named
as their flags without the dashes (``--qp`` -> ``qp``, ``--rti-iterations`` -> ``rti_iterations``,
``--budget`` -> ``budget``) and checked by the same code as the command line's. An unknown keyword
is a ``SpecError`` naming the nearest allowed one. The results are the objects the command line's
``--json`` is made from (``to_dict()``); their ``repr`` is a one-line summary, their data are
attributes. The command line (``pacgen.cli``) is a layer over these functions.

Nothing heavy is imported here at the top: ``import pacgen`` stays light (``pacgen --help``).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pacgen.errors import SpecError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator, Sequence

    from pacgen.analysis.simulate import Trajectory
    from pacgen.analysis.statistics import Summary
    from pacgen.analysis.validate import BackendReport
    from pacgen.backends.result import BuildResult
    from pacgen.controllers.cffi_loader import CController
    from pacgen.controllers.reference import ReferenceController
    from pacgen.design.certificate import Condition
    from pacgen.design.synthesis import Design
    from pacgen.problem.spec import Problem

PathLike = str | Path


# ----------------------------------------------------------------------------- keyword arguments

def option_keywords() -> dict:
    """Keyword -> (backend name, ``CliOption``) of every build option of the registry, and
    ``budget`` (every backend): the keywords ``build``, ``montecarlo``, ``bench``, ``report`` and
    ``conformance`` take besides their own."""
    from pacgen import backends

    out: dict = {"budget": (None, backends.CliOption("--budget", "budget", "N", ""))}
    for b in backends.REGISTRY.values():
        for o in b.cli_options:
            out[o.dest] = (b.name, o)
    return out


def _refuse_unknown(given: dict, own: Sequence[str]) -> None:
    """A keyword that is neither the function's own (``own``) nor a build option is an error.

    Raises
    ------
    SpecError
        Naming the keyword and the nearest allowed one.
    """
    allowed = list(own) + list(option_keywords())
    for name in given:
        if name not in allowed:
            near = difflib.get_close_matches(name, allowed, n=1, cutoff=0.0)
            raise SpecError(name, f"unknown keyword argument; did you mean {near[0]!r}? (allowed: "
                            f"{', '.join(sorted(allowed))})")


def _own(kwargs: dict, own: Sequence[str]) -> dict:
    """The function's own keywords, taken out of ``kwargs`` (which keeps the build options); an
    unknown keyword is refused (``_refuse_unknown``)."""
    mine = {k: kwargs.pop(k) for k in list(kwargs) if k in own}
    _refuse_unknown(kwargs, own)
    return mine


def _max_fallback(value: float | None) -> float:
    """``max_fallback`` checked, ``pacgen.analysis.statistics.MAX_FALLBACK`` when None."""
    from pacgen.analysis.statistics import MAX_FALLBACK

    value = MAX_FALLBACK if value is None else value
    _fraction("max_fallback", value)
    return value


def _selected(names: Sequence[str], given: dict, several: bool = False) -> dict:
    """Controller name -> its build options from the keyword arguments ``given``: the command
    line's check (``pacgen.cli.common.selected_options``) on the same registry, its errors naming the
    keyword rather than the flag."""
    from pacgen.cli.common import selected_options

    keywords = option_keywords()
    ns = argparse.Namespace(**{k: None for k in keywords})
    for k, v in given.items():
        setattr(ns, k, list(v) if isinstance(v, (list, tuple)) else v)
    try:
        return selected_options(list(names), ns, several=several)
    except SpecError as exc:
        flag_to_keyword = {o.flag: k for k, (_, o) in keywords.items()}
        raise SpecError(flag_to_keyword.get(exc.field, exc.field), exc.reason) from None


def _positive(**values: int | None) -> None:
    for name, value in values.items():
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise SpecError(name, f"must be a positive integer, got {value!r}")


def _at_least_zero(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise SpecError(name, f"must be an integer >= 0, got {value!r}")
    return value


def _fraction(name: str, value: float) -> None:
    import math

    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value <= 1):
        raise SpecError(name, f"must be a fraction in [0, 1], got {value!r}")


# ----------------------------------------------------------------------------- problem and design

def load_problem(source: PathLike) -> Problem:
    """The problem of a TOML spec file or of a built-in example.

    Parameters
    ----------
    source : str or path-like
        A TOML path, or a built-in name (``pacgen examples`` lists them).

    Returns
    -------
    Problem
        The frozen, checked problem.

    Raises
    ------
    SpecError
        The spec is malformed; the message names the field.
    """
    from pacgen.problem.spec import load

    return load(source)


@dataclasses.dataclass(frozen=True)
class Certificate:
    """The stabilizing design of a problem and the check of its conditions (Corollary 3).

    Attributes
    ----------
    design : Design
        K_f (13), F_f, O_inf (14), W_c and P_c.
    conditions : list of Condition
        Assumptions 2-3 and (23a)-(23c), each with ``name``, ``margin`` (>= 0 passes) and ``passed``.
    notes : list of str
        What the checks could not decide, or how they were done.
    passed : bool
        Every condition passed.
    """

    design: Design
    conditions: list[Condition]
    notes: list[str]

    @property
    def passed(self) -> bool:
        """Every condition passed (its margin is >= 0)."""
        return all(c.passed for c in self.conditions)

    @property
    def failed(self) -> list[str]:
        """The names of the conditions that failed."""
        return [c.name for c in self.conditions if not c.passed]

    def to_dict(self) -> dict:
        """The certificate as ``pacgen design --json`` writes it."""
        from pacgen.design.certificate import to_json

        return {**to_json(self.design, self.conditions, self.notes), "passed": self.passed}

    def __iter__(self) -> Iterator[Any]:
        """``design, conditions, notes = pacgen.certify(problem)`` keeps working."""
        return iter((self.design, self.conditions, self.notes))

    def __repr__(self) -> str:
        worst = min(self.conditions, key=lambda c: c.margin, default=None)
        return (f"Certificate(passed={self.passed}, {len(self.conditions)} conditions"
                + (f", smallest margin {worst.margin:.3g} ({worst.name})" if worst is not None else "")
                + (f", failed: {', '.join(self.failed)}" if self.failed else "") + f", {len(self.notes)} notes)")


def certify(problem: Problem, *, boxes: int | None = None) -> Certificate:
    """The stabilizing design and its certificate (terminal controller (13), O_inf (14), (23a)-(23c)).

    Parameters
    ----------
    problem : Problem
    boxes : int, optional
        The design with this box budget for the interval bound of (23a), as the spec's
        ``options.design_boxes`` (``pacgen design --boxes``): a larger one proves more, or finds
        points where (23a) fails, on which M_c is refitted.

    Returns
    -------
    Certificate
        ``.passed``, ``.conditions`` (with margins), ``.notes`` and ``.design``; it also unpacks as
        ``design, conditions, notes``.

    Raises
    ------
    DesignError
        No stabilizing design exists for the problem.
    SpecError
        ``boxes`` is not a positive integer.
    """
    from pacgen.design import certificate

    design, conditions, notes = certificate(problem, boxes=boxes)
    return Certificate(design, list(conditions), list(notes))


# ----------------------------------------------------------------------------- controllers

def reference_controller(problem: Problem, *, ipopt_options: dict | None = None,
                         raise_on_status: bool = False) -> ReferenceController:
    """The IPOPT reference controller of ``problem`` (``solve(x, mu_e, Sigma_e) -> SolveResult``).

    Parameters
    ----------
    problem : Problem
    ipopt_options : dict, optional
        Extra CasADi/IPOPT options (e.g. ``{"ipopt.tol": 1e-12}``).
    raise_on_status : bool
        ``solve`` raises ``StatusError`` on a negative status instead of returning the fallback.

    Returns
    -------
    ReferenceController

    Raises
    ------
    DesignError
        No terminal ingredients can be designed for the problem.
    """
    from pacgen.controllers.reference import ReferenceController

    return ReferenceController(problem, ipopt_options=ipopt_options, raise_on_status=raise_on_status)


def build(problem: Problem, backend: str = "nlp", out: PathLike = "generated", *, prefix: str | None = None,
          precision: str = "double", options: dict | None = None, compile: bool = True,
          cache: PathLike | bool | None = None, **build_options: Any) -> BuildResult:
    """Generate and compile one C controller into ``out/<prefix>/``.

    Parameters
    ----------
    problem : Problem
    backend : str
        ``nlp`` or ``rti`` (``pacgen.backends.NAMES``).
    out : path-like
        Parent folder of the controller's folder.
    prefix : str, optional
        C symbol prefix (default ``<problem name>_<backend>``).
    precision : {"double", "float"}
        Arithmetic of the solver and of the C API.
    options : dict, optional
        Backend options by their keys (nlp: ``pacgen.backends.nlp.SQP_OPTIONS``; rti:
        ``pacgen.backends.rti.DEFAULTS`` / ``OSQP_SETTINGS``; both: ``budget``).
    compile : bool
        Run the generated Makefile.
    cache : path-like or bool, optional
        The build cache (``pacgen.backends.cache``): a folder, True for the default one
        (``$PACGEN_CACHE``, else the user's cache folder), None or False for none.
    **build_options
        The command line's build options by keyword (``solver="sqpmethod"``, ``qp="osqp"``,
        ``rti_iterations=2``, ``budget=40``).

    Returns
    -------
    BuildResult
        Folder, prefix, files, compile time, library and workspace bytes, ``cached``.

    Raises
    ------
    SpecError
        Unknown backend, option, keyword or precision, bad prefix.
    SolverError
        Code generation or compilation failed.
    """
    from pacgen import backends
    from pacgen.backends import cache as build_cache

    _refuse_unknown(build_options, ())
    backends.get(backend, "backend")
    if build_options:
        options = {**(options or {}), **(_selected([backend], build_options)[backend] or {})}
    folder = build_cache.default_dir() if cache is True else (cache or None)
    return backends.build(problem, backend, out, prefix, compile=compile, precision=precision, options=options,
                          cache=folder)


def load_controller(directory: PathLike, *, problem: Problem | None = None, backend: str | None = None,
                    variant: str | None = None, raise_on_status: bool = False) -> CController:
    """The C controller compiled in ``directory`` (a ``pacgen build`` output), loaded with cffi.

    Parameters
    ----------
    directory : path-like
    problem : Problem, optional
        Refuse the library unless it was built for this problem (the digest of every field but
        the name and the ``[simulation]`` scenario; ``pacgen.problem.identity``).
    backend, variant : str, optional
        Refuse the library unless it was built as this backend (``nlp``, ``rti``) and solver
        stack (``stage``, ``sqpmethod``, ``riccati``, ``osqp``).
    raise_on_status : bool
        ``solve`` raises ``StatusError`` on a negative status instead of returning the fallback.

    Returns
    -------
    CController
        The same ``solve``/``reset``/``set_reference`` interface as the reference controller; its
        ``label`` and ``digest`` are read from the library.

    Raises
    ------
    BuildMismatchError
        The library was built for another problem, backend or variant (the message names both).
    SolverError
        ``directory`` is not a build output or its library is missing.
    """
    from pacgen.controllers.cffi_loader import load_controller as _load

    return _load(directory, problem=problem, backend=backend, variant=variant, raise_on_status=raise_on_status)


# ----------------------------------------------------------------------------- jobs

def validate(problem: Problem, controller: CController, *, steps: int | None = None,
             seeds: int = 1) -> BackendReport:
    """The C controller against the IPOPT reference on the same closed-loop data (``pacgen validate``).

    Parameters
    ----------
    problem : Problem
    controller : CController
        From ``load_controller``; it must have been built for ``problem``. A float build (``build(...,
        precision="float")``) is validated as such: its |du| tolerance is the float one, and an
        exact controller at its iteration limit where IPOPT converged fails in either precision.
    steps : int, optional
        Closed-loop steps (default the spec's ``simulation.steps``).
    seeds : int
        Independent noise draws.

    Returns
    -------
    BackendReport
        ``passed``, ``max_abs_du`` and the closed-loop comparison.

    Raises
    ------
    SpecError
        ``steps`` or ``seeds`` below 1.
    BuildMismatchError
        ``controller`` was built for another problem.
    """
    from pacgen.analysis.validate import reference_runs, validate_backend

    _positive(steps=steps, seeds=seeds)
    if hasattr(controller, "check"):
        controller.check(problem)     # before the reference's closed loops
    return validate_backend(problem, controller, reference_runs(problem, steps or problem.steps, seeds))


def simulate(problem: Problem, controller: Any = None, *, steps: int | None = None, seed: int | None = None,
             x0: Any = None, progress: Callable | None = None) -> Trajectory:
    """One closed loop of (11a), (19) and the estimator (20) under ``controller`` (``pacgen simulate``).

    Parameters
    ----------
    problem : Problem
    controller : optional
        A controller of ``problem`` (``reference_controller``, ``load_controller``); default a new
        IPOPT reference.
    steps, seed : int, optional
        Steps and noise seed (default the spec's ``simulation.steps`` and ``simulation.seed``).
    x0 : array-like, shape (nx,), optional
        The initial state (default ``simulation.x0``).
    progress : callable, optional
        ``progress(done, total)`` after each step.

    Returns
    -------
    Trajectory
        x, u, mu, Sigma, xe, y, gamma (9), status, solve times and costs per step; ``to_dict()``,
        ``save(path)``, ``violations``.

    Raises
    ------
    SpecError
        ``steps`` below 1, or ``x0`` of the wrong shape (naming it).
    BuildMismatchError
        ``controller`` is a C controller built for another problem.
    """
    from pacgen.analysis.simulate import simulate as _simulate
    from pacgen.controllers import arguments

    _positive(steps=steps)
    if x0 is not None:
        x0 = arguments.vector(x0, problem.nx, "x0", "nx")
    if controller is None:
        controller = reference_controller(problem)
    elif hasattr(controller, "check"):
        controller.check(problem)
    return _simulate(problem, controller, steps=steps, seed=seed, x0=x0, progress=progress)


MONTECARLO_KEYWORDS = ("runs", "steps", "jobs", "seed", "directory", "scheduler", "resume", "keep", "max_fallback",
                       "prove", "tightening", "terminal_set", "progress", "options")


def montecarlo(problem: Problem, backend: str = "nlp", **kwargs: Any) -> Summary:
    """The statistical check of the chance constraints (4) over many closed loops (``pacgen montecarlo``).

    Parameters
    ----------
    problem : Problem
    backend : str
        ``reference`` (IPOPT), ``nlp`` or ``rti``: a C controller is built once (or taken from
        ``directory``) and loaded by every worker.
    runs : int
        Independent closed loops (default 1000).
    steps, seed : int, optional
        Steps per run and master seed (default the spec's).
    jobs : int, optional
        Worker processes (default all cores; 1 runs here).
    directory : path-like, optional
        A ``pacgen build`` output to run instead of building; refused unless built for ``problem``
        and ``backend`` (and the variant the build options name).
    scheduler : str, optional
        ``local:N`` or a Dask scheduler address.
    resume : path-like, optional
        The campaign's resume file.
    keep : int
        Runs kept with their trajectories (the fan plot; default 100).
    max_fallback : float
        The largest share of steps that may fall back where (8) had a feasible point (the fallback
        steps where it had none are counted apart; default 0.01; 1 turns the check off).
    prove : float, optional
        The margin of the one-sided proof (``Summary.outcome`` ``proved``).
    tightening : str, optional
        Override ``options.tightening`` of the problem.
    terminal_set : bool, optional
        Override ``options.terminal_set``.
    progress : bool
        A progress bar on stderr.
    options : dict, optional
        The backend's build options by their keys (as ``build``).
    **build_options
        The build options by keyword (``qp="osqp"``, ``budget=40``).

    Returns
    -------
    Summary
        ``passed``, ``outcome``, ``rate`` / ``lower`` / ``upper`` per step and constraint,
        ``fallback_share``, ``mean_cost``, ``label`` (read from the library); ``to_dict()``.

    Raises
    ------
    SpecError
        A bad number or keyword, naming it.
    BuildMismatchError
        ``directory`` holds a library built for another problem, backend or variant.
    """
    from pacgen import backends
    from pacgen.analysis import montecarlo as mc

    own = _own(kwargs, MONTECARLO_KEYWORDS)
    names = backends.select(backend, with_reference=True, option="backend")
    if len(names) != 1:
        raise SpecError("backend", f"montecarlo checks one controller at a time: {', '.join(backends.CONTROLLERS)}")
    runs, keep = own.get("runs", 1000), _at_least_zero("keep", own.get("keep", 100))
    _positive(runs=runs, steps=own.get("steps"), jobs=own.get("jobs"))
    max_fallback = _max_fallback(own.get("max_fallback"))
    options = own.get("options")
    if kwargs:
        options = {**(options or {}), **(_selected(names, kwargs)[backend] or {})}
    problem = with_options(problem, own.get("tightening"), own.get("terminal_set"))
    summary = mc.run(problem, backend, runs=runs, steps=own.get("steps"), jobs=own.get("jobs"), seed=own.get("seed"),
                     directory=own.get("directory"), keep=keep, progress=bool(own.get("progress", False)),
                     scheduler=own.get("scheduler"), resume=own.get("resume"), options=options,
                     max_fallback=max_fallback)
    summary.prove = own.get("prove")
    return summary


def with_options(problem: Problem, tightening: str | None = None, terminal_set: bool | None = None) -> Problem:
    """``problem`` with ``options.tightening`` and ``options.terminal_set`` overridden where given.

    Raises
    ------
    SpecError
        An unknown tightening, naming ``tightening``.
    """
    from pacgen.problem import spec

    opts = dict(problem.options)
    if tightening is not None:
        if tightening not in spec.TIGHTENINGS:
            raise SpecError("tightening", f"unknown value {tightening!r}; choose one of {', '.join(spec.TIGHTENINGS)}")
        opts["tightening"] = tightening
    if terminal_set is not None:
        opts["terminal_set"] = bool(terminal_set)
    return problem.with_options(**opts)


@dataclasses.dataclass
class BenchResult:
    """What ``bench`` measured (``pacgen bench --json``).

    Attributes
    ----------
    machine : dict
        CPU, compiler, pinning.
    settings : dict
        Steps, repeats, horizons, loop.
    results : list of dict
        One row per (horizon, controller variant): ``label``, ``N``, median and spread of the solve
        time, memory.
    growth : dict or None
        With two horizons or more: the fitted exponent of the solve time in N per controller.
    """

    machine: dict
    settings: dict
    results: list
    growth: dict | None = None

    def to_dict(self) -> dict:
        """The ``--json`` record."""
        out = {"machine": self.machine, "settings": self.settings, "results": self.results}
        return out if self.growth is None else {**out, "growth": self.growth}

    def table(self) -> str:
        """The text table ``pacgen bench`` prints."""
        from pacgen.analysis.bench import table

        return table(self.to_dict())

    def __repr__(self) -> str:
        rows = ", ".join(f"{r.get('label', r.get('backend'))} N={r.get('N')}" for r in self.results[:6])
        return f"BenchResult({len(self.results)} rows: {rows}{', ...' if len(self.results) > 6 else ''})"


BENCH_KEYWORDS = ("steps", "repeat", "horizons", "cores", "warmup", "loop", "log", "options", "precision")


def bench(problem: Problem, backends: str | Sequence[str] = "all", **kwargs: Any) -> BenchResult:
    """Solve times of the controllers on the spec's closed loop, interleaved in one process (``pacgen bench``).

    Parameters
    ----------
    problem : Problem
    backends : str or list of str
        ``all``, or names of ``reference``, ``nlp``, ``rti``.
    steps : int, optional
        Closed-loop steps per run (default the spec's).
    repeat : int
        Interleaved runs per controller (default 5).
    horizons : list of int, optional
        A horizon sweep.
    cores : "default", None or list of int
        "default" pins to one core, None does not pin, a list pins to those CPUs.
    warmup : int
        Unmeasured runs per controller first (default 1).
    loop : {"python", "c"}
        "c" times the C backends in their generated main.c.
    precision : {"double", "float"}
        Arithmetic of the C backends, as in ``build`` (``pacgen bench --float``); the IPOPT
        reference stays double.
    log : callable, optional
        Receives progress messages.
    options : dict, optional
        Backend name -> its build options.
    **build_options
        The build options by keyword; a variant keyword takes a list to compare variants side by
        side (``solver=["stage", "sqpmethod"]``).

    Returns
    -------
    BenchResult

    Raises
    ------
    SpecError
        A bad number, backend or keyword, naming it.
    """
    from pacgen.analysis import bench as _bench

    own = _own(kwargs, BENCH_KEYWORDS)
    warmup = _at_least_zero("warmup", own.get("warmup", 1))
    choice = [backends] if isinstance(backends, str) else list(backends)
    names = _bench.select_backends(choice)
    options = own.get("options") or _selected(names, kwargs, several=True)
    report = _bench.run(problem, choice, steps=own.get("steps"), repeat=own.get("repeat", 5),
                        horizons=own.get("horizons"), cores=own.get("cores", "default"), warmup=warmup,
                        log=own.get("log"), loop=own.get("loop", "python"), options=options,
                        precision=own.get("precision", "double"))
    return BenchResult(report["machine"], report["settings"], report["results"], report.get("growth"))


@dataclasses.dataclass
class ReportResult:
    """The page ``report`` wrote and its checks (``pacgen report``).

    Attributes
    ----------
    path : Path
        The HTML page.
    checks : list
        One ``Check`` per section: ``section``, ``what``, ``passed`` (None: evidence, no verdict).
    runs : int
        Monte Carlo runs of the page.
    """

    path: Path
    checks: list
    runs: int

    @property
    def passed(self) -> bool:
        """No check failed."""
        return not self.failed

    @property
    def failed(self) -> list:
        """The checks that failed."""
        return [c for c in self.checks if c.passed is False]

    def to_dict(self) -> dict:
        """The page, the runs and every check."""
        return {"path": str(self.path), "runs": self.runs, "passed": self.passed,
                "checks": [dataclasses.asdict(c) for c in self.checks]}

    def __repr__(self) -> str:
        ruled = [c for c in self.checks if c.passed is not None]
        return (f"ReportResult('{self.path}', {len(ruled) - len(self.failed)} of {len(ruled)} checks pass"
                + (f"; failed: {', '.join(c.section for c in self.failed)}" if self.failed else "") + ")")


REPORT_KEYWORDS = ("runs", "quick", "jobs", "max_fallback", "log", "spec", "options")


def report(problem: Problem, out: PathLike = "report", **kwargs: Any) -> ReportResult:
    """One self-contained HTML page with the evidence for one problem (``pacgen report``).

    Parameters
    ----------
    problem : Problem
    out : path-like
        The folder of ``report.html`` (created; checked writable before any work).
    runs : int, optional
        Monte Carlo runs (default 1000, 200 with ``quick``).
    quick : bool
        Fewer steps, runs, horizons and grid points.
    jobs : int, optional
        Worker processes of the Monte Carlo run (default: every core).
    max_fallback : float
        The Monte Carlo check fails above this share of fallback steps where (8) had a feasible
        point (default 0.01).
    log : callable, optional
        Receives one progress message per stage.
    spec : str, optional
        The SPEC shown in the page's rerun commands (default the problem's name).
    options : dict, optional
        Backend name -> its build options.
    **build_options
        The build options by keyword.

    Returns
    -------
    ReportResult

    Raises
    ------
    SpecError
        A bad number, keyword or output folder, naming it.
    """
    from pacgen import backends
    from pacgen.analysis import report as _report

    own = _own(kwargs, REPORT_KEYWORDS)
    quick, runs = bool(own.get("quick", False)), own.get("runs")
    _positive(runs=runs, jobs=own.get("jobs"))
    settings = _report.Settings.make(problem, quick, runs, own.get("jobs"))
    max_fallback = _max_fallback(own.get("max_fallback"))
    options = own.get("options") or _selected(backends.NAMES, kwargs)
    path, checks = _report.write_checked(problem, own.get("spec") or problem.name, out, runs=runs, quick=quick,
                                         log=own.get("log"), settings=settings, options=options,
                                         max_fallback=max_fallback)
    return ReportResult(Path(path), list(checks), settings.runs)


@dataclasses.dataclass
class ConformanceResult:
    """The conformance campaign: every backend against IPOPT over the random family (``pacgen conformance --json``).

    Attributes
    ----------
    problems : int
        Kept problems.
    backends : list of dict
        One record per backend: ``label``, ``problems_passed``, ``fallback_where_reference_solved``, ...
    data : dict
        The whole ``--json`` record.
    """

    problems: int
    backends: list
    data: dict

    @property
    def passed(self) -> bool:
        """Every backend passed every problem and never fell back where the reference solved."""
        return not any(b["fallback_where_reference_solved"] or b["problems_passed"] < self.problems
                       for b in self.backends)

    def to_dict(self) -> dict:
        """The ``--json`` record."""
        return self.data

    def text(self) -> str:
        """The text report ``pacgen conformance`` prints."""
        from pacgen.analysis.conformance import text_report

        return text_report(self.data)

    def __repr__(self) -> str:
        rows = ", ".join(f"{b.get('label', b.get('backend'))} {b['problems_passed']}/{self.problems}"
                         for b in self.backends)
        return f"ConformanceResult(passed={self.passed}, {rows})"


CONFORMANCE_KEYWORDS = ("seed", "steps", "scale", "backends", "jobs", "scheduler", "build_timeout", "log", "resume",
                        "cache", "progress", "options")


def conformance(problems: int = 20, **kwargs: Any) -> ConformanceResult:
    """Every backend against IPOPT over ``problems`` kept problems of the random family (``pacgen conformance``).

    Parameters
    ----------
    problems : int
        Kept problems (default 20).
    seed : int
        First seed of the family (default 0).
    steps : int
        Closed-loop steps per problem (default 40).
    scale : str
        The family's size class (``pacgen.family.SCALES``; default ``full``).
    backends : str
        A backend name or ``all`` (default).
    jobs : int
        Worker processes (default 1).
    scheduler : str, optional
        ``local:N`` or a Dask scheduler address.
    build_timeout : float, optional
        Seconds the compiler may take per controller.
    log : path-like, optional
        The campaign's JSON-lines log; ``resume=True`` continues it.
    cache : path-like or bool, optional
        The build cache (as ``build``).
    progress : bool
        A progress bar on stderr.
    options : dict, optional
        Backend name -> its build options.
    **build_options
        The build options by keyword.

    Returns
    -------
    ConformanceResult

    Raises
    ------
    SpecError
        Naming a bad number, backend or keyword, or a ``log`` of another campaign.
    """
    from pacgen import backends as registry
    from pacgen.analysis import conformance as _conformance
    from pacgen.backends import cache as build_cache

    own = _own(kwargs, CONFORMANCE_KEYWORDS)
    names = registry.select(own.get("backends", "all"), option="backends")
    options = own.get("options") or _selected(names, kwargs)
    cache = own.get("cache")
    result = _conformance.run(problems, seed=own.get("seed", 0), steps=own.get("steps", 40), names=names,
                              jobs=own.get("jobs", 1), progress=bool(own.get("progress", False)),
                              build_timeout=own.get("build_timeout"), scale=own.get("scale", "full"),
                              log=own.get("log"), cache=build_cache.default_dir() if cache is True else (cache or None),
                              scheduler=own.get("scheduler"), resume=bool(own.get("resume", False)), options=options)
    return ConformanceResult(result["problems"], result["backends"], result)
