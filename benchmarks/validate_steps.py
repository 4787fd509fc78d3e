"""Do validate's verdicts depend on --steps? The default controllers at every step count of a range.

    python benchmarks/validate_steps.py --problems paper_input,paper_state,paper_kalman --family 10 \
        --scale small --steps 5-40

For each problem (built-in examples, and the first ``--family`` kept draws of ``--scale`` from
``--seed``) both default controllers (``pacgen build``'s defaults) are built once and
``pacgen validate --steps K`` is run for every K of the range: the reference closed loop of K
steps, the replay and the own closed loop. Writes
``benchmarks/results/validate_steps_<scale>_<date>.json`` (every verdict with its deciding
criterion and the judged steps, plus the command, date and machine) and prints one line per
problem and backend: the verdicts over the range and whether they change.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import fcntl
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

from pacgen import backends, family
from pacgen.analysis.validate import reference_runs, validate_backend
from pacgen.backends import cache
from pacgen.controllers.cffi_loader import load_controller
from pacgen.errors import SpecError
from pacgen.problem import spec

RESULTS = Path(__file__).resolve().parent / "results"


def step_range(text: str) -> list:
    """"5-40" -> 5..40; "5,10,20" -> those."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-"))
            values = list(range(lo, hi + 1))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError:
        raise SpecError("--steps", f"a range A-B or a list A,B,..., got {text!r}") from None
    if not values or min(values) < 1:
        raise SpecError("--steps", "positive step counts")
    return values


def problems(names: list, count: int, seed: int, scale: str, seeds: list = ()):
    """(label, Problem) of the built-in examples, the kept draws of ``seeds``, then of the first
    ``count`` kept draws from ``seed``."""
    out = [(n, spec.load(n)) for n in names]
    for s in seeds:
        p, why = family.keep(s, scale)
        if p is None:
            print(f"{scale} seed {s} discarded: {why}", flush=True)
        else:
            out.append((f"{scale} seed {s}", p))
    s = seed
    while count > 0:
        p, _ = family.keep(s, scale)
        if p is not None:
            out.append((f"{scale} seed {s}", p))
            count -= 1
        s += 1
    return out


def check(problem, steps: list, tmp: Path, stepwise: bool = True) -> dict:
    """Per backend: the validate report's verdict at each step count, and the verdict without the
    OCP judgement (``unjudged``: the raw max |du| in place of the judged one)."""
    built = {b: load_controller(backends.build(problem, b, tmp, None, cache=cache.default_dir()).directory)
             for b in backends.NAMES}
    rows = {b: [] for b in built}
    for k in steps:
        runs = reference_runs(problem, k, 1, stepwise=stepwise)
        for b, c in built.items():
            r = validate_backend(problem, c, runs)
            d = r.to_dict()
            du = next(c for c in r.extra["criteria"] if c["name"] == "du")
            others = all(c["passed"] for c in r.extra["criteria"] if c["name"] != "du")
            unjudged = others and (not du["checked"] or r.max_abs_du <= du["limit"])
            rows[b].append({"steps": k, "passed": r.passed, "unjudged": unjudged, "decided_by": r.extra["decided_by"],
                            "verdict": r.verdict_text, "max_abs_du": r.max_abs_du, "judged": r.extra["judged"],
                            "judged_steps": [{key: j[key] for key in ("step", "abs_du", "verdict", "reason")}
                                             for j in d["judged_steps"]]})
    return {b: {"label": c.label, "runs": rows[b]} for b, c in built.items()}


@contextlib.contextmanager
def held(path: str | None):
    """The exclusive flock of ``path`` while the block runs (nothing without a path)."""
    if not path:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="paper_input,paper_state,paper_kalman")
    ap.add_argument("--family", type=int, default=10, help="kept draws of the family")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the draws")
    ap.add_argument("--seeds", default="", help="draws of these seeds (comma-separated), before the --family ones")
    ap.add_argument("--scale", choices=list(family.SCALES), default="small")
    ap.add_argument("--steps", default="5-40")
    ap.add_argument("--lock", help="a lock file held (flock) while each problem runs, not between problems")
    ap.add_argument("--all-noise-first", action="store_true",
                    help="the noise draws of pacgen simulate (all psi, then all zeta): each step count another scenario")
    args = ap.parse_args(argv)
    steps = step_range(args.steps)
    started = datetime.datetime.now(datetime.UTC)
    result = {"command": "python benchmarks/validate_steps.py " + " ".join(argv or sys.argv[1:]),
              "date": started.isoformat(timespec="seconds"), "machine": platform.platform(), "steps": steps,
              "problems": []}
    names = [n for n in args.problems.split(",") if n]
    with tempfile.TemporaryDirectory(prefix="pacgen-vsteps-") as tmp:
        seeds = [int(v) for v in args.seeds.split(",") if v]
        for label, p in problems(names, args.family, args.seed, args.scale, seeds):
            with held(args.lock):
                t0 = time.perf_counter()
                per = check(p, steps, Path(tmp), stepwise=not args.all_noise_first)
            result["problems"].append({"problem": label, "backends": per, "wall_s": time.perf_counter() - t0})
            for rec in per.values():
                verdicts = [(r["passed"], r["decided_by"]) for r in rec["runs"]]
                judged = sum(sum(r["judged"].values()) for r in rec["runs"])
                raw = [r["unjudged"] for r in rec["runs"]]
                print(f"{label:>22} {rec['label']:>15}: {'CHANGES' if len(set(verdicts)) > 1 else 'same'} "
                      f"({sum(v[0] for v in verdicts)}/{len(verdicts)} pass; without the judgement "
                      f"{sum(raw)}/{len(raw)}; judged steps over all runs {judged})"
                      f"  {time.perf_counter() - t0:.0f} s", flush=True)
    RESULTS.mkdir(exist_ok=True)
    tag = "_all_noise_first" if args.all_noise_first else ""
    out = RESULTS / f"validate_steps_{args.scale}{tag}_{started:%Y%m%d_%H%M}.json"
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    changes = sum(len({(r["passed"], r["decided_by"]) for r in rec["runs"]}) > 1
                  for pr in result["problems"] for rec in pr["backends"].values())
    print(f"{changes} (problem, backend) pair(s) whose verdict changes with --steps")
    return 1 if changes else 0


if __name__ == "__main__":
    sys.exit(main())
