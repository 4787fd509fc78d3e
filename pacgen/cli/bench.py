"""``pacgen bench``: solve times of the controllers on the spec's closed loop, interleaved in one process."""

from __future__ import annotations

import json

from pacgen.analysis.bench import LOOPS
from pacgen.cli.commands import help_of
from pacgen.cli.common import add_backend, add_backend_options, add_output, add_spec, log, selected_options
from pacgen.errors import SpecError
from pacgen.problem import spec


def _cores(values):
    """--cores: None -> one core (default), "all"/"none" -> no pinning, else CPU ids (1 2 or 0,1)."""
    if values is None:
        return "default"
    if len(values) == 1 and values[0].lower() in ("all", "none"):
        return None
    out = []
    for v in values:
        for part in v.split(","):
            if not part.strip():
                continue
            try:
                out.append(int(part))
            except ValueError:
                raise SpecError("--cores", f"expected CPU ids or 'all', got {v!r}") from None
    if not out:
        raise SpecError("--cores", "expected CPU ids or 'all'")
    return out


def cmd_bench(args):
    from pacgen import api
    from pacgen.analysis import bench

    problem = spec.load(args.spec)
    if args.warmup < 0:
        raise SpecError("--warmup", f"must be >= 0, got {args.warmup}")
    report = api.bench(problem, args.backend, steps=args.steps, repeat=args.repeat, horizons=args.horizon,
                       cores=_cores(args.cores), warmup=args.warmup, log=None if args.quiet else log, loop=args.loop,
                       options=selected_options(bench.select_backends(args.backend), args, several=True)).to_dict()
    if args.plot:
        bench.plot(report, args.plot)
    if args.json:
        print(json.dumps(report))
    else:
        print(bench.table(report))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help=help_of("bench"))
    add_spec(p)
    add_backend(p, "all", with_reference=True, multiple=True)
    add_backend_options(p, several=True)
    p.add_argument("--steps", type=int, help="closed-loop steps per run (default simulation.steps)")
    p.add_argument("--repeat", type=int, default=5, help="interleaved runs per controller (default 5)")
    p.add_argument("--horizon", type=int, nargs="+", metavar="N", help="horizon sweep, e.g. 10 20 40 80")
    p.add_argument("--cores", nargs="+", metavar="CPU",
                   help="pin to these CPU ids (default: one core, the highest-numbered); 'all' to not pin")
    p.add_argument("--warmup", type=int, default=1, help="unmeasured runs per controller first (default 1)")
    p.add_argument("--loop", choices=list(LOOPS), default="python",
                   help="c: time the C backends in their generated main.c (no Python between the steps; "
                   "SCHED_FIFO where permitted, reported in the result); default python")
    add_output(p, "--plot", metavar="FILE.png", help="log-log plot of solve time against N")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    p.set_defaults(func=cmd_bench)
