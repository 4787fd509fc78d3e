"""pacgen: perception-aware chance-constrained MPC (PAC-MPC) to certified C controllers.

``pacgen.load_problem(SPEC)`` reads a spec (TOML path or built-in name); ``pacgen.load(DIR)``
loads a controller compiled by ``pacgen build`` with the reference controller's interface.
"""

from pacgen.errors import DesignError, PacgenError, SolverError, SpecError
from pacgen.spec import Problem, from_dict
from pacgen.spec import load as load_problem

__all__ = ["Problem", "load", "load_problem", "from_dict", "SpecError", "DesignError", "SolverError",
           "PacgenError"]
__version__ = "0.1.0"


def load(directory):
    """The C controller compiled in ``directory`` (a ``pacgen build`` output), via cffi."""
    from pacgen.runtime import load as _load

    return _load(directory)
