"""``pacgen examples`` and ``pacgen init``: the built-in problems and a template spec."""

from __future__ import annotations

from pathlib import Path

from pacgen.problem import spec


def cmd_examples(args) -> int:
    for name in spec.BUILTIN:
        first = spec.builtin_text(name).splitlines()[0].lstrip("# ")
        print(f"{name:14s} {first}")
    return 0


def cmd_init(args) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise spec.SpecError("FILE", f"'{path}' exists; use --force to overwrite it")
    path.write_text(spec.template())
    print(f"wrote {path}; edit it, then run: pacgen simulate {path}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("examples", help="list the built-in example problems")
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("init", help="write a commented template spec")
    p.add_argument("file")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_init)
