"""The worst-case bound of the stage controllers (pacgen.backends.structured.solve_bound) against target-test.

    python benchmarks/solve_bound.py [--problems paper_input quadrotor] [--steps 40] [--real float]
                                     [--backends rti:riccati nlp:stage] [--budget B] [--json]

For each problem and backend variant: ``pacgen target-test`` on the Cortex-M4 (QEMU -icount), the
instructions of every solve next to the operations solve_bound counts for the work that solve did
(its QPs and interior-point iterations as the controller reports them: info.iterations and
budget_used; one factorization and one residual evaluation per iteration, no line-search halving),
so that the ratio measured / counted is the instructions per operation the calibration of
solve_bound.INSTRUCTIONS_PER_OP needs (its largest value over the steps, times a margin); and the
stated bound over the median step (its tightness). Not a test: the numbers are the calibration's
record (docs/qp_core.md, "Worst-case bound").
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pacgen.analysis import target_test  # noqa: E402
from pacgen.backends.structured import solve_bound as sb  # noqa: E402
from pacgen.problem import spec  # noqa: E402


def typical_ops(meta: dict, stage_functions: dict, qps: int, iterations: int, startup: bool) -> int:
    """The operations of a solve that ran ``qps`` QPs of ``iterations`` interior-point iterations in
    all, without the safeguards' repetitions (the counts of solve_bound, typical instead of worst)."""
    stages = sb.stages_of(meta["stage_dims"])
    it = sum(sb.factor_ops(s) + 2 * (sb.rhs_ops(s) + sb.backsolve_ops(s) + sb.ineq_step_ops(s))
             + 2 * sb.update_ops(s) + sb.residual_ops(s) for s in stages)
    qp = sb.qp_fixed_ops(stages, 0) + sb.stage_qps_ops(stages, stage_functions)
    return sb.plan_ops(stages, stage_functions) * (2 if startup else 1) + qps * qp + iterations * it


def measure(problem_name: str, backend: str, options: dict, real: str, steps: int, work: Path) -> dict:
    from pacgen.design import terminal as design_terminal
    from pacgen.stages import Stages

    problem = spec.load(problem_name)
    captured = []
    parse = target_test.parse_output

    def keep(text, n, nu):
        out = parse(text, n, nu)
        captured.append(out)
        return out

    target_test.parse_output = keep
    try:
        report = target_test.run(problem, backend, "cortex-m4", real, steps, options=options, work_dir=work)
    finally:
        target_test.parse_output = parse
    on_target = captured[0]
    insns, ticks = on_target.calibration
    per_step = on_target.ticks * insns / ticks
    meta = json.loads(next((work / "cortex-m4").glob("*/problem.json")).read_text())
    fns = Stages(problem, design_terminal(problem), meta.get("stage_sqp", {}).get("convexify", "blockwise-gn")).functions
    counted = np.array([typical_ops(meta, fns, q, i, k == 0)
                        for k, (q, i) in enumerate(zip(on_target.iterations, on_target.budget_used))], float)
    ratio = per_step / counted
    b = report.bound
    return {"problem": problem_name, "backend": backend, "options": options, "real": real,
            "instructions": report.instructions, "ipm_iterations": on_target.budget_used, "qps": on_target.iterations,
            "instructions_per_op_max": float(ratio.max()), "instructions_per_op_median": float(np.median(ratio)),
            "bound": b["instructions"], "bound_over_median": b["instructions"] / report.instructions["median"],
            "within_bound": report.within_bound, "per_iteration": b["per_iteration"], "per_qp": b["per_qp"],
            "fixed": b["fixed"], "max_qps": b["max_qps"], "bound_iterations": min(b["budget"], b["max_qps"] * b["qp_max_iter"]),
            "ram_bytes": report.ram_bytes, "max_abs_du": report.max_abs_du_vs_host_double}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=["paper_input", "quadrotor"])
    ap.add_argument("--backends", nargs="+", default=["rti:riccati", "nlp:stage"])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--real", default="float", choices=("float", "double"))
    ap.add_argument("--budget", type=int, default=None, help="the solve budget of every build (default: the build's)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="pacgen-bound-") as tmp:
        for name in a.problems:
            for item in a.backends:
                backend, variant = item.split(":")
                options = {"qp": variant} if backend == "rti" else {"solver": variant}
                if a.budget is not None:
                    options["budget"] = a.budget
                print(f"{name} {item} ...", file=sys.stderr, flush=True)
                rows.append(measure(name, backend, options, a.real, a.steps, Path(tmp) / f"{name}_{backend}"))
    if a.json:
        print(json.dumps(rows))
        return 0
    print("| problem | build | median / start-up / max instructions | IPM iterations a step (median, start-up) | "
          "instructions per op (median, max) | bound | bound / median | held |")
    print("|---|---|---:|---:|---:|---:|---:|---|")
    for r in rows:
        i = r["instructions"]
        it = r["ipm_iterations"]
        print(f"| {r['problem']} | {r['backend']} ({', '.join(f'{k} {v}' for k, v in r['options'].items())}, {r['real']}) | "
              f"{i['median']:,} / {i['startup']:,} / {i['max']:,} | {int(np.median(it[1:] or it))}, {it[0]} | "
              f"{r['instructions_per_op_median']:.2f}, {r['instructions_per_op_max']:.2f} | {r['bound']:,} | "
              f"{r['bound_over_median']:.0f} | {'yes' if r['within_bound'] else 'NO'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
