"""``pacgen sweep``: a grid of specs (dotted keys), each designed, built once, checked and timed."""

from __future__ import annotations

import json

from pacgen import backends
from pacgen.cli.commands import help_of
from pacgen.cli.common import add_backend, add_backend_options, add_jobs, add_output, add_spec, log, selected_options


def sweep_controllers(args) -> list:
    """The controllers a sweep builds: the Monte Carlo one, and every backend when it times them."""
    names = backends.select(args.backend, with_reference=True)
    if args.metric != "montecarlo":
        names += [n for n in backends.NAMES if n not in names]
    return names


def cmd_sweep(args):
    from pacgen.analysis import sweep

    report = sweep.run(args.spec, args.set, runs=args.runs, metric=args.metric, backend=args.backend,
                       steps=args.steps, seed=args.seed, scheduler=args.scheduler, jobs=args.jobs,
                       repeat=args.repeat, log=None if args.quiet else log, progress=not args.quiet,
                       options=selected_options(sweep_controllers(args), args))
    if args.plot:
        sweep.plot(report, args.plot)
    text = json.dumps(report) if args.json else sweep.table(report)
    print(text + (f"\nplot written to {args.plot}" if args.plot and not args.json else ""))
    return 1 if any("error" in r for r in report["results"]) else 0


def register(sub) -> None:
    p = sub.add_parser("sweep", help=help_of("sweep"))
    add_spec(p)
    p.add_argument("--set", action="append", required=True, metavar="KEY=V1,V2,...",
                   help="a dotted spec key and its values, e.g. cost.S=1,5,20, horizon=5,10, "
                        "chance_constraints.0.epsilon=0.05,0.1, options.tightening=predicted,causal (repeatable)")
    p.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs per grid point (default 1000)")
    p.add_argument("--metric", choices=["montecarlo", "bench", "both"], default="montecarlo",
                   help="what each point gets: the Monte Carlo check, the timing of every backend, or both "
                        "(default montecarlo)")
    add_backend(p, "rti", with_reference=True)
    p.add_argument("--steps", type=int, help="steps per run (default simulation.steps)")
    p.add_argument("--seed", type=int, help="master seed of every campaign (default simulation.seed)")
    add_jobs(p)
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask: local:N or tcp://host:8786 (docs/scale.md)")
    p.add_argument("--repeat", type=int, default=3, help="timed closed loops per backend and point (default 3)")
    add_output(p, "--plot", metavar="FILE.png", help="worst violation rate and solve times per grid point")
    add_backend_options(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_sweep)
