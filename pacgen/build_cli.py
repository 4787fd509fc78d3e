"""`pacgen build` and `pacgen validate`."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from pacgen import spec
from pacgen import status as st
from pacgen.errors import SpecError

BACKENDS = ("nlp", "rti")


def _backends(choice: str) -> list:
    return list(BACKENDS) if choice == "all" else [choice]


def _available(backend: str) -> bool:
    if backend == "nlp":
        return True
    try:
        import pacgen.codegen_rti  # noqa: F401
    except ModuleNotFoundError:
        return False
    return True


def _rti_options(args):
    """The --rti-* options as a context for codegen.build (no-op for the nlp backend)."""
    import contextlib

    its, startup = getattr(args, "rti_iterations", None), getattr(args, "rti_startup_iterations", None)
    cap = getattr(args, "rti_admm_cap", None)
    for flag, v in (("--rti-iterations", its), ("--rti-startup-iterations", startup), ("--rti-admm-cap", cap)):
        if v is not None and v < 1:
            raise SpecError(flag, "must be a positive integer")
    if its is None and startup is None and cap is None:
        return contextlib.nullcontext()
    from pacgen import codegen_rti

    return codegen_rti.options(iterations=its, startup_iterations=startup, rti_max_iter=cap)


def _check_backends(names):
    for b in names:
        if not _available(b):
            raise SpecError("--backend", f"backend {b!r} is not available in this version")


def cmd_build(args):
    from pacgen import codegen, runtime
    from pacgen.validate import reference_runs, validate_backend

    problem = spec.load(args.spec)
    names = _backends(args.backend)
    _check_backends(names)
    if args.name and len(names) > 1:
        raise SpecError("--name", "give --name only with a single --backend")
    out = Path(args.out)
    results = []
    for backend in names:
        print(f"building {backend} backend of {problem.name} ...", file=sys.stderr, flush=True)
        with _rti_options(args):
            results.append(codegen.build(problem, backend, out, args.name, single=args.float))
    for r in results:
        print(f"{r.prefix}: {r.directory}/  ({len(r.files)} source files, lib{r.prefix}.a "
              f"{r.library_bytes / 1024:.0f} KiB, workspace {r.workspace_bytes} B, "
              f"compiled in {r.compile_time_s:.1f} s)")
    _print_certificate(problem)
    if not args.no_validate:
        runs = reference_runs(problem, min(problem.steps, 15), 1)
        for r in results:
            rep = validate_backend(problem, runtime.load(r.directory), runs)
            print(f"quick validation of {r.prefix} ({rep.steps} steps vs IPOPT): max |du| = {rep.max_abs_du:.2e}, "
                  f"closed-loop max |dx| = {rep.max_abs_dx_closed_loop:.2e}: "
                  f"{'PASS' if rep.passed else 'FAIL'}")
    return 0


def _print_certificate(problem):
    """One line of the Corollary 3 certificate (`pacgen design` prints it in full)."""
    from pacgen.design import certificate
    from pacgen.errors import DesignError

    try:
        _, conditions, _ = certificate(problem)
    except DesignError as exc:
        print(f"design certificate: no stabilizing design ({exc})")
        return
    failed = [c for c in conditions if not c.passed]
    print(f"design certificate: {len(conditions) - len(failed)}/{len(conditions)} conditions pass"
          + ("" if not failed else " (failing: " + "; ".join(c.name for c in failed) + ")")
          + "; details: pacgen design")


def cmd_validate(args):
    from pacgen import codegen, runtime
    from pacgen.validate import reference_runs, validate_backend

    problem = spec.load(args.spec)
    names = _backends(args.backend)
    _check_backends(names)
    steps = args.steps or problem.steps
    print(f"reference closed loops: {args.seeds} seed(s) x {steps} steps ...", file=sys.stderr, flush=True)
    runs = reference_runs(problem, steps, args.seeds)
    reports = []
    with tempfile.TemporaryDirectory(prefix="pacgen-validate-") as tmp:
        for backend in names:
            print(f"building and validating {backend} ...", file=sys.stderr, flush=True)
            with _rti_options(args):
                built = codegen.build(problem, backend, Path(tmp), None)
            reports.append(validate_backend(problem, runtime.load(built.directory), runs))
    if args.json:
        print(json.dumps({"backends": [r.to_dict() for r in reports]}))
    else:
        for r in reports:
            print(f"{r.backend}: max |du| = {r.max_abs_du:.3e} (tolerance {r.extra['tolerance_du']:.0e}), "
                  f"closed-loop max |dx| = {r.max_abs_dx_closed_loop:.3e}, {r.steps} steps, "
                  f"statuses {r.statuses}: {'PASS' if r.passed else 'FAIL'}")
            if r.extra.get("details"):
                print("  details of the replayed steps: " + ", ".join(
                    f"{n} x {name} ({st.detail_message(getattr(st, 'DETAIL_' + name))})"
                    for name, n in r.extra["details"].items()))
            if r.backend == "rti":
                e = r.extra
                print(f"  rti ({e['rti_iterations']} QP/step): chance constraints "
                      f"{'satisfied' if e['chance_constraints_satisfied'] else 'VIOLATED'} "
                      f"({e['violations']} violations, reference {e['violations_reference']}), final |dx| = "
                      f"{e['final_state_error']:.2e}, final |dSigma| = {e['final_sigma_error']:.2e}, cost "
                      f"{100 * e['cost_increase']:+.3f}% vs reference"
                      + ("" if e["du_checked"] else " (per-step |du| checked only with --rti-iterations >= 20)"))
    return 0 if all(r.passed for r in reports) else 1


def _add_rti_arguments(p):
    p.add_argument("--rti-iterations", type=int, metavar="K",
                   help="rti backend: QP iterations per sampling time (default 1)")
    p.add_argument("--rti-startup-iterations", type=int, metavar="K",
                   help="rti backend: QP iterations at the first step (default 30)")
    p.add_argument("--rti-admm-cap", type=int, metavar="N",
                   help="rti backend: ADMM iterations per QP of an RTI step (default 100; bounds the step time)")


def register(sub):
    p = sub.add_parser("build", help="generate and compile the C controller(s)")
    p.add_argument("spec", nargs="?", default="paper_input")
    p.add_argument("--backend", choices=["nlp", "rti", "all"], default="nlp")
    p.add_argument("--out", default="generated", help="output directory (default generated/)")
    p.add_argument("--name", help="C symbol prefix (default <name>_<backend>)")
    p.add_argument("--float", action="store_true",
                   help="nlp backend: compute in single precision (the API stays double)")
    p.add_argument("--no-validate", action="store_true", help="skip the quick validation")
    _add_rti_arguments(p)
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("validate", help="prove the C controllers agree with the IPOPT reference")
    p.add_argument("spec", nargs="?", default="paper_input")
    p.add_argument("--backend", choices=["nlp", "rti", "all"], default="nlp")
    p.add_argument("--steps", type=int)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--json", action="store_true")
    _add_rti_arguments(p)
    p.set_defaults(func=cmd_validate)
