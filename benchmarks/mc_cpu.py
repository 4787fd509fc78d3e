#!/usr/bin/env python3
"""Where the CPU time of one Monte Carlo run goes (docs/scale.md, "Where the time of a run goes").

    python benchmarks/mc_cpu.py [SPEC] [--backend rti] [--runs R] [--tightening T] [--option KEY=VALUE ...] [--json]

Builds the controller once (backend options as ``--option``, e.g. ``qp=osqp`` or ``rti_max_qps=1``),
then, in this process:

1. the campaign ``pacgen montecarlo SPEC --backend B --runs R --jobs 1`` runs (``montecarlo.run``),
   timed by this process's CPU clock: CPU per run against the solves' own time (``solve_time_s``,
   measured in C inside every ``P_solve``); the difference is everything outside the solves (the
   draws, ``P_simulate``'s plant, estimator and bookkeeping, the tally);
2. the same runs once more through ``P_simulate`` directly (``batch.BatchLoop``), which records each
   step's status, QPs (``P_info.iterations``) and solve time: the solve time per status and per
   number of QPs, so that the share of the steps that drop (8h), fall back or run further QPs is seen.

Run it pinned and alone (``flock /tmp/pacgen-cpu.lock taskset -c 1 ...``): the solve times are wall
times inside ``P_solve``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis import montecarlo
from pacgen.controllers import status as st
from pacgen.problem import spec


def option(text: str) -> tuple:
    key, _, value = text.partition("=")
    if not key or not value:
        raise argparse.ArgumentTypeError(f"--option: write KEY=VALUE, got {text!r}")
    for kind in (int, float):
        try:
            return key, kind(value)
        except ValueError:
            pass
    return key, value


def breakdown(problem, backend: str, directory: str, runs: int, steps: int, seed: int) -> dict:
    """Per-step statuses, QPs and solve times of runs 0..runs-1 through P_simulate."""
    worker = montecarlo.WorkerFactory(montecarlo.ControllerRecipe(backend, problem, directory), steps, seed, 0)()
    noises = [montecarlo.draw_noise(problem, steps, seed, i, worker.prior, worker.roots) for i in range(runs)]
    out = worker.batch.run(np.array([z.xe0 for z in noises]), np.array([z.psi for z in noises]),
                           np.array([z.zeta for z in noises]), worker.sigma_r)
    status, qps, t = out["status"], out["iterations"], out["solve_time_s"]
    total = float(t.sum())
    by_status = {}
    for s in np.unique(status):
        m = status == s
        by_status[int(s)] = {"name": st.REASONS.get(int(s) - st.TERMINAL_OFFSET if s <= st.TERMINAL_OFFSET else int(s),
                                                    "?") + (" (terminal controller)" if s <= st.TERMINAL_OFFSET else ""),
                             "steps": int(m.sum()), "share_of_steps": float(m.mean()),
                             "mean_qps": float(qps[m].mean()), "mean_solve_us": 1e6 * float(t[m].mean()),
                             "share_of_solve_time": float(t[m].sum()) / total}
    by_qps = {int(q): {"steps": int((qps == q).sum()), "share_of_solve_time": float(t[qps == q].sum()) / total}
              for q in np.unique(qps)}
    ok1 = (status == st.OK) & (qps == 1)
    return {"runs": runs, "solve_s_per_run": total / runs, "qps_per_step": float(qps.mean()),
            "us_per_qp": 1e6 * total / float(qps.sum()),
            "median_solve_us_ok_one_qp": 1e6 * float(np.median(t[ok1])) if ok1.any() else None,
            "closed_loop_at_that_median_ms": 1e3 * steps * float(np.median(t[ok1])) if ok1.any() else None,
            "first_step_us": 1e6 * float(t[:, 0].mean()), "by_status": by_status, "by_qps": by_qps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", default="paper_input")
    ap.add_argument("--backend", default="rti", choices=backends.NAMES)
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--breakdown-runs", type=int, default=500, help="runs of the per-step breakdown (0: none)")
    ap.add_argument("--tightening", choices=list(spec.TIGHTENINGS))
    ap.add_argument("--option", type=option, action="append", default=[], metavar="KEY=VALUE",
                    help="a backend option of the build (backends.build options=)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    problem = spec.load(args.spec)
    if args.tightening:
        problem = problem.replace(options={**problem.options, "tightening": args.tightening})
    options = dict(args.option)
    with tempfile.TemporaryDirectory(prefix="pacgen-mc-cpu-") as tmp:
        built = backends.build(problem, args.backend, Path(tmp), options=options or None)
        c0, w0 = time.process_time(), time.perf_counter()
        summary = montecarlo.run(problem, args.backend, runs=args.runs, jobs=1, directory=built.directory)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        result = {"spec": args.spec, "backend": backends.get(args.backend).label(options), "options": options,
                  "tightening": problem.options["tightening"], "runs": args.runs, "steps": problem.steps,
                  "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  "loadavg": Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else None,
                  "campaign": {"cpu_s": cpu, "wall_s": wall, "solve_time_s": summary.solve_time_s,
                               "cpu_ms_per_run": 1e3 * cpu / args.runs,
                               "solve_ms_per_run": 1e3 * summary.solve_time_s / args.runs,
                               "outside_solves_ms_per_run": 1e3 * (cpu - summary.solve_time_s) / args.runs,
                               "overhead_ratio": summary.overhead_ratio, "fallback_runs": summary.fallback_runs}}
        if args.breakdown_runs > 0:
            result["breakdown"] = breakdown(problem, args.backend, str(built.directory), min(args.breakdown_runs, args.runs),
                                            problem.steps, problem.seed)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    c = result["campaign"]
    print(f"{result['backend']} on {args.spec} ({result['tightening']}), {args.runs} runs x {problem.steps} steps, "
          f"{result['date']}, load {result['loadavg']}")
    print(f"CPU per run {c['cpu_ms_per_run']:.2f} ms, solves {c['solve_ms_per_run']:.2f} ms, outside the solves "
          f"{c['outside_solves_ms_per_run']:.3f} ms; overhead ratio {c['overhead_ratio']:.3f}")
    b = result.get("breakdown")
    if b:
        print(f"QPs per step {b['qps_per_step']:.2f}, {b['us_per_qp']:.1f} us per QP; median one-QP OK step "
              f"{b['median_solve_us_ok_one_qp']:.1f} us (a run of such steps: {b['closed_loop_at_that_median_ms']:.2f} ms)")
        for s, row in b["by_status"].items():
            print(f"  status {s:>4} {row['name'][:60]:<60} {row['share_of_steps']:6.1%} of steps, "
                  f"{row['mean_qps']:.2f} QPs, {row['mean_solve_us']:8.1f} us, {row['share_of_solve_time']:6.1%} of the time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
