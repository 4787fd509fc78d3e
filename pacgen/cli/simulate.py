"""``pacgen simulate``: the closed loop with the IPOPT reference controller (Figs. 1-4)."""

from __future__ import annotations

import json

import numpy as np

from pacgen.cli.commands import help_of
from pacgen.cli.common import add_output, add_spec, progress
from pacgen.problem import spec


def cmd_simulate(args):
    from pacgen.api import simulate
    from pacgen.controllers import status as st
    from pacgen.controllers.reference import ReferenceController

    problem = spec.load(args.spec)
    steps = args.steps if args.steps is not None else problem.steps
    seed = args.seed if args.seed is not None else problem.seed
    axes = region_axes(problem, args.slice)        # bad input fails before the solver is built
    controller = ReferenceController(problem)
    starts = [np.array(v, float) for v in args.x0] if args.x0 else [problem.x0]
    for v in starts:
        if v.shape != (problem.nx,):
            raise spec.SpecError("--x0", f"needs {problem.nx} numbers, got {v.size}")
    trajs = [simulate(problem, controller, steps=steps, seed=seed, x0=x0, progress=progress("simulate"))
             for x0 in starts]
    tr = trajs[0]
    if args.save:
        tr.save(args.save)
    if args.plot:
        from pacgen.analysis import plots

        region, reason = None, None
        if args.no_region:
            reason = "--no-region"
        elif axes is None:
            reason = (f"nx = {problem.nx}; choose two states with --slice I J" if problem.nx > 2
                      else "nx = 1: there is no 2-D slice")
        else:
            from pacgen.analysis.feasibility import region_grid

            region = (*region_grid(problem, controller, axes=axes), axes)
        labels = ["x0 = (" + ", ".join(f"{c:g}" for c in v) + ")" for v in starts] if len(starts) > 1 else [f"seed {seed}"]
        plots.closed_loop(problem, trajs, args.plot, region=region, labels=labels, region_reason=reason)
    failed = int(np.sum(tr.status < 0))
    if args.json:
        out = tr.to_dict()
        out["status_messages"] = {str(c): st.message(c) for c in sorted({int(s) for s in tr.status})}
        print(json.dumps(out))
    else:
        print(f"{problem.name}: {steps} steps, seed {seed}, x_final = {np.round(tr.x[-1], 4).tolist()}")
        print(f"  Sigma_final diag = {np.round(np.diag(tr.Sigma[-1]), 5).tolist()}, "
              f"true constraint violations = {tr.violations}, closed-loop cost = {tr.stage_cost.sum():.4f}")
        print(f"  median solve {1e3 * np.median(tr.solve_time_s):.2f} ms, max {1e3 * tr.solve_time_s.max():.2f} ms; "
              f"statuses {st.counts_text(tr.status)}")
        if failed:
            print(f"  {failed} step(s) fell back:")
            for line in fallback_lines(tr):
                print(f"    {line}")
        if args.plot:
            print(f"  plot written to {args.plot}" + ("" if region is not None else f" (no Fig. 2 region: {reason})"))
    return 1 if failed == steps else 0


def fallback_lines(traj) -> list:
    """The steps that fell back, runs of equal status and detail on one line each, then what each
    of those statuses means."""
    from pacgen.controllers import status as st

    runs = []   # [first step, last step, status, detail]
    for k, res in enumerate(traj.plans):
        if res.status < 0:
            key = (int(res.status), int(res.detail))
            if runs and runs[-1][1] == k - 1 and tuple(runs[-1][2:]) == key:
                runs[-1][1] = k
            else:
                runs.append([k, k, *key])
    lines = []
    for first, last, code, detail in runs:
        where = f"step {first}" if first == last else f"steps {first}-{last}"
        why = f", {st.detail_name(detail)}: {st.detail_message(detail)}" if detail != st.DETAIL_NONE else ""
        lines.append(f"{where}: {st.name(code)} ({code}){why}")
    for code in sorted({r[2] for r in runs}, reverse=True):
        lines.append(f"({code}: {st.message(code)})")
    return lines


def region_axes(problem, chosen) -> tuple | None:
    """The 0-based states (I, J) of the Fig. 2 region: ``--slice I J`` (1-based), else (0, 1) for
    nx = 2, else None (no region)."""
    if chosen is None:
        return (0, 1) if problem.nx == 2 else None
    i, j = chosen
    if not (1 <= i <= problem.nx and 1 <= j <= problem.nx) or i == j:
        raise spec.SpecError("--slice", f"needs two different states between 1 and nx = {problem.nx}, got {i} {j}")
    return (i - 1, j - 1)


def register(sub) -> None:
    p = sub.add_parser("simulate", help=help_of("simulate"))
    add_spec(p)
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--x0", type=float, nargs="+", action="append", help="initial state (repeatable)")
    add_output(p, "--plot", metavar="FILE.png", help="draw Figs. 1-4 (and the Fig. 2 region for nx = 2) here")
    p.add_argument("--no-region", action="store_true", help="skip the feasibility region in --plot")
    p.add_argument("--slice", type=int, nargs=2, metavar=("I", "J"),
                   help="draw the Fig. 2 region of --plot on states x_I, x_J (1-based; the other states at x0); "
                   "default 1 2 when nx = 2, none otherwise")
    add_output(p, "--save", metavar="FILE.npz|FILE.json", help="export the trajectory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate)
