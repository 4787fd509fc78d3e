"""The one list of ``pacgen``'s commands: each command's name, the module that registers it and
its one-line help.

It imports nothing, so that ``pacgen``, ``pacgen --help`` and ``pacgen --version`` list the
commands without importing a command's module (and with it numpy, scipy or CasADi); a command's
module is imported when that command runs or when its own ``--help`` is asked for.
"""

from __future__ import annotations

# name -> (module of pacgen.cli that registers it, one-line help); a module's commands are adjacent
COMMANDS = {
    "examples": ("examples", "list the built-in example problems with their descriptions"),
    "init": ("examples", "write a commented template spec"),
    "random-spec": ("random_spec", "draw a commented spec from the random problem family (docs/problems.md)"),
    "simulate": ("simulate", "run the closed loop with the IPOPT reference controller"),
    "design": ("design", "terminal controller, O_inf, Corollary 3 weights and their certificate"),
    "build": ("build", "generate and compile the C controller(s)"),
    "target-test": ("target_test", "run the closed loop on a microcontroller under QEMU against the host build"),
    "validate": ("validate", "check the C controllers against the IPOPT reference"),
    "bench": ("bench", "time the controllers on the spec's closed loop (one process, interleaved)"),
    "montecarlo": ("montecarlo", "Monte Carlo check of the chance constraints with exact intervals"),
    "sweep": ("sweep", "a grid of specs: Monte Carlo check and/or timing per grid point"),
    "conformance": ("conformance", "every backend against IPOPT on a random family of problems"),
    "report": ("report", "one HTML page: problem, design, closed loop, validation, timing, Monte Carlo"),
    "cache": ("cache", "the build cache: what it holds (info) or empty it (clear)"),
}
# the modules, in the order of their commands
MODULES = tuple(dict.fromkeys(module for module, _ in COMMANDS.values()))
# the commands' modules that build or run a C controller: each takes every build option of the
# registry (``common.add_backend_options``), read and checked by ``common.backend_options``
CONTROLLER_COMMANDS = ("build", "target_test", "validate", "bench", "montecarlo", "sweep", "conformance", "report")


def help_of(name: str) -> str:
    """The one-line help of the command ``name``."""
    return COMMANDS[name][1]
