"""The design certificate on the random family: which kept draws pass Corollary 3.

    python benchmarks/certificate_family.py [--count 200] [--start 0] [--out FILE.json] [--select state|all]

For each seed: the draw (``family.load``); with ``--select state`` (default) only the draws with a
Luenberger gain, ``cost.W = "auto"`` and a state-dependent D^e; ``design.certificate`` (the
synthesis included) with its CPU time (``time.process_time``); the draw counts if ``family.keep``
keeps it (IPOPT solves step 0); then whether it passes, its failing conditions with their
remedies, the (23a) relative margin, which kind of check (23a) has (``bound``: the interval bound
over all of Z_f; ``sampled``) and the fit / adversarial search rounds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import casadi as ca


def state_dependent(problem) -> bool:
    from pacgen.model import Model

    m = Model(problem)
    x = ca.SX.sym("x", problem.nx)
    u, xe = ca.SX.sym("u", problem.nu), ca.SX.sym("xe", problem.ne)
    _, D = m.sensing(x, u, xe)
    return bool(ca.depends_on(ca.vec(D), x))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--select", choices=["state", "all"], default="state")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-keep", action="store_true", help="skip the IPOPT step-0 check of family.keep")
    args = ap.parse_args(argv)
    from pacgen import design, family
    from pacgen.errors import DesignError

    rows = []
    for seed in range(args.start, args.start + args.count):
        p = family.load(seed)
        if args.select == "state" and not (p.gain == "luenberger" and isinstance(p.W, str) and state_dependent(p)):
            continue
        t = time.process_time()
        try:
            d, conds, _ = design.certificate(p)     # synthesis and certificate, timed together
        except DesignError as exc:
            rows.append({"seed": seed, "error": str(exc)})
            print(seed, "no design:", exc, flush=True)
            continue
        cpu = time.process_time() - t
        if not args.no_keep and family.keep(seed)[0] is None:
            print(seed, "discarded:", family.keep(seed)[1], flush=True)
            continue
        failing = [c for c in conds if not c.passed]
        a = next(c for c in conds if c.name.startswith("(23a)"))
        rows.append({"seed": seed, "passed": not failing, "failing": [c.name for c in failing],
                     "remedies": [c.remedy for c in failing], "margin_23a": a.margin, "detail_23a": a.detail,
                     "check_23a": a.check,
                     "fit_rounds": d.fit_rounds, "cpu_s": cpu})
        print(seed, "PASS" if not failing else "FAIL", f"{a.margin:+.3e}", a.check, a.detail, f"{cpu:.2f} s",
              flush=True)
    ok = sum(1 for r in rows if r.get("passed"))
    bound = sum(1 for r in rows if r.get("passed") and r.get("check_23a") == "bound")
    print(f"passed {ok} of {len(rows)}; (23a) proven by the interval bound on {bound}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
