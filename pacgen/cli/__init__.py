"""The ``pacgen`` command line. Exit codes: 0 ok, 1 solver/compiler failure, 2 bad input.

Each sub-command lives in its own module with a ``register(subparsers)`` function;
``pacgen.cli.commands.COMMANDS`` is the one list of them, with their one-line help, so that the
command list and ``--version`` need no command's module.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pacgen.cli.commands import COMMANDS, CONTROLLER_COMMANDS, MODULES
from pacgen.errors import PacgenError
from pacgen.version import __version__

__all__ = ["COMMANDS", "CONTROLLER_COMMANDS", "MODULES", "build_parser", "main"]


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of every command of ``COMMANDS``.

    With ``command`` (a name of ``COMMANDS``, or "" for none) only that command's module is
    imported and registers its options; the others are there by name and help alone, which is
    all the top-level help and an invalid-choice error need.
    """
    parser = argparse.ArgumentParser(prog="pacgen", description="Perception-aware chance-constrained MPC: "
                                     "reference, stabilizing design, C code generation and validation.")
    parser.add_argument("--version", action="version", version=f"pacgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = set(MODULES) if command is None else {COMMANDS[command][0]} if command else set()
    for name, (module, text) in COMMANDS.items():
        if name in sub.choices:              # registered with another command of its module
            continue
        if module in wanted:
            importlib.import_module(f"pacgen.cli.{module}").register(sub)
        else:
            sub.add_parser(name, help=text)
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
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    named = next((a for a in argv if not a.startswith("-")), "")
    parser = build_parser(named if named in COMMANDS else "")
    args = parser.parse_args(argv)
    if args.command is None:
        print(command_list(parser))
        return 2
    from pacgen.cli.common import check_outputs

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
