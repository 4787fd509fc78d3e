"""pacgen: perception-aware chance-constrained MPC (PAC-MPC) to certified C controllers.

The stages, in the order a problem flows through them (docs/architecture.md):
``pacgen.problem`` (spec) -> ``pacgen.model`` -> ``pacgen.design`` -> ``pacgen.ocp`` ->
``pacgen.controllers`` (reference, fallback, cffi loader) and ``pacgen.backends`` (C code
generation) -> ``pacgen.analysis`` (simulate, validate, bench, montecarlo) -> ``pacgen.cli``.

The public API is the names of ``__all__``; each checks its keyword arguments.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pacgen.errors import DesignError, PacgenError, SolverError, SpecError
from pacgen.version import __version__

if TYPE_CHECKING:
    from pacgen.problem.spec import Problem, from_dict

__all__ = ["Problem", "load_problem", "from_dict", "certify", "reference_controller", "build",
           "load_controller", "validate", "SpecError", "DesignError", "SolverError", "PacgenError",
           "__version__"]


def load_problem(source) -> Problem:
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


def certify(problem: Problem):
    """The stabilizing design and its certificate (terminal controller (13), O_inf (14), (23a)-(23c)).

    Parameters
    ----------
    problem : Problem

    Returns
    -------
    tuple
        ``(Design, conditions, notes)``: the design, the checked conditions with their margins, notes.

    Raises
    ------
    DesignError
        No stabilizing design exists for the problem.
    """
    from pacgen.design import certificate

    return certificate(problem)


def reference_controller(problem: Problem, *, ipopt_options: dict | None = None):
    """The IPOPT reference controller of ``problem`` (``solve(x, mu_e, Sigma_e) -> SolveResult``).

    Parameters
    ----------
    problem : Problem
    ipopt_options : dict, optional
        Extra CasADi/IPOPT options (e.g. ``{"ipopt.tol": 1e-12}``).

    Returns
    -------
    ReferenceController

    Raises
    ------
    DesignError
        No terminal ingredients can be designed for the problem.
    """
    from pacgen.controllers.reference import ReferenceController

    return ReferenceController(problem, ipopt_options=ipopt_options)


def build(problem: Problem, backend: str = "nlp", out="generated", *, prefix: str | None = None,
          precision: str = "double", options: dict | None = None, compile: bool = True):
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
        Arithmetic of the solver and of the C API (every backend with ``float_capable`` in
        ``pacgen.backends.REGISTRY``: both today).
    options : dict, optional
        Backend options (nlp: keys of ``pacgen.backends.nlp.SQP_OPTIONS``; rti: keys of
        ``pacgen.backends.rti.DEFAULTS`` / ``OSQP_SETTINGS``; both: ``budget``).
    compile : bool
        Run the generated Makefile.

    Returns
    -------
    BuildResult
        Folder, prefix, files, compile time, library and workspace bytes.

    Raises
    ------
    SpecError
        Unknown backend, option or precision, bad prefix.
    SolverError
        Code generation or compilation failed.
    """
    from pacgen import backends

    return backends.build(problem, backend, out, prefix, compile=compile, precision=precision, options=options)


def load_controller(directory):
    """The C controller compiled in ``directory`` (a ``pacgen build`` output), loaded with cffi.

    Parameters
    ----------
    directory : path-like

    Returns
    -------
    CController
        The same ``solve``/``reset``/``set_reference`` interface as the reference controller.

    Raises
    ------
    SolverError
        ``directory`` is not a build output or its library is missing.
    """
    from pacgen.controllers.cffi_loader import load_controller as _load

    return _load(directory)


def validate(problem: Problem, controller, *, steps: int | None = None, seeds: int = 1):
    """The C controller against the IPOPT reference on the same closed-loop data.

    Parameters
    ----------
    problem : Problem
    controller : CController
        From ``load_controller``.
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
    """
    from pacgen.analysis.validate import reference_runs, validate_backend

    steps = problem.steps if steps is None else steps
    if steps < 1:
        raise SpecError("steps", "must be a positive integer")
    if seeds < 1:
        raise SpecError("seeds", "must be a positive integer")
    return validate_backend(problem, controller, reference_runs(problem, steps, seeds))


def __getattr__(name: str):
    """``Problem`` and ``from_dict`` import the spec module (and numpy) on first use, so that
    ``import pacgen`` (the command line's ``--help`` and ``--version`` among others) stays light."""
    if name in ("Problem", "from_dict"):
        from pacgen.problem import spec

        return getattr(spec, name)
    raise AttributeError(f"module 'pacgen' has no attribute {name!r}")
