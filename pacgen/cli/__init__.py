"""The ``pacgen`` command line. Exit codes: 0 ok, 1 solver/compiler failure, 2 bad input.

Each sub-command lives in its own module with a ``register(subparsers)`` function; ``COMMANDS``
is the one list of them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pacgen.cli.common import check_outputs
from pacgen.errors import PacgenError
from pacgen.version import __version__

COMMANDS = ("examples", "random_spec", "simulate", "design", "build", "target_test", "validate", "bench", "montecarlo",
            "sweep", "conformance", "report", "cache")
# the commands that build or run a C controller: each takes every build option of the registry
# (``common.add_backend_options``), read and checked by ``common.backend_options``
CONTROLLER_COMMANDS = ("build", "target_test", "validate", "bench", "montecarlo", "sweep", "conformance", "report")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command of ``COMMANDS``."""
    parser = argparse.ArgumentParser(prog="pacgen", description="Perception-aware chance-constrained MPC: "
                                     "reference, stabilizing design, C code generation and validation.")
    parser.add_argument("--version", action="version", version=f"pacgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"pacgen.cli.{name}").register(sub)
    return parser


def command_list(parser: argparse.ArgumentParser) -> str:
    """The usage line and every command with its one-line help, as ``pacgen`` alone prints them."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    width = max(len(a.dest) for a in sub._choices_actions)
    lines = ["usage: pacgen COMMAND [SPEC] [options]   (pacgen COMMAND --help: its options; "
             "pacgen --version)", "", "commands:"]
    lines += [f"  {a.dest.ljust(width)}  {a.help}" for a in sub._choices_actions]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run one command; returns its exit code (never raises for a user error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        print(command_list(parser))
        return 2
    try:
        check_outputs(args)
        return args.func(args)
    except PacgenError as exc:
        print(f"pacgen {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (OSError, KeyboardInterrupt) as exc:
        print(f"pacgen {args.command}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, OSError) else 130


if __name__ == "__main__":
    sys.exit(main())
