"""``pacgen report``: one self-contained HTML page with the evidence for one problem."""

from __future__ import annotations

import math

from pacgen import backends
from pacgen.cli.commands import help_of
from pacgen.cli.common import add_backend_options, add_output, add_spec, log, selected_options
from pacgen.errors import SpecError
from pacgen.problem import spec


def cmd_report(args):
    from pacgen import api
    from pacgen.analysis import report

    problem = spec.load(args.spec)
    settings = report.Settings.make(problem, args.quick, args.runs)  # bad numbers fail before any work
    options = selected_options(backends.NAMES, args)
    if not (math.isfinite(args.max_fallback) and 0 <= args.max_fallback <= 1):
        raise SpecError("--max-fallback", f"RATE must be a fraction of the steps in [0, 1], got {args.max_fallback}")
    result = api.report(problem, args.out, runs=args.runs, quick=args.quick, log=None if args.quiet else log,
                        options=options, max_fallback=args.max_fallback, spec=args.spec)
    path, checks = result.path, result.checks
    failed = [c for c in checks if c.passed is False]
    ruled = [c for c in checks if c.passed is not None]
    print(f"{path} ({settings.runs} Monte Carlo runs{', quick' if args.quick else ''})")
    for c in checks:
        verdict = "evidence" if c.passed is None else ("PASS" if c.passed else "FAIL")
        print(f"  {c.section}: {c.what}: {verdict}" + (f" ({c.detail})" if c.detail else ""))
    print(f"summary: {len(ruled) - len(failed)} of {len(ruled)} checks pass"
          + ("" if not failed else f"; FAILED: {', '.join(f'{c.section} ({c.what})' for c in failed)} (exit 1)"))
    return 1 if failed else 0


def register(sub) -> None:
    from pacgen.analysis.report import QUICK_RUNS, RUNS
    from pacgen.analysis.statistics import MAX_FALLBACK

    p = sub.add_parser("report", help=help_of("report"))
    add_spec(p)
    add_output(p, "--out", "dir", default="report", metavar="DIR", help="folder for report.html (default report)")
    p.add_argument("--runs", type=int, help=f"Monte Carlo runs (default {RUNS}; {QUICK_RUNS} with --quick)")
    p.add_argument("--quick", action="store_true",
                   help="fewer steps, runs, horizons and grid points (under 2 minutes on a shared 2-core VM)")
    p.add_argument("--max-fallback", type=float, metavar="RATE", default=MAX_FALLBACK,
                   help=f"the Monte Carlo check fails above this share of fallback steps (default {MAX_FALLBACK:g}, "
                   "as pacgen montecarlo --max-fallback)")
    add_backend_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    p.set_defaults(func=cmd_report)
