"""The backends stage: C code generation, one module per backend, and the one registry of them.

Every consumer (the CLI, ``build``, ``validate``, ``bench``, ``montecarlo``, ``conformance``) reads
``REGISTRY``; a new backend is one module with ``generate(problem, out_dir, prefix, terminal, ...)``
and one entry here.
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

from pacgen.errors import SpecError


@dataclasses.dataclass(frozen=True)
class CliOption:
    """A backend option the command line sets: ``flag`` gives the option ``key`` a value of ``kind``,
    "count" (an integer >= 1), "fraction" (a number in [0, 1)) or "choice" (one of ``choices``).

    ``help`` is completed with the default, read from the backend module's defaults, so the help
    text cannot drift from the code.
    """

    flag: str
    key: str
    metavar: str
    help: str
    kind: str = "count"
    choices: tuple = ()

    @property
    def type(self):
        """The argparse type of the value."""
        return {"count": int, "fraction": float}.get(self.kind, str)

    def check(self, value):
        """``value`` when it is of ``kind``.

        Raises
        ------
        SpecError
            Naming ``flag``.
        """
        if self.kind == "count" and value < 1:
            raise SpecError(self.flag, f"must be a positive integer, got {value}")
        if self.kind == "fraction" and not 0 <= value < 1:
            raise SpecError(self.flag, f"must be a number in [0, 1), got {value}")
        if self.kind == "choice" and value not in self.choices:
            raise SpecError(self.flag, f"unknown value {value!r}; choose one of {', '.join(self.choices)}")
        return value

    @property
    def dest(self) -> str:
        """The argparse attribute of ``flag``."""
        return self.flag.lstrip("-").replace("-", "_")


@dataclasses.dataclass(frozen=True)
class ClosedLoopRule:
    """``validate``'s pass rule for a backend whose per-step input is an approximation of IPOPT's.

    Instead of |du| at every replayed step, the backend's own closed loop, from the same noise,
    must satisfy the chance constraints (4) like the reference loop, end within
    ``final_tolerance`` of the reference's final state and Sigma and cost at most ``cost_margin``
    more; from ``du_iterations`` solver iterations per step (the build option ``iterations``)
    the per-step |du| is checked as well.
    """

    final_tolerance: float
    cost_margin: float
    du_iterations: int


@dataclasses.dataclass(frozen=True)
class Backend:
    """One code-generation backend and everything about it the other stages need.

    ``du_tolerance`` is the largest |u_C - u_IPOPT| at which ``validate`` counts a step as agreeing;
    ``float_capable`` whether ``precision="float"`` is supported; ``has_options`` whether the build
    takes backend options (``options=`` of ``build``); ``defaults`` the name of the module's dict
    of option defaults (with ``BUDGETS`` and ``BUDGET_UNITS``, the default solve budget of each
    variant and its unit: ``budget``, ``budget_unit``);
    ``cli_options`` the command-line flags of its own options; ``closed_loop`` its validation
    rule when the per-step |du| alone does not decide (None: |du| <= ``du_tolerance``);
    ``variant_key`` the build option that picks the solver stack (its value names the variant in
    every table, legend, JSON record and report: ``label``); ``real_time`` whether a step does a
    fixed number of QPs, as a controller run at a sampling rate must: the report's Monte Carlo runs
    the first such backend (a choice that no machine's load or speed changes).
    """

    name: str
    module: str
    summary: str
    du_tolerance: float
    float_capable: bool
    has_options: bool
    defaults: str
    cli_options: tuple = ()
    closed_loop: ClosedLoopRule | None = None
    variant_key: str = ""
    real_time: bool = False

    def generator(self):
        """The backend's ``generate`` function (its module is imported on first use)."""
        return importlib.import_module(self.module).generate

    def default(self, key: str):
        """The default of the build option ``key`` (from the module's ``defaults`` dict)."""
        return getattr(importlib.import_module(self.module), self.defaults)[key]

    def variants(self) -> tuple:
        """The solver stacks of this backend, the default first."""
        option = next(o for o in self.cli_options if o.key == self.variant_key)
        first = self.default(self.variant_key)
        return (first,) + tuple(c for c in option.choices if c != first)

    def budget(self, variant: str | None = None) -> int:
        """The default solve budget of ``variant`` (the default variant when None)."""
        return importlib.import_module(self.module).BUDGETS[variant or self.variant()]

    def budget_unit(self, variant: str | None = None) -> str:
        """What the solve budget of ``variant`` counts."""
        return importlib.import_module(self.module).BUDGET_UNITS[variant or self.variant()]

    def variant(self, options=None) -> str:
        """The solver stack a build with ``options`` uses (the default when not set): "stage" or
        "sqpmethod" for nlp, "riccati" or "osqp" for rti."""
        given = dict(getattr(options, "overrides", None) or options or {})
        return str(given.get(self.variant_key) or self.default(self.variant_key))

    def label(self, options=None) -> str:
        """The name of a build in tables and legends: ``nlp (stage)``, ``rti (osqp)``."""
        return f"{self.name} ({self.variant(options)})"

    def flags(self, options=None) -> str:
        """The command-line flags that give a build ``options`` (" --solver stage --budget 40"), for
        the commands a report or a campaign prints to rerun it."""
        given = dict(getattr(options, "overrides", None) or options or {})
        flag = {"budget": "--budget"} | {o.key: o.flag for o in self.cli_options}
        return "".join(f" {flag[k]} {given[k]}" for k in sorted(given) if k in flag)


REGISTRY = {
    "nlp": Backend("nlp", "pacgen.backends.nlp", "exact NLP: an SQP to convergence, generated C (the stage "
                   "SQP on the stage QP core, or CasADi's sqpmethod + qrqp for the whole horizon)",
                   du_tolerance=1e-5, float_capable=True, has_options=True, defaults="SQP_OPTIONS",
                   cli_options=(CliOption("--solver", "solver", "SOLVER",
                                          "the SQP: stage (pacgen's, on the stage functions and the stage QP core "
                                          "pacgen_qp.h, code independent of N, reentrant) or sqpmethod (CasADi's, "
                                          "generated for the whole horizon, with qrqp)", kind="choice",
                                          choices=("stage", "sqpmethod")),),
                   variant_key="solver"),
    "rti": Backend("rti", "pacgen.backends.rti", "real-time iteration: a few QPs per step, generated C (the "
                   "stage QP core's Riccati interior point, or OSQP's ADMM for the whole horizon)",
                   du_tolerance=1e-3, float_capable=True, has_options=True, defaults="DEFAULTS",
                   cli_options=(CliOption("--rti-iterations", "iterations", "K", "QP iterations per sampling time"),
                                CliOption("--rti-startup-iterations", "startup_iterations", "K",
                                          "QP iterations at the first step, at most"),
                                CliOption("--rti-startup-tol", "startup_tol", "TOL",
                                          "the start-up stops at a solved QP whose step ||z - z_bar|| / (1 + ||z||) "
                                          "is below TOL; 0: always the full count", kind="fraction"),
                                CliOption("--rti-admm-cap", "rti_max_iter", "N",
                                          "--qp osqp: ADMM iterations per QP of an RTI step (bounds the step time)"),
                                CliOption("--rti-max-qps", "rti_max_qps", "K",
                                          "QPs per RTI step at most: after the --rti-iterations QPs, one more, "
                                          "linearized at the last solution, while its step is large, within the "
                                          "step's solver budget; at most --rti-iterations: off"),
                                CliOption("--qp", "qp", "SOLVER", "the QP solver: riccati (the stage QP core "
                                          "pacgen_qp.h on the stage functions, code independent of N) or osqp "
                                          "(OSQP's generated ADMM on the whole-horizon QP)", kind="choice",
                                          choices=("riccati", "osqp"))),
                   closed_loop=ClosedLoopRule(final_tolerance=1e-3, cost_margin=0.05, du_iterations=20),
                   variant_key="qp", real_time=True),
}
NAMES = tuple(REGISTRY)
REAL_TIME = next((n for n, b in REGISTRY.items() if b.real_time), NAMES[0])
REFERENCE = "reference"
CONTROLLERS = (REFERENCE,) + NAMES   # what bench / montecarlo / validate can run
FLOAT_DU_TOLERANCE = 1e-3            # precision="float": about 7 significant digits through the SQP


def get(name: str, option: str = "--backend") -> Backend:
    """The registered backend ``name``.

    Raises
    ------
    SpecError
        Naming ``option`` when ``name`` is not registered.
    """
    if name not in REGISTRY:
        raise SpecError(option, f"unknown backend {name!r}; choose one of {', '.join(NAMES)}")
    return REGISTRY[name]


def variant(name: str, options=None) -> str:
    """The variant of controller ``name`` built with ``options`` (``Backend.variant``); the IPOPT
    reference has one, named ``reference``."""
    return REGISTRY[name].variant(options) if name in REGISTRY else name


def label(name: str, options=None) -> str:
    """The name of controller ``name`` built with ``options`` in tables, legends, JSON records and
    reports (``Backend.label``: ``nlp (stage)``); the IPOPT reference is ``reference``."""
    return REGISTRY[name].label(options) if name in REGISTRY else name


def select(choice: str, with_reference: bool = False, option: str = "--backend") -> list:
    """The controller names that ``choice`` means: one name, or ``all``.

    Parameters
    ----------
    choice : str
        A backend name, ``reference`` (when ``with_reference``) or ``all``.
    with_reference : bool
        Whether the IPOPT reference counts as a choice (and is part of ``all``).

    Returns
    -------
    list of str

    Raises
    ------
    SpecError
        For an unknown name, naming ``option``.
    """
    known = CONTROLLERS if with_reference else NAMES
    if choice == "all":
        return list(known)
    if choice not in known:
        raise SpecError(option, f"unknown backend {choice!r}; choose one of {', '.join(known)}, all")
    return [choice]


def build(problem, backend: str, out, prefix: str | None = None, compile: bool = True, terminal=None,
          precision: str = "double", options=None, compile_timeout: float | None = None, target: str = "host",
          cache=None):
    """Generate (and compile) one backend into ``out/<prefix>/``.

    Parameters
    ----------
    problem : Problem
    backend : str
        A name of ``REGISTRY``.
    out : path-like
        The parent folder; the controller goes to ``out/<prefix>/``.
    prefix : str, optional
        The C symbol prefix, ``<problem name>_<backend>`` by default.
    compile : bool
        Run the generated Makefile (static and shared library).
    terminal : Terminal, optional
        Terminal ingredients; designed from the problem when None.
    precision : {"double", "float"}
        Arithmetic of the generated solver (float only where the backend supports it).
    options : dict, optional
        Backend options: nlp, keys of ``nlp.SQP_OPTIONS``; rti, of ``rti.DEFAULTS`` / ``rti.OSQP_SETTINGS``
        (or an ``RtiOptions``).
    compile_timeout : float, optional
        Seconds the compiler may take (no limit by default).
    target : str
        A name of ``targets.REGISTRY``: "host" (``.so`` and ``.a``) or a cross target (``.a``, its
        footprint in ``BuildResult.footprint`` and the firmware's Makefile fragment and CMake
        toolchain file).
    cache : path-like, optional
        A build cache folder (``pacgen.backends.cache``): a compiled build whose key is there is
        copied from it (``BuildResult.cached``), a new one is stored. None: no cache.

    Returns
    -------
    BuildResult

    Raises
    ------
    SpecError
        Unknown backend or target, bad prefix, unsupported precision or options.
    SolverError
        Code generation or the compiler failed, or the compiler ran out of ``compile_timeout``
        (``targets.ToolchainError`` when the target's compiler is not installed).
    """
    from pacgen.backends import precision as prec
    from pacgen.backends import targets
    from pacgen.backends.result import BuildResult, check_prefix, default_prefix

    spec = get(backend)
    tgt = targets.get(target)
    if compile and tgt.name != targets.HOST:
        targets.check_toolchain(tgt)
    prefix = check_prefix(prefix or default_prefix(problem, backend))
    precision = prec.check(precision)
    if precision == "float" and not spec.float_capable:
        raise SpecError("--float", f"single precision is not available for the {backend} backend")
    kwargs = {}
    if spec.float_capable:
        kwargs["precision"] = precision
    if options is not None:
        if not spec.has_options:
            raise SpecError("options", f"the {backend} backend takes no build options")
        kwargs["options"] = options
    out_dir = Path(out) / prefix
    if cache is not None and compile:
        from pacgen.backends import cache as build_cache

        folder = build_cache.check_dir(cache)
        digest = build_cache.key(problem, backend, prefix, precision, options, tgt.name, tgt.tool("gcc"), terminal)
        hit = build_cache.fetch(folder, digest, out_dir)
        if hit is not None:
            return BuildResult(out_dir, prefix, hit["files"], hit["compile_time_s"], hit["library_bytes"],
                               hit["workspace_bytes"], tgt.name, hit["footprint"], cached=True, cache_key=digest,
                               certificate=hit.get("certificate"))
    from pacgen.backends.common import compile_dir

    files = spec.generator()(problem, out_dir, prefix, terminal, **kwargs)
    seconds = compile_dir(out_dir, prefix, compile_timeout, targets.make_args(tgt, prefix)) if compile else 0.0
    lib = out_dir / f"lib{prefix}.a"
    ws, footprint = 0, None
    if tgt.name != targets.HOST:
        sources = [f for f in files if f.endswith(".c") and f != "main.c"]
        includes = sorted({str(Path(f).parent) for f in files if f.endswith(".h") and "/" in f})
        files = sorted(files + targets.firmware_files(tgt, out_dir, prefix, sources, includes))
        if compile:
            footprint = targets.footprint(tgt, out_dir, prefix).as_dict()
            ws = footprint["workspace_bytes"]
    elif compile:
        from pacgen.controllers.cffi_loader import workspace_bytes

        ws = workspace_bytes(out_dir)
    result = BuildResult(out_dir, prefix, files, seconds, lib.stat().st_size if lib.exists() else 0, ws,
                         tgt.name, footprint)
    if cache is not None and compile:
        build_cache.store(folder, digest, out_dir, {k: v for k, v in dataclasses.asdict(result).items()
                                                    if k not in ("directory", "prefix", "target", "cached",
                                                                 "cache_key", "certificate")})
        result.cache_key = digest
    return result
