"""pacgen: perception-aware chance-constrained MPC (PAC-MPC) to certified C controllers.

The stages, in the order a problem flows through them (docs/architecture.md):
``pacgen.problem`` (spec) -> ``pacgen.model`` -> ``pacgen.design`` -> ``pacgen.ocp`` ->
``pacgen.controllers`` (reference, fallback, cffi loader) and ``pacgen.backends`` (C code
generation) -> ``pacgen.analysis`` (simulate, validate, bench, montecarlo) -> ``pacgen.cli``.

The public API is the names of ``__all__`` (``pacgen.api``, docs/python.md); each checks its
keyword arguments.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pacgen.api import (
    BenchResult,
    Certificate,
    ConformanceResult,
    ReportResult,
    bench,
    build,
    certify,
    conformance,
    load_controller,
    load_problem,
    montecarlo,
    reference_controller,
    report,
    simulate,
    validate,
)
from pacgen.errors import BuildMismatchError, DesignError, PacgenError, SolverError, SpecError, StatusError
from pacgen.version import __version__

if TYPE_CHECKING:
    from pacgen.problem.spec import Problem, from_dict

__all__ = ["Problem", "load_problem", "from_dict", "certify", "Certificate", "reference_controller", "build",
           "load_controller", "validate", "simulate", "montecarlo", "bench", "BenchResult", "report", "ReportResult",
           "conformance", "ConformanceResult", "SpecError", "DesignError", "SolverError", "BuildMismatchError",
           "StatusError", "PacgenError", "__version__"]


def __getattr__(name: str) -> Any:
    """``Problem`` and ``from_dict`` import the spec module (and numpy) on first use, so that
    ``import pacgen`` (the command line's ``--help`` and ``--version`` among others) stays light."""
    if name in ("Problem", "from_dict"):
        from pacgen.problem import spec

        return getattr(spec, name)
    raise AttributeError(f"module 'pacgen' has no attribute {name!r}")
