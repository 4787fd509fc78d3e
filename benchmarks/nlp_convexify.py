"""The nlp backend's Hessian convexification options, measured (docs/nlp.md records the numbers).

    python benchmarks/nlp_convexify.py [--seeds 3] [--bench-repeats 3] [--only NAME ...] [--json OUT]
    python benchmarks/nlp_convexify.py --bench-only --bench-repeats 5 --only "eigen-clip (" blockwise
    python benchmarks/nlp_convexify.py --eig-blocks

For each variant (a nlp build option setting (``pacgen.build(..., options=...)``)), on tests/specs/lane_keeping.toml and the
three built-in examples: what `pacgen validate SPEC --backend nlp --seeds SEEDS` computes (the same
functions: tight-IPOPT reference closed loops, replayed step by step, then the C controller's own
closed loop), plus the SQP iterations and the workspace; then on paper_input what `pacgen bench
paper_input --backend reference nlp --json` computes (the ratio of the median step time to the
reference's), BENCH_REPEATS times. --bench-only: only the benchmark, the variants interleaved
round by round (on a shared machine the reference's time drifts between rounds). --eig-blocks:
the diagnosis in Python: lane_keeping's first step, one SQP iteration with CasADi's sqpmethod,
then per block of the Lagrangian Hessian there its eigenvalues, the off-diagonal of its
tridiagonal form, and the smallest max_iter_eig (of 50, 200, 1000, 4000, 20000) with which
CasADi's eigen-clip succeeds on it. Not a test: timings depend on the machine.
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
from pacgen.analysis import bench
from pacgen.analysis.validate import reference_runs, validate_backend
from pacgen.backends import nlp as codegen
from pacgen.controllers import cffi_loader as runtime
from pacgen.problem import spec

SPECS = [str(Path(__file__).resolve().parent.parent / "tests" / "specs" / "lane_keeping.toml"),
         "paper_input", "paper_state", "paper_kalman"]
VARIANTS = {
    "eigen-clip (CasADi, max_iter_eig 200)": {"convexify": "eigen-clip"},
    "eigen-clip, max_iter_eig 1000": {"convexify": "eigen-clip", "max_iter_eig": 1000},
    "eigen-clip, max_iter_eig 20000": {"convexify": "eigen-clip", "max_iter_eig": 20000},
    "regularize (CasADi)": {"convexify": "regularize"},
    "none (exact Hessian as it is)": {"convexify": "none"},
    "gauss-newton": {"convexify": "gauss-newton"},
    "blockwise": {"convexify": "blockwise"},
}


class Counting:
    """A controller wrapper that records the iterations of every solve."""

    def __init__(self, ctrl):
        self.c, self.iterations = ctrl, []
        self.backend, self.meta, self.r_x, self.r_u = ctrl.backend, ctrl.meta, ctrl.r_x, ctrl.r_u

    def reset(self):
        self.c.reset()

    def solve(self, x, mu, Sigma):
        res = self.c.solve(x, mu, Sigma)
        self.iterations.append(res.iterations)
        return res


def validate_variant(problem, runs, settings, out: Path) -> dict:
    built = backends.build(problem, "nlp", out, options=settings)
    ctrl = Counting(runtime.load_controller(built.directory))
    rep = validate_backend(problem, ctrl, runs)
    it = np.array(ctrl.iterations)
    return {"passed": rep.passed, "max_abs_du": rep.max_abs_du, "max_abs_dx": rep.max_abs_dx_closed_loop,
            "statuses": rep.statuses, "details": rep.extra["details"], "sqp_iterations_median": float(np.median(it)),
            "sqp_iterations_max": int(it.max()), "workspace_bytes": built.workspace_bytes}


def bench_variant(settings, repeats: int) -> list:
    out = []
    problem = spec.load("paper_input")
    for _ in range(repeats):
        rep = bench.run(problem, ["reference", "nlp"], options={"nlp": settings})
        row = next(r for r in rep["results"] if r["backend"] == "nlp")
        out.append({"ratio": row["ratio_to_reference"], "median_us": row["median_us"],
                    "reference_median_us": next(r for r in rep["results"] if r["backend"] == "reference")["median_us"],
                    "iterations_median": row["iterations_median"], "statuses": row["statuses"],
                    "workspace_bytes": row["workspace_bytes"], "date_utc": rep["machine"]["date_utc"]})
    return out


def eig_blocks() -> None:
    import casadi as ca
    import scipy.linalg
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pacgen.design import terminal
    from pacgen.ocp import OCP

    p = spec.load(SPECS[0])
    ocp = OCP(p, terminal(p))
    prm = ocp.pack_params(p.x0, p.mu0, p.Sigma0, p.r_x, p.r_u, ocp.model.sigma_ref(p.r_x, p.r_u, p.mu0))
    opts = {k: v for k, v in codegen.SQP_OPTIONS.items() if k not in ("convexify", "solver", "budget")}
    one = ca.nlpsol("one", "sqpmethod", ocp.nlp, {**opts, "convexify_strategy": "eigen-clip", "max_iter": 1})
    sol = one(x0=ocp.forward_guess(prm), p=prm, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
    lam_g = ca.SX.sym("lam_g", ocp.g_sym.shape[0])
    hess = ca.Function("h", [ocp.w_sym, ocp.p_sym, lam_g],
                       [ca.hessian(ocp.f_sym + ca.dot(lam_g, ocp.g_sym), ocp.w_sym)[0]])
    H = np.array(ca.densify(hess(sol["x"], prm, sol["lam_g"])))
    n, label = connected_components(sp.csr_matrix(H != 0), directed=False)
    print(f"lane_keeping, step 0 after one SQP iteration: {n} blocks, smallest eigenvalue {np.linalg.eigvalsh(H).min():.4g}")
    for b in range(n):
        idx = np.flatnonzero(label == b)
        if len(idx) < 3:
            continue
        B = H[np.ix_(idx, idx)]
        Hm = ca.MX.sym("Hm", len(idx), len(idx))
        need = None
        for m in (50, 200, 1000, 4000, 20000):
            f = ca.Function("cvx", [Hm], [ca.convexify(Hm, {"strategy": "eigen-clip", "margin": 1e-7, "max_iter_eig": m})])
            try:
                f(ca.DM(B))
            except RuntimeError:
                continue
            need = m
            break
        off = np.diag(scipy.linalg.hessenberg(B), -1)
        print(f"block {b:2d} (size {len(idx)}): eigenvalues {np.array2string(np.linalg.eigvalsh(B), precision=4)}, "
              f"tridiagonal off-diagonal {np.array2string(off, precision=2)}, eigen-clip succeeds from max_iter_eig "
              f"{need if need else '> 20000'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--bench-repeats", type=int, default=3)
    ap.add_argument("--only", nargs="*", help="variant names (substrings) to run")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--bench-only", action="store_true", help="only the benchmark, variants interleaved")
    ap.add_argument("--eig-blocks", action="store_true", help="the eigen-clip diagnosis on lane_keeping")
    args = ap.parse_args(argv)
    if args.eig_blocks:
        eig_blocks()
        return 0
    variants = {k: v for k, v in VARIANTS.items() if not args.only or any(o in k for o in args.only)}
    if args.bench_only:
        results = {k: {"settings": v, "bench_paper_input": []} for k, v in variants.items()}
        for _ in range(args.bench_repeats):
            for vname, settings in variants.items():
                b = bench_variant(settings, 1)[0]
                results[vname]["bench_paper_input"].append(b)
                print(f"{vname:40s} ratio {b['ratio']:.4f}: nlp median {b['median_us']:.1f} us, reference "
                      f"{b['reference_median_us']:.1f} us", file=sys.stderr, flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        return 0
    problems = {name: spec.load(name) for name in SPECS}
    t0 = time.time()
    runs = {name: reference_runs(p, p.steps, args.seeds) for name, p in problems.items()}
    print(f"reference runs: {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    results = {}
    with tempfile.TemporaryDirectory(prefix="pacgen-convexify-") as tmp:
        for vname, settings in variants.items():
            row = {"settings": settings, "specs": {}}
            for i, (name, p) in enumerate(problems.items()):
                row["specs"][p.name] = validate_variant(p, runs[name], settings, Path(tmp) / f"{len(results)}_{i}")
                r = row["specs"][p.name]
                print(f"{vname:40s} {p.name:13s} {'PASS' if r['passed'] else 'FAIL'} du {r['max_abs_du']:.2e} "
                      f"statuses {r['statuses']} details {r['details']} SQP it median {r['sqp_iterations_median']:.0f} "
                      f"max {r['sqp_iterations_max']} ws {r['workspace_bytes']} B", file=sys.stderr, flush=True)
            row["bench_paper_input"] = bench_variant(settings, args.bench_repeats)
            print(f"{vname:40s} bench ratios " + ", ".join(f"{b['ratio']:.4f}" for b in row["bench_paper_input"]),
                  file=sys.stderr, flush=True)
            results[vname] = row
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
