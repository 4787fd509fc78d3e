"""The solve budget on the built-ins: worst and median solve of each closed loop, in budget units and time.

    python benchmarks/budget.py [--seeds 3] [--steps 40] [--unbounded] [--family M --scale small]
                                [--examples quadrotor quadrotor_kalman] [--no-reference]

For every built-in example and every controller (the IPOPT reference, the nlp and rti C
controllers built with their default budget), runs the closed loop of each seed and the hard
states of docs/robustness.md, and prints per controller the median and worst solve in budget
units (reference: IPOPT iterations; nlp: KKT factorizations; rti: ADMM iterations) and in
seconds, and worst / median. ``--unbounded`` sets the largest budget instead (what the solves
take without one). ``--family M`` measures the first M kept draws of the random family
(docs/problems.md, ``--scale``) instead of the built-ins, ``--examples`` other built-ins, and
``--no-reference`` leaves IPOPT out. The criterion of the default budgets (docs/robustness.md):
no solve takes more than 50 x the median of its closed loop. Writes ``benchmarks/results/budget_<date>[_unbounded].json``; all figures of
one run come from the same process (the machine's speed varies between runs).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

from pacgen import backends, family
from pacgen.analysis.simulate import simulate
from pacgen.controllers import reference
from pacgen.controllers.cffi_loader import load_controller
from pacgen.problem import spec

RESULTS = Path(__file__).resolve().parent / "results"
EXAMPLES = ("paper_input", "paper_state", "paper_kalman")
# (x, mu_e) that made one solve take seconds before the budget (docs/robustness.md); None: the example's own
HARD_STATES = {"paper_state": [((10.1, 0.0), None), ((0.77, 1.54), (3.2, 0.0))]}


WORST_OVER_MEDIAN = 50   # the default budgets' bound on the worst solve, in medians of its closed loop


def controllers(problem, tmp: Path, unbounded: bool, with_reference: bool = True):
    """(name, controller) for the reference and every C backend, with the default or the largest budget."""
    budget = reference.BUDGET_MAX if unbounded else reference.DEFAULT_BUDGET
    if with_reference:
        yield "reference", reference.ReferenceController(problem, budget=budget)
    for name in backends.NAMES:
        built = backends.build(problem, name, tmp)
        c = load_controller(built.directory)
        name = c.label
        if unbounded:
            assert c.set_budget(10_000_000) == 0
        yield name, c


def measure(problem, ctrl, seeds: int, steps: int) -> dict:
    used, times, statuses = [], [], []
    for seed in range(seeds):
        traj = simulate(problem, ctrl, steps=steps, seed=seed)
        used += [r.budget_used for r in traj.plans]
        times += [r.solve_time_s for r in traj.plans]
        statuses += [int(r.status) for r in traj.plans]
    hard = []
    for x, mu in HARD_STATES.get(problem.name, []):
        ctrl.reset()
        r = ctrl.solve(np.array(x), np.array(mu if mu is not None else problem.mu0), problem.Sigma0)
        hard.append({"x": list(x), "mu": list(mu or problem.mu0), "status": int(r.status),
                     "budget_used": r.budget_used, "solve_time_s": r.solve_time_s})
    med_t, med_u = float(np.median(times)), float(np.median(used))
    loop = {"closed_loop_worst_units": int(np.max(used)), "closed_loop_worst_time_s": float(np.max(times)),
            "closed_loop_p99_units": float(np.percentile(used, 99))}
    worst_t = max([float(np.max(times))] + [h["solve_time_s"] for h in hard])
    worst_u = max([int(np.max(used))] + [h["budget_used"] for h in hard])
    return {"solves": len(times), "median_units": med_u, "worst_units": worst_u,
            "median_time_s": med_t, "worst_time_s": worst_t, "worst_over_median_time": worst_t / med_t,
            "fallbacks": sum(s < 0 for s in statuses), **loop, "hard_states": hard}


def selected(args):
    """The built-ins, or the kept draws of the first ``args.family`` seeds of the family."""
    if not args.family:
        yield from (spec.load(name) for name in args.examples)
        return
    kept, seed = 0, 0
    while kept < args.family:
        problem, _ = family.keep(seed, args.scale)
        seed += 1
        if problem is not None:
            kept += 1
            yield problem


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--unbounded", action="store_true")
    ap.add_argument("--family", type=int, metavar="M")
    ap.add_argument("--scale", default="small")
    ap.add_argument("--examples", nargs="+", default=list(EXAMPLES))
    ap.add_argument("--no-reference", action="store_true")
    args = ap.parse_args(argv)
    date = datetime.datetime.now(datetime.UTC)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for problem in selected(args):
            name = problem.name
            for ctrl_name, ctrl in controllers(problem, Path(tmp), args.unbounded, not args.no_reference):
                print(f"{name} {ctrl_name} ...", file=sys.stderr, flush=True)
                rows.append({"example": name, "controller": ctrl_name, **measure(problem, ctrl, args.seeds, args.steps)})
    print("| example | controller | solves | median units | closed-loop worst units | worst units | median ms "
          "| worst ms | worst/median | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['example']} | {r['controller']} | {r['solves']} | {r['median_units']:g} "
              f"| {r['closed_loop_worst_units']} | {r['worst_units']} "
              f"| {1e3 * r['median_time_s']:.3f} | {1e3 * r['worst_time_s']:.3f} | {r['worst_over_median_time']:.1f} "
              f"| {r['fallbacks']} |")
    over = [r for r in rows if r["controller"] != "reference" and r["worst_over_median_time"] > WORST_OVER_MEDIAN]
    print(f"\nworst solve over {WORST_OVER_MEDIAN} x its closed loop's median: "
          + (", ".join(f"{r['example']} {r['controller']} ({r['worst_over_median_time']:.0f} x)" for r in over) or "none"))
    RESULTS.mkdir(exist_ok=True)
    tag = ("_unbounded" if args.unbounded else "") + (f"_family{args.family}_{args.scale}" if args.family else "")
    tag += "" if args.examples == list(EXAMPLES) or args.family else "_" + "_".join(args.examples)
    out = RESULTS / f"budget_{date:%Y%m%d}{tag}.json"
    out.write_text(json.dumps({"command": "python benchmarks/budget.py " + " ".join(argv or sys.argv[1:]),
                               "date_utc": date.isoformat(timespec="seconds"), "machine": platform.platform(),
                               "rows": rows}, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
