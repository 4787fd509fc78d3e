"""The full conformance campaign of docs/conformance.md, grown in rounds so that every family's table
fills at once and a stop at any point leaves a usable, resumable log per family.

    nice -n 19 taskset -c 0 python benchmarks/campaign.py [--rounds 25 50 100 200 300] [--variants default legacy]

Families: 300 small (``--scale small``), 250 full (the default size class, where the Kalman gain (20)
is drawn) and 150 mid (``--scale mid``), seeds from 0, 40 steps, one process. Each family and
variant has one log, ``benchmarks/results/campaign_<scale>_<variant>[_<tag>].jsonl`` (``--tag``: a
campaign of other solver code starts its own logs, since a log refuses to mix them): a round runs
``pacgen conformance`` with ``--resume`` on it up to the round's count (the mid family to half
of it), so the committed log is where the next session starts. The variant ``legacy`` is the
whole-problem stack (``--solver sqpmethod``, ``--qp osqp``), whose builds take minutes at mid size:
it runs a fifth of each round's count after the defaults' share. ``--summary`` prints each log's table, ``--markdown`` one table of them all (docs/conformance.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pacgen.analysis import conformance
from pacgen.backends import cache

RESULTS = Path(__file__).resolve().parent / "results"
FAMILIES = {"small": 300, "full": 250, "mid": 150}
VARIANTS = {"default": None, "legacy": {"nlp": {"solver": "sqpmethod"}, "rti": {"qp": "osqp"}}}
SHARE = {"default": 1.0, "legacy": 0.2}   # of each round's count
STEPS = 40


def log_path(scale: str, variant: str, tag: str = "") -> Path:
    return RESULTS / f"campaign_{scale}_{variant}{'_' + tag if tag else ''}.jsonl"


def markdown(families, variants, tag: str = "") -> str:
    """docs/conformance.md's table: per family, variant and backend, the problems, the fallbacks where
    IPOPT solved, the agreement within the backend's tolerance, validate's pass rate and the failed
    problems' seeds."""
    rows = ["| family | controller | problems (discarded) | fallbacks where IPOPT solved | agree within tol | "
            "p99 abs du | validate passes | failed seeds |", "|---|---|---:|---:|---:|---:|---:|---|"]
    for scale in families:
        for variant in variants:
            log = log_path(scale, variant, tag)
            if not log.is_file():
                continue
            kept, discarded = conformance.read_log(log)
            names = sorted({b.backend for o in kept for b in o.backends})
            for b in conformance.summary(kept, discarded, 0, STEPS, names, scale, None, None,
                                         VARIANTS[variant])["backends"]:
                n = len(kept)
                rows.append(f"| {scale} | {b['label']} | {n} ({len(discarded)}) | "
                            f"{b['fallback_where_reference_solved']} of {b['steps_reference_solved']} | "
                            f"{100 * b['agree_fraction']:.2f} % (tol {b['tolerance_du']:g}) | "
                            f"{b['max_abs_du_p99']:.2g} | {b['problems_passed']}/{n} "
                            f"({100 * b['problems_passed'] / max(n, 1):.1f} %) | "
                            f"{', '.join(str(f['seed']) for f in b['problems_failed']) or '-'} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, nargs="+", default=[10, 25, 50, 100, 200, 300],
                    help="kept problems of the small and full families after each round (mid: half)")
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=["default"])
    ap.add_argument("--families", nargs="+", choices=list(FAMILIES), default=list(FAMILIES))
    ap.add_argument("--tag", default="", help="the logs' name suffix (campaign_<scale>_<variant>_<tag>.jsonl)")
    ap.add_argument("--summary", action="store_true", help="only print the table of every log")
    ap.add_argument("--markdown", action="store_true",
                    help="only print one markdown table of every log: a row per family and variant")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown(args.families, args.variants, args.tag))
        return 0
    if args.summary:
        for variant in args.variants:
            for scale in args.families:
                log = log_path(scale, variant, args.tag)
                if log.is_file():
                    kept, discarded = conformance.read_log(log)
                    names = sorted({b.backend for o in kept for b in o.backends})
                    print(f"## {scale} ({variant}): {len(kept)} problems")
                    print(conformance.text_report(conformance.summary(kept, discarded, 0, STEPS, names, scale,
                                                                      None, None, VARIANTS[variant])))
        return 0
    for target in args.rounds:
        for variant in args.variants:
            for scale in args.families:
                count = max(1, int(SHARE[variant] * min(FAMILIES[scale], target if scale != "mid" else target // 2)))
                print(f"campaign: {scale} ({variant}) to {count} problems", file=sys.stderr, flush=True)
                conformance.run(count, seed=0, steps=STEPS, progress=True, scale=scale, resume=True, cache=cache.default_dir(), options=VARIANTS[variant],
                                log=log_path(scale, variant, args.tag))
    return 0


if __name__ == "__main__":
    sys.exit(main())
