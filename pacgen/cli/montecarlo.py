"""``pacgen montecarlo``: the statistical check of the chance constraints (4) over many closed loops."""

from __future__ import annotations

import json
import math

from pacgen import backends
from pacgen.analysis import deadline, engines, mc_report
from pacgen.analysis import statistics as mc_stats
from pacgen.cli.commands import help_of
from pacgen.cli.common import (
    add_backend,
    add_backend_options,
    add_output,
    add_spec,
    check_build_dir,
    log,
    selected_options,
)
from pacgen.errors import SpecError
from pacgen.problem import spec


def cmd_montecarlo(args):
    from pacgen import api

    check_arguments(args)
    problem = spec.load(args.spec)
    if args.tightening:
        problem = problem.with_options(tightening=args.tightening)
    if args.no_terminal_set:
        problem = problem.with_options(terminal_set=False)
    backend = backends.select(args.backend, with_reference=True)
    if len(backend) != 1:
        raise SpecError("--backend", "montecarlo checks one controller at a time: "
                        + ", ".join(backends.CONTROLLERS))
    options = selected_options(backend, args)[backend[0]]
    if not args.quiet:
        log(f"montecarlo: {args.runs} runs of {problem.name} with the {backends.label(backend[0], options)} controller"
             + ("" if backend[0] == "reference" else f" (from {args.dir})" if args.dir else " (building it once first)"))
    other = mc_stats.load_counts(args.compare) if args.compare else None  # fail before the long run
    engines.check_scheduler(args.scheduler)
    summary = api.montecarlo(problem, backend[0], runs=args.runs, steps=args.steps, jobs=args.jobs,
                             seed=args.seed, progress=not args.quiet, keep=args.fan, scheduler=args.scheduler,
                             resume=args.resume, options=options, max_fallback=args.max_fallback,
                             directory=args.dir, prove=args.prove)
    agree = mc_stats.agreement(summary, other) if other is not None else None
    if args.plot:
        mc_report.plot(problem, summary, args.plot)
    if args.json:
        out = summary.to_dict(per_step=not args.no_per_step)
        out["spec"] = problem.name
        out["tightening"] = problem.options["tightening"]
        out["terminal_set"] = bool(problem.options["terminal_set"])
        out.update(engine_fields(summary, args.scheduler))
        if summary.deadline is not None:
            out["deadline"] = summary.deadline
        if agree is not None:
            out["agreement"] = {"with": str(args.compare), "backend": other.backend, "runs": other.runs, **agree}
        print(json.dumps(out))
    else:
        print(mc_report.text_report(problem, summary))
        e = engine_fields(summary, args.scheduler)
        print(f"  engine: {e['engine']}, {e['workers']} worker(s); solves {e['solve_time_s']:.2f} s in all, "
              f"overhead ratio {e['overhead_ratio']:.2f} (wall / (solve time / workers)); peak memory "
              f"{e['peak_memory'].get('main_mb', 0):.0f} MB here, {e['peak_memory'].get('max_worker_mb', 0):.0f} MB per worker"
              + (f"; {len(e['sessions'])} sessions (--resume)" if len(e["sessions"]) > 1 else ""))
        if summary.deadline is not None:
            print("  " + deadline.line(summary.deadline))
        if agree is not None:
            print(mc_report.agreement_report(summary, other, agree))
        if args.plot:
            print(f"  plot written to {args.plot}")
    return 0 if summary.passed else 1


def engine_fields(summary, scheduler) -> dict:
    """How the runs executed: the engine, its workers, the solvers' own time, the overhead ratio
    wall / (solve time / workers) (1 means no time outside the solves), the peak resident memory of
    this process and of each worker process, and the sessions of a resumed campaign."""
    return {"engine": scheduler or ("process pool" if summary.workers > 1 else "in process"),
            "workers": summary.workers, "solve_time_s": summary.solve_time_s,
            "overhead_ratio": summary.overhead_ratio, "peak_memory": summary.peak_memory,
            "sessions": summary.sessions}


DIR_HELP = ("run the controller built in DIR (a `pacgen build` output) instead of building one; refused "
            "(exit 2) when its library was built for another problem, backend or variant")


def check_arguments(args) -> None:
    """Bad numbers fail before anything is built, naming the option."""
    for name in ("runs", "steps", "jobs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise SpecError(f"--{name}", f"must be a positive integer, got {value}")
    if args.fan < 0:
        raise SpecError("--fan", f"must be >= 0, got {args.fan}")
    if args.prove is not None and not (math.isfinite(args.prove) and args.prove >= 0):
        raise SpecError("--prove", f"MARGIN must be a finite number >= 0, got {args.prove}")
    check_build_dir(args.dir)
    if not (math.isfinite(args.max_fallback) and 0 <= args.max_fallback <= 1):
        raise SpecError("--max-fallback", f"RATE must be a fraction of the steps in [0, 1], got {args.max_fallback}")


def register(sub) -> None:
    p = sub.add_parser("montecarlo", help=help_of("montecarlo"))
    add_spec(p)
    add_backend(p, "nlp", with_reference=True)
    p.add_argument("--runs", type=int, default=1000, help="independent closed-loop runs (default 1000)")
    p.add_argument("--steps", type=int, help="steps per run (default simulation.steps)")
    p.add_argument("--jobs", type=int, help="worker processes of the local process pool (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the chunks on Dask: local:N starts a cluster of N "
                   "workers on 127.0.0.1, tcp://host:8786 uses a running scheduler (docs/scale.md)")
    p.add_argument("--seed", type=int, help="master seed (default simulation.seed); run i uses "
                   "child i of numpy SeedSequence(seed)")
    p.add_argument("--tightening", choices=list(spec.TIGHTENINGS),
                   help="override options.tightening ('none': no back-off, a controller known to break (4))")
    p.add_argument("--no-terminal-set", action="store_true",
                   help="override options.terminal_set = false (no terminal constraint (8h))")
    p.add_argument("--fan", type=int, default=100, help="runs kept for the fan plot (default 100)")
    add_output(p, "--plot", metavar="FILE.png", help="violation rate over time against eps, and a fan of runs")
    p.add_argument("--prove", type=float, metavar="MARGIN",
                   help="verdict 'proved' (exit 0) only if the data prove P[violation] <= eps + MARGIN at every "
                   "cell (simultaneous upper bounds), else exit 1; without it the verdict is 'violated' (exit 1) "
                   "when some cell is significantly above eps (family-wise 5%%), else 'not shown violated'")
    p.add_argument("--max-fallback", type=float, metavar="RATE", default=mc_stats.MAX_FALLBACK,
                   help="the largest share of steps that may fall back where the OCP (8) had a feasible point "
                   "(status < 0: the shifted plan or the "
                   "terminal controller, not the certified controller) before the check fails with exit 1 "
                   f"(default {mc_stats.MAX_FALLBACK:g}: a fifth of the examples' eps = 0.05, so the fallback "
                   "inputs alone cannot carry a rate at eps; 1 turns the check off; docs/montecarlo.md)")
    add_backend_options(p)
    p.add_argument("--dir", metavar="DIR", help=DIR_HELP)
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-per-step", action="store_true", help="leave the per-step tables out of --json")
    p.add_argument("--compare", metavar="RUN.json",
                   help="a previous `montecarlo --json` output (same steps): do the two agree within the intervals?")
    add_output(p, "--resume", metavar="FILE.npz",
               help="keep the campaign in FILE as it runs (counts, status counts, one bit per cell and run; "
               "rewritten atomically): Ctrl-C or SIGTERM stops it keeping what is done, and the same command "
               "continues with the runs not done yet; a FILE of other settings is refused (docs/montecarlo.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_montecarlo)
