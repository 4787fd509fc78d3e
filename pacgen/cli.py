"""The ``pacgen`` command line. Exit codes: 0 ok, 1 solver/compiler failure, 2 bad input."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pacgen import spec
from pacgen.errors import PacgenError


def _progress(label):
    """A one-line progress meter on stderr (only when stderr is a terminal)."""
    if not sys.stderr.isatty():
        return None

    def show(done, total):
        sys.stderr.write(f"\r{label}: {done}/{total}")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def cmd_examples(args):
    for name in spec.BUILTIN:
        first = spec.builtin_text(name).splitlines()[0].lstrip("# ")
        print(f"{name:14s} {first}")
    return 0


def cmd_init(args):
    path = Path(args.file)
    if path.exists() and not args.force:
        raise spec.SpecError("FILE", f"'{path}' exists; use --force to overwrite it")
    path.write_text(spec.template())
    print(f"wrote {path}; edit it, then run: pacgen simulate {path}")
    return 0


def cmd_simulate(args):
    from pacgen.ocp import ReferenceController
    from pacgen.simulate import simulate

    problem = spec.load(args.spec)
    steps = args.steps if args.steps is not None else problem.steps
    seed = args.seed if args.seed is not None else problem.seed
    controller = ReferenceController(problem)
    starts = [np.array(v, float) for v in args.x0] if args.x0 else [problem.x0]
    for v in starts:
        if v.shape != (problem.nx,):
            raise spec.SpecError("--x0", f"needs {problem.nx} numbers, got {v.size}")
    trajs = [simulate(problem, controller, steps=steps, seed=seed, x0=x0, progress=_progress("simulate"))
             for x0 in starts]
    tr = trajs[0]
    if args.save:
        tr.save(args.save)
    if args.plot:
        from pacgen import plots

        region = None
        if problem.nx == 2 and not args.no_region:
            from pacgen.feasibility import region_grid

            region = region_grid(problem, controller)
        plots.closed_loop(problem, trajs, args.plot, region=region)
    failed = int(np.sum(tr.status < 0))
    if args.json:
        out = tr.to_dict()
        out["status_messages"] = sorted({int(s) for s in tr.status})
        print(json.dumps(out))
    else:
        from pacgen import status as st

        print(f"{problem.name}: {steps} steps, seed {seed}, x_final = {np.round(tr.x[-1], 4).tolist()}")
        print(f"  Sigma_final diag = {np.round(np.diag(tr.Sigma[-1]), 5).tolist()}, "
              f"true constraint violations = {tr.violations}, closed-loop cost = {tr.stage_cost.sum():.4f}")
        print(f"  median solve {1e3 * np.median(tr.solve_time_s):.2f} ms, max {1e3 * tr.solve_time_s.max():.2f} ms"
              + ("" if not failed else f"; {failed} step(s) fell back: "
                 + "; ".join(sorted({st.message(int(s)) for s in tr.status if s < 0}))))
        if args.plot:
            print(f"  plot written to {args.plot}")
    return 1 if failed == steps else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pacgen", description="Perception-aware chance-constrained MPC: "
                                     "reference, stabilizing design, C code generation and validation.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("examples", help="list the built-in example problems")
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("init", help="write a commented template spec")
    p.add_argument("file")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_init)

    p = sub.add_parser("simulate", help="run the closed loop with the IPOPT reference controller")
    p.add_argument("spec", nargs="?", default="paper_input", help="TOML file or built-in example name")
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--x0", type=float, nargs="+", action="append", help="initial state (repeatable)")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--no-region", action="store_true", help="skip the feasibility region in --plot")
    p.add_argument("--save", metavar="FILE.npz|FILE.json", help="export the trajectory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate)

    for extra in _extra_commands():
        extra(sub)
    return parser


def _extra_commands():
    """Sub-commands contributed by the later modules (design, build, validate, bench, montecarlo)."""
    out = []
    for module in ("pacgen.design_cli", "pacgen.build_cli", "pacgen.bench_cli"):
        try:
            mod = __import__(module, fromlist=["register"])
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        out.append(mod.register)
    return out


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except PacgenError as exc:
        print(f"pacgen {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (OSError, KeyboardInterrupt) as exc:
        print(f"pacgen {args.command}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, OSError) else 130


if __name__ == "__main__":
    sys.exit(main())
