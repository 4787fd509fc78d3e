"""``pacgen conformance``: every backend against IPOPT over the random problem family."""

from __future__ import annotations

import json

from pacgen import api, backends
from pacgen.cli import common
from pacgen.cli.commands import help_of
from pacgen.cli.common import add_backend, add_backend_options, add_cache, add_output, add_scale


def cmd_conformance(args) -> int:
    """Runs ``pacgen.conformance`` and prints its text report or JSON; exit 1 when a backend failed."""
    names = backends.select(args.backend)
    result = api.conformance(args.problems, seed=args.seed, steps=args.steps, backends=args.backend,
                             jobs=args.jobs, progress=not args.quiet, build_timeout=args.build_timeout,
                             scale=args.scale, log=args.log, cache=common.cache_dir(args),
                             scheduler=args.scheduler, resume=args.resume,
                             options=common.selected_options(names, args))
    print(json.dumps(result.to_dict()) if args.json else result.text())
    return 0 if result.passed else 1


def register(sub) -> None:
    p = sub.add_parser("conformance", help=help_of("conformance"))
    p.add_argument("--problems", type=int, default=20, help="kept problems of the family (default 20)")
    p.add_argument("--seed", type=int, default=0, help="first seed of the family (default 0)")
    p.add_argument("--steps", type=int, default=40, help="closed-loop steps per problem (default 40)")
    add_scale(p)
    add_backend(p, "all")
    p.add_argument("--jobs", type=int, default=1, help="worker processes, one problem each (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the problems on Dask instead: local:N starts a cluster "
                   "of N workers on 127.0.0.1, tcp://host:8786 uses a running scheduler (docs/scale.md)")
    p.add_argument("--build-timeout", type=float, metavar="S",
                   help="seconds the compiler may take per controller; longer fails that problem (default none)")
    add_output(p, "--log", metavar="FILE.jsonl", help="append each problem's outcome to FILE as it arrives "
               "(a new file; an existing one only with --resume)")
    p.add_argument("--resume", action="store_true", help="continue the campaign of --log FILE: keep its outcomes "
                   "and run only the seeds it lacks (same --seed, --steps, --scale, --backend, the build options, --build-timeout)")
    add_backend_options(p)
    add_cache(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_conformance)
