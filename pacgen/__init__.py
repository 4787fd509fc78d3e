"""pacgen: perception-aware chance-constrained MPC (PAC-MPC) to certified C controllers."""

from pacgen.errors import DesignError, PacgenError, SolverError, SpecError
from pacgen.spec import Problem, from_dict, load

__all__ = ["Problem", "load", "from_dict", "SpecError", "DesignError", "SolverError", "PacgenError",
           "load_controller"]
__version__ = "0.1.0"


def load_controller(directory):
    """A compiled C controller (from ``pacgen build``) with the reference controller's interface."""
    from pacgen.runtime import load as _load

    return _load(directory)
