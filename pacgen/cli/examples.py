"""``pacgen examples`` and ``pacgen init``: the built-in problems and a template spec."""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

from pacgen.cli.commands import help_of
from pacgen.problem import spec

NAME_WIDTH = 14


def description(name: str) -> str:
    """The whole leading comment of built-in ``name`` as one paragraph (its spec's own words)."""
    lines = []
    for line in spec.builtin_text(name).splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    text = " ".join(t for t in lines if t)
    return text.removeprefix("pacgen problem spec:").strip()


def cmd_examples(args) -> int:
    width = max(60, min(shutil.get_terminal_size((100, 24)).columns, 120))
    indent = " " * (NAME_WIDTH + 1)
    for name in spec.BUILTIN:
        print(textwrap.fill(description(name), width, initial_indent=f"{name:{NAME_WIDTH}s} ",
                            subsequent_indent=indent, break_on_hyphens=False, break_long_words=False))
    return 0


def cmd_init(args) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise spec.SpecError("FILE", f"'{path}' exists; use --force to overwrite it")
    path.write_text(spec.template())
    print(f"wrote {path}; edit it, then run: pacgen simulate {path}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("examples", help=help_of("examples"))
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("init", help=help_of("init"))
    p.add_argument("file")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_init)
