"""``pacgen random-spec --seed S [--scale full|small|mid] [--out FILE.toml] [--force]``: one draw of the random problem family.

The family is defined in :mod:`pacgen.family` (and docs/problems.md). Exit codes: 0 written,
2 bad input (a negative seed, or FILE exists without --force).
"""

from __future__ import annotations

import sys
from pathlib import Path

from pacgen.cli.commands import help_of
from pacgen.cli.common import add_output, add_scale
from pacgen.errors import SpecError
from pacgen.problem.spec import MAX_DIMENSION


def register(subparsers):
    p = subparsers.add_parser("random-spec", help=help_of("random-spec"))
    p.add_argument("--seed", type=int, required=True, help="non-negative seed; the same seed gives the same text")
    add_scale(p)
    add_output(p, "--out", metavar="FILE.toml", help="write the spec here instead of printing it")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.set_defaults(func=cmd_random_spec)


def cmd_random_spec(args) -> int:
    from pacgen import family

    if not 0 <= args.seed <= MAX_DIMENSION["seed"]:
        raise SpecError("--seed", f"must be an integer from 0 to {MAX_DIMENSION['seed']}, got {args.seed}")
    text = family.draw(args.seed, args.scale)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    path = Path(args.out)
    if path.exists() and not args.force:
        raise SpecError("--out", f"'{path}' exists; use --force to overwrite it")
    path.write_text(text)
    print(f"wrote {path}; check it with: pacgen design {path}")
    return 0
