"""``pacgen validate``: the C controllers against the IPOPT reference on the same data."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from pacgen import backends
from pacgen.cli.common import add_backend, add_backend_options, add_cache, add_spec, backend_options, cache_dir
from pacgen.controllers import status as st
from pacgen.errors import SpecError
from pacgen.problem import spec


def cmd_validate(args) -> int:
    from pacgen.analysis.validate import reference_runs, validate_backend
    from pacgen.controllers.cffi_loader import load_controller

    problem = spec.load(args.spec)
    names = backends.select(args.backend)
    if args.steps is not None and args.steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    if args.seeds < 1:
        raise SpecError("--seeds", "must be a positive integer")
    steps = args.steps or problem.steps
    options = {backend: backend_options(backend, args) for backend in names}   # checked before any work
    print(f"reference closed loops: {args.seeds} seed(s) x {steps} steps ...", file=sys.stderr, flush=True)
    runs = reference_runs(problem, steps, args.seeds)
    reports, named = [], []
    with tempfile.TemporaryDirectory(prefix="pacgen-validate-") as tmp:
        for backend in names:
            print(f"building and validating {backend} ...", file=sys.stderr, flush=True)
            built = backends.build(problem, backend, Path(tmp), None, options=options[backend],
                                   cache=cache_dir(args))
            ctrl = load_controller(built.directory)
            reports.append(validate_backend(problem, ctrl, runs))
            named.append({"variant": ctrl.variant, "label": ctrl.label})
    if args.json:
        print(json.dumps({"backends": [{**r.to_dict(), **n} for r, n in zip(reports, named)]}))
    else:
        for r, n in zip(reports, named):
            print(f"{n['label']}: max |du| = {r.max_abs_du:.3e} (tolerance {r.extra['tolerance_du']:.0e}), "
                  f"closed-loop max |dx| = {r.max_abs_dx_closed_loop:.3e}, {r.steps} steps, "
                  f"statuses {st.counts_text(r.statuses)}: {'PASS' if r.passed else 'FAIL'}")
            if r.extra.get("details"):
                print("  details of the replayed steps: " + ", ".join(
                    f"{n} x {name} ({st.detail_message(getattr(st, 'DETAIL_' + name))})"
                    for name, n in r.extra["details"].items()))
            if "chance_constraints_satisfied" in r.extra:   # a backend with a closed-loop rule
                e = r.extra
                print(f"  {r.backend} closed loop ({e['iterations']} QP/step): chance constraints "
                      f"{'satisfied' if e['chance_constraints_satisfied'] else 'VIOLATED'} "
                      f"({e['violations']} violations, reference {e['violations_reference']}), final |dx| = "
                      f"{e['final_state_error']:.2e}, final |dSigma| = {e['final_sigma_error']:.2e}, cost "
                      f"{100 * e['cost_increase']:+.3f}% vs reference"
                      + ("" if e["du_checked"] else
                         f" (per-step |du| checked only with >= {e['du_iterations']} iterations per step)"))
    return 0 if all(r.passed for r in reports) else 1


def register(sub) -> None:
    p = sub.add_parser("validate", help="check the C controllers against the IPOPT reference")
    add_spec(p)
    add_backend(p, "nlp")
    p.add_argument("--steps", type=int, help="closed-loop steps per seed (default simulation.steps)")
    p.add_argument("--seeds", type=int, default=1, help="reference closed loops, one noise seed each (default 1)")
    p.add_argument("--json", action="store_true")
    add_backend_options(p)
    add_cache(p)
    p.set_defaults(func=cmd_validate)
