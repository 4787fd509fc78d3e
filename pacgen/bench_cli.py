"""`pacgen bench` and `pacgen montecarlo`."""

from __future__ import annotations

import json
import sys

from pacgen import spec
from pacgen.errors import SpecError


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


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
    from pacgen import bench

    problem = spec.load(args.spec)
    report = bench.run(problem, args.backend, steps=args.steps, repeat=args.repeat, horizons=args.horizon,
                       cores=_cores(args.cores), warmup=args.warmup, log=None if args.quiet else _log)
    if args.plot:
        bench.plot(report, args.plot)
    if args.json:
        print(json.dumps(report))
    else:
        print(bench.table(report))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def cmd_montecarlo(args):
    from pacgen import bench, montecarlo

    problem = spec.load(args.spec)
    if args.tightening:
        problem = problem.replace(options={**problem.options, "tightening": args.tightening})
    if args.no_terminal_set:
        problem = problem.replace(options={**problem.options, "terminal_set": False})
    backend = bench.select_backends(args.backend)
    if len(backend) != 1:
        raise SpecError("--backend", "montecarlo checks one controller at a time: reference, nlp or rti")
    if not args.quiet:
        _log(f"montecarlo: {args.runs} runs of {problem.name} with the {backend[0]} controller"
             + ("" if backend[0] == "reference" else " (building it once first)"))
    other = montecarlo.load_counts(args.compare) if args.compare else None  # fail before the long run
    summary = montecarlo.run(problem, backend[0], runs=args.runs, steps=args.steps, jobs=args.jobs,
                             seed=args.seed, progress=not args.quiet, keep=args.fan)
    agree = montecarlo.agreement(summary, other) if other is not None else None
    if args.plot:
        montecarlo.plot(problem, summary, args.plot)
    if args.json:
        out = summary.to_dict(per_step=not args.no_per_step)
        out["spec"] = problem.name
        out["tightening"] = problem.options["tightening"]
        out["terminal_set"] = bool(problem.options["terminal_set"])
        if agree is not None:
            out["agreement"] = {"with": str(args.compare), "backend": other.backend, "runs": other.runs, **agree}
        print(json.dumps(out))
    else:
        print(montecarlo.text_report(problem, summary))
        if agree is not None:
            print(montecarlo.agreement_report(summary, other, agree))
        if args.plot:
            print(f"  plot written to {args.plot}")
    return 0 if summary.passed else 1


def register(sub):
    p = sub.add_parser("bench", help="time the controllers on the spec's closed loop (one process, interleaved)")
    p.add_argument("spec", nargs="?", default="paper_input", help="TOML file or built-in example name")
    p.add_argument("--backend", choices=["reference", "nlp", "rti", "all"], nargs="+", default=["all"],
                   help="controllers to time (default all available)")
    p.add_argument("--steps", type=int, help="closed-loop steps per run (default simulation.steps)")
    p.add_argument("--repeat", type=int, default=5, help="interleaved runs per controller (default 5)")
    p.add_argument("--horizon", type=int, nargs="+", metavar="N", help="horizon sweep, e.g. 10 20 40 80")
    p.add_argument("--cores", nargs="+", metavar="CPU",
                   help="pin to these CPU ids (default: one core, the highest-numbered); 'all' to not pin")
    p.add_argument("--warmup", type=int, default=1, help="unmeasured runs per controller first (default 1)")
    p.add_argument("--plot", metavar="FILE.png", help="log-log plot of solve time against N")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("montecarlo", help="Monte Carlo check of the chance constraints with exact intervals")
    p.add_argument("spec", nargs="?", default="paper_input", help="TOML file or built-in example name")
    p.add_argument("--backend", choices=["reference", "nlp", "rti"], default="nlp",
                   help="controller to check (default nlp)")
    p.add_argument("--runs", type=int, default=1000, help="independent closed-loop runs (default 1000)")
    p.add_argument("--steps", type=int, help="steps per run (default simulation.steps)")
    p.add_argument("--jobs", type=int, help="worker processes (default: all cores)")
    p.add_argument("--seed", type=int, help="master seed (default simulation.seed); run i uses "
                   "child i of numpy SeedSequence(seed)")
    p.add_argument("--tightening", choices=["predicted", "causal"], help="override options.tightening")
    p.add_argument("--no-terminal-set", action="store_true",
                   help="override options.terminal_set = false (no terminal constraint (8h))")
    p.add_argument("--fan", type=int, default=100, help="runs kept for the fan plot (default 100)")
    p.add_argument("--plot", metavar="FILE.png", help="violation rate over time against eps, and a fan of runs")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-per-step", action="store_true", help="leave the per-step tables out of --json")
    p.add_argument("--compare", metavar="RUN.json",
                   help="a previous `montecarlo --json` output (same steps): do the two agree within the intervals?")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_montecarlo)
