"""How much of a Monte Carlo campaign's step-1 violation rate is its draws, not its controller.

At step 1 the state x_1 = A x_0 + B u_0 is the same in every run (x_0, mu_0 and Sigma_0 are the
spec's), so the chance constraint (4) i is violated exactly when h_e,i (xe_0 - mu_0) exceeds the
controller's margin h_b,i - h_s,i x_1 - h_e,i mu_0, and its probability under the prior is a closed
form. This script takes u_0 from the built controller, prints that probability per constraint and
the fraction of the campaign's own prior draws (``pacgen.analysis.montecarlo.draw_noise``, runs
0..RUNS-1 of SEED) beyond the margin: where the campaign's measured step-1 rate equals the
second and not the first, the difference is the draws' (docs/scale.md).

    python benchmarks/prior_tail.py [SPEC] [--backend rti] [--tightening causal] [--runs 150750] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from scipy import stats

from pacgen import api
from pacgen.analysis import montecarlo


def tail(spec: str, backend: str, tightening: str | None, runs: int, seed: int) -> list:
    """Per chance constraint: the margin at step 1, its probability under the prior and the
    fraction of the draws beyond it."""
    p = api.load_problem(spec)
    if tightening:
        p = api.with_options(p, tightening=tightening)
    with tempfile.TemporaryDirectory() as tmp:
        result = api.build(p, backend, out=tmp)
        controller = api.load_controller(Path(result.directory), problem=p)
        x0 = np.zeros(p.nx)
        mu0, S0 = np.asarray(p.mu0, float), np.asarray(p.Sigma0, float)
        u0 = np.asarray(controller.solve(x0, mu0, S0).u, float).ravel()
    x1 = np.asarray(p.A) @ x0 + np.asarray(p.B) @ u0
    prior = montecarlo.prior_problem(p)
    xe0 = np.array([montecarlo.draw_noise(p, 1, seed, i, prior).xe0 for i in range(runs)])
    out = []
    for i in range(len(p.h_b)):
        hs, he, hb = np.asarray(p.h_s[i], float), np.asarray(p.h_e[i], float), float(p.h_b[i])
        margin = hb - hs @ x1 - he @ mu0
        sd = float(np.sqrt(he @ S0 @ he))
        out.append({"constraint": i, "margin": float(margin),
                    "probability": float(stats.norm.sf(margin / sd)) if sd > 0 else float(margin < 0),
                    "fraction_of_draws": float(np.mean((xe0 - mu0) @ he > margin)), "runs": runs})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", default="paper_input")
    ap.add_argument("--backend", default="rti", choices=["nlp", "rti"])
    ap.add_argument("--tightening", default="causal", choices=["predicted", "causal", "none"])
    ap.add_argument("--runs", type=int, default=150750)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = tail(a.spec, a.backend, a.tightening, a.runs, a.seed)
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            print(f"constraint {r['constraint']}: margin {r['margin']:.6g}, P[violation at step 1] = "
                  f"{r['probability']:.6f}, draws beyond it {r['fraction_of_draws']:.6f} of {r['runs']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
