"""The stage SQP (nlp, the default controller) with its default options on family draws named by seed.

    python benchmarks/stage_sqp_draws.py --scale small --seeds 17931,46652 --steps 40

For each kept draw: the nlp controller is built with the defaults, `pacgen validate`'s replay of
IPOPT's closed loop and its own loop are run, and one JSON line is printed: the verdict and its
criterion, the fallbacks where IPOPT solved, the statuses and details of the replayed steps, max
|du|, the default budget and the largest and median budget use of a solve (of the replay and the
own loop), so that a reader sees whether the budget decided anything. Pick the seeds at random
before running it: figures on seeds that were used to tune the solver say nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pacgen import backends, family
from pacgen.analysis import validate
from pacgen.controllers.cffi_loader import load_controller


class Recorded:
    """A controller that keeps the budget use of every solve (all else is the controller's)."""

    def __init__(self, controller):
        self.controller, self.used = controller, []

    def solve(self, *args, **kwargs):
        r = self.controller.solve(*args, **kwargs)
        self.used.append(int(r.budget_used))
        return r

    def __getattr__(self, name):
        return getattr(self.controller, name)


def run(seed: int, scale: str, steps: int, tmp: Path) -> dict:
    """The JSON row of one draw (``discarded`` with the reason when the family does not keep it)."""
    t0 = time.time()
    p, why = family.keep(seed, scale)
    if p is None:
        return {"seed": seed, "scale": scale, "discarded": why}
    b = backends.build(p, "nlp", tmp / f"{scale}_{seed}", prefix="draw")
    c = Recorded(load_controller(b.directory))
    rep = validate.validate_backend(p, c, validate.reference_runs(p, steps, 1))
    budget = json.loads((b.directory / "problem.json").read_text())["stage_sqp"]["budget"]
    return {"seed": seed, "scale": scale, "steps": steps, "nx": p.nx, "nu": p.nu, "N": p.horizon,
            "passed": rep.passed, "decided_by": rep.extra["decided_by"],
            "fallback_where_reference_solved": rep.extra["fallback_where_reference_solved"],
            "statuses": rep.statuses, "details": rep.extra["details"], "max_abs_du": rep.max_abs_du,
            "budget": budget, "max_budget_used": max(c.used), "median_budget_used": float(np.median(c.used)),
            "seconds": round(time.time() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="small")
    ap.add_argument("--seeds", required=True, help="comma-separated seeds")
    ap.add_argument("--steps", type=int, default=40)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for s in (int(v) for v in a.seeds.split(",")):
            print(json.dumps(run(s, a.scale, a.steps, Path(tmp))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
