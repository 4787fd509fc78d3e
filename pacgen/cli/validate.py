"""``pacgen validate``: the C controllers against the IPOPT reference on the same data."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from pacgen import backends
from pacgen.cli.commands import help_of
from pacgen.cli.common import (
    add_backend,
    add_backend_options,
    add_cache,
    add_spec,
    cache_dir,
    check_build_dir,
    selected_options,
)
from pacgen.controllers import status as st
from pacgen.errors import SpecError
from pacgen.problem import spec


def cmd_validate(args) -> int:
    from pacgen.analysis.validate import reference_runs, validate_backend
    from pacgen.controllers.cffi_loader import load_controller

    problem = spec.load(args.spec)
    names = backends.select(args.backend)
    if args.dir and len(names) != 1:
        raise SpecError("--dir", "holds one controller: give its --backend")
    check_build_dir(args.dir)
    if args.steps is not None and args.steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    if args.seeds < 1:
        raise SpecError("--seeds", "must be a positive integer")
    steps = args.steps or problem.steps
    options = selected_options(names, args)   # checked before any work
    given = load_controller(args.dir, problem=problem, backend=names[0]) if args.dir else None
    print(f"reference closed loops: {args.seeds} seed(s) x {steps} steps ...", file=sys.stderr, flush=True)
    runs = reference_runs(problem, steps, args.seeds)
    reports, named = [], []
    with tempfile.TemporaryDirectory(prefix="pacgen-validate-") as tmp:
        for backend in names:
            if given is not None:   # an existing build, built for this problem and backend
                ctrl = given
            else:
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
            print(f"{n['label']}: {r.verdict_text}")
            print(f"  replayed: max |du| = {r.max_abs_du:.3e} over all {r.steps} steps (tolerance "
                  f"{r.extra['tolerance_du']:.0e}), statuses {st.counts_text(r.statuses)}; own closed loop: "
                  f"max |dx| = {r.max_abs_dx_closed_loop:.3e}")
            for j in r.to_dict()["judged_steps"]:
                print(f"  step {j['step']}: |du| = {j['abs_du']:.2e}, {j['verdict']} on the OCP (8): {j['reason']}"
                      + resolve_text(j))
            if r.extra.get("details"):
                print("  details of the replayed steps: " + ", ".join(
                    f"{n} x {name} ({st.detail_message(getattr(st, 'DETAIL_' + name))})"
                    for name, n in r.extra["details"].items()))
    return 0 if all(r.passed for r in reports) else 1


def resolve_text(judged: dict) -> str:
    """Where IPOPT, re-solved from each plan, stopped (shown for a judged step)."""
    c, ref = judged.get("c") or {}, judged.get("reference") or {}
    parts = [f"from the {who}'s plan V_N {e['resolved_objective']:.8g}" for who, e in (("C", c), ("reference", ref))
             if e and e.get("resolved_objective") == e.get("resolved_objective")]
    return f" (IPOPT re-solved: {', '.join(parts)})" if parts else ""


def register(sub) -> None:
    p = sub.add_parser("validate", help=help_of("validate"))
    add_spec(p)
    add_backend(p, "nlp")
    p.add_argument("--steps", type=int, help="closed-loop steps per seed (default simulation.steps)")
    p.add_argument("--seeds", type=int, default=1, help="reference closed loops, one noise seed each (default 1)")
    p.add_argument("--json", action="store_true")
    add_backend_options(p)
    add_cache(p)
    p.add_argument("--dir", metavar="DIR", help="validate the controller built in DIR (a `pacgen build` output) "
                   "instead of building one; refused (exit 2) when it was built for another problem or backend")
    p.set_defaults(func=cmd_validate)
