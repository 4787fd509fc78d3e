"""The full conformance campaign of docs/conformance.md, grown in rounds so that every family's table
fills at once and a stop at any point leaves a usable, resumable log per family.

    nice -n 19 taskset -c 0 python benchmarks/campaign.py [--rounds 25 50 100 200 300] [--variant default]

Families: 300 small (``--scale small``), 300 full (the default size class, where the Kalman gain (20)
is drawn) and 100 mid (``--scale mid``), seeds from 0, 40 steps, one process. Each family and
variant has one log, ``benchmarks/results/campaign_<scale>_<variant>.jsonl``: a round runs
``pacgen conformance`` with ``--resume`` on it up to the round's count (the mid family to a third
of it), so the committed log is where the next session starts. ``--variant legacy`` runs the
whole-problem stack (``--solver sqpmethod``, ``--qp osqp``). ``--summary`` prints each log's table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pacgen.analysis import conformance
from pacgen.backends import cache

RESULTS = Path(__file__).resolve().parent / "results"
FAMILIES = {"small": 300, "full": 300, "mid": 100}
VARIANTS = {"default": None, "legacy": {"nlp": {"solver": "sqpmethod"}, "rti": {"qp": "osqp"}}}
STEPS = 40


def log_path(scale: str, variant: str) -> Path:
    return RESULTS / f"campaign_{scale}_{variant}.jsonl"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, nargs="+", default=[10, 25, 50, 100, 200, 300],
                    help="kept problems of the small and full families after each round (mid: a third)")
    ap.add_argument("--variant", choices=list(VARIANTS), default="default")
    ap.add_argument("--families", nargs="+", choices=list(FAMILIES), default=list(FAMILIES))
    ap.add_argument("--summary", action="store_true", help="only print the table of every log")
    args = ap.parse_args(argv)
    if args.summary:
        for scale in args.families:
            log = log_path(scale, args.variant)
            if log.is_file():
                kept, discarded = conformance.read_log(log)
                names = sorted({b.backend for o in kept for b in o.backends})
                print(f"## {scale} ({args.variant}): {len(kept)} problems")
                print(conformance.text_report(conformance.summary(kept, discarded, 0, STEPS, names, scale,
                                                                  None, None)))
        return 0
    extra = {} if VARIANTS[args.variant] is None else {"options": VARIANTS[args.variant]}
    for target in args.rounds:
        for scale in args.families:
            count = min(FAMILIES[scale], target if scale != "mid" else max(1, target // 3))
            print(f"campaign: {scale} ({args.variant}) to {count} problems", file=sys.stderr, flush=True)
            conformance.run(count, seed=0, steps=STEPS, progress=True, scale=scale,
                            log=log_path(scale, args.variant), resume=True, cache=cache.default_dir(), **extra)
    return 0


if __name__ == "__main__":
    sys.exit(main())
