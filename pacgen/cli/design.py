"""``pacgen design [SPEC] [--json]``: the stabilizing design and its certificate (Sections III-IV).

Exit codes: 0 every condition passes, 2 no (certified) stabilizing design (a DesignError, or a
condition that fails; the message says which and why).
"""

from __future__ import annotations

import json
import time

import numpy as np

from pacgen.cli.commands import help_of
from pacgen.cli.common import add_spec
from pacgen.errors import DesignError, SpecError
from pacgen.problem import spec


def register(subparsers):
    p = subparsers.add_parser("design", help=help_of("design"))
    add_spec(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--boxes", type=int, default=None, metavar="N",
                   help=f"the design with N boxes for the interval bound of (23a), as options.design_boxes = N "
                        "in the spec (a larger N proves more, or finds points where (23a) fails, on which M_c "
                        f"is refitted; default: the spec's options.design_boxes, {spec.OPTION_DEFAULTS['design_boxes']} unless set)")
    p.set_defaults(func=cmd_design)


def _m(a) -> str:
    a = np.atleast_2d(np.asarray(a, float))
    return "[" + "; ".join(" ".join(f"{v:.6g}" for v in row) for row in a) + "]"


def cmd_design(args) -> int:
    from pacgen import design

    problem = spec.load(args.spec)
    if args.boxes is not None and args.boxes < 1:
        raise SpecError("--boxes", f"must be a positive integer, got {args.boxes}")
    t0 = time.perf_counter()
    d, conds, notes = design.certificate(problem, boxes=args.boxes)
    elapsed = time.perf_counter() - t0
    failed = [c for c in conds if not c.passed]
    risk = design.reference_risk(problem)
    if args.json:
        out = design.to_json(d, conds, notes)
        out["seconds"] = elapsed
        out["reference_violation"] = risk
        print(json.dumps(out))
    else:
        o = d.o_inf
        Hx, Hr, He, h = o.terminal_rows()
        print(f"pacgen design: {problem.name} ({elapsed:.2f} s)")
        print(f"  terminal controller (13): kappa_f = K_f x + F_f r, "
              f"K_f = {_m(d.K_f)} ({'given' if problem.K_f is not None else 'LQR'}), F_f = {_m(d.F_f)}")
        print(f"  O_inf (14): {o.n_rows} rows ({len(h)} in the terminal constraint (8h)"
              f"{'' if problem.options['terminal_set'] else ', switched off by options.terminal_set'}), "
              f"determination index {o.index}, {o.lps} LPs; eta <= eta_hi = {_m(o.eta_hi)}, "
              f"chance rows inactive for eta <= eta_lo = {_m(o.eta_lo)}")
        print(f"  Corollary 3: theta_Lambda = {d.theta_Lambda:.6g}, rho = {d.rho:.6g}, "
              f"W_c = {d.W_c:.6g} ({d.sources['W']}), S_c = {d.S_c:.6g}")
        print(f"               M_c = {_m(d.M_c)}, P_c = {_m(d.P_c)} ({d.sources['P']})")
        print("  conditions (margin >= 0 passes; exact: an LP, eigenvalue or structural check on the whole set, "
              "bound: an interval bound on the whole set, sampled: evidence from points of it):")
        for c in conds:
            print(f"    {'PASS' if c.passed else 'FAIL'}  {c.margin:+.4e}  {c.check:7s}  {c.name}"
                  + (f"  [{c.detail}]" if c.detail else ""))
            if c.remedy:
                print(f"          remedy: {c.remedy}")
        for n in notes:
            print(f"  note: {n}")
        for line in design.reference_risk_lines(risk):
            print(f"  {line}")
        print(f"  result: {len(conds) - len(failed)}/{len(conds)} conditions pass"
              + ("" if not failed else " - no certified stabilizing design"))
    if failed:
        reasons = "; ".join(c.name + (f" ({c.detail})" if c.detail else "") + f"; remedy: {c.remedy}"
                            for c in failed)
        raise DesignError(f"no certified stabilizing design for '{problem.name}': failed {reasons}")
    return 0
