"""``pacgen target-test``: the closed loop on a microcontroller under QEMU, against the host build."""

from __future__ import annotations

import json

from pacgen import backends
from pacgen.backends import targets
from pacgen.cli.commands import help_of
from pacgen.cli.common import (
    add_backend,
    add_backend_options,
    add_float,
    add_output,
    add_spec,
    log,
    precision,
    selected_options,
)
from pacgen.controllers import status as st
from pacgen.errors import SpecError
from pacgen.problem import spec


def _summary(r, prefix: str) -> str:
    i = r.instructions
    return "\n".join([
        f"{prefix} on {r.target} ({r.real}, {r.steps} steps): max |du| vs host double = "
        f"{r.max_abs_du_vs_host_double:.3e} (tolerance {r.tolerance:g}): {'PASS' if r.passed else 'FAIL'}",
        f"  statuses: {st.counts_text(r.statuses)} (host double: {st.counts_text(r.host_statuses)})"
        + (f"; not solved where the host double build solved at steps {r.unconverged_steps}"
           if r.unconverged_steps else ""),
        f"  instructions per solve (QEMU -icount): start-up {i['startup']:,}, steady median {i['median']:,}, "
        f"max {i['max']:,}",
        f"  flash {r.flash_bytes:,} B, RAM {r.ram_bytes:,} B, stack {r.stack_bytes:,} B (measured), "
        f"soft-double call sites {r.soft_double_calls:,}",
        _bound_line(r)])


def _bound_line(r) -> str:
    if r.bound is None:
        return "  worst-case bound: none stated by this build"
    b = r.bound
    return (f"  worst-case bound {b['instructions']:,} instructions per solve ({b['instructions'] / max(1, r.instructions['median']):.1f} x "
            f"the median; {b['iterations']:,} interior-point iterations x {b['per_iteration']:,} + {b['qps']} QPs x "
            f"{b['per_qp']:,} + {b['fixed']:,}): {'held' if r.within_bound else 'EXCEEDED'}")


def cmd_target_test(args) -> int:
    from pacgen.analysis import target_test

    problem = spec.load(args.spec)
    names = backends.select(args.backend)
    if args.steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    if not args.tolerance > 0:
        raise SpecError("--tolerance", "must be a positive number")
    options = selected_options(names, args)   # checked before any work
    targets.check_emulator(targets.get(args.target))
    reports = []
    for backend in names:
        r = target_test.run(problem, backend, args.target, precision(args), args.steps, options[backend],
                            args.keep, args.tolerance, log)
        reports.append(r)
        if not args.json:
            print(_summary(r, f"{problem.name}_{backend}, {r.label}"), flush=True)
    if args.json:
        data = [r.as_json() for r in reports]
        print(json.dumps(data[0] if len(data) == 1 else data))
    failed = [r for r in reports if not r.passed]
    for r in failed:
        if not r.agrees:
            log(f"pacgen target-test: {r.label} on {r.target} ({r.real}) differs from the host double build by "
                f"max |du| = {r.max_abs_du_vs_host_double:.3e} > {r.tolerance:g}")
        if r.unconverged_steps:
            log(f"pacgen target-test: {r.label} on {r.target} ({r.real}) did not solve at steps {r.unconverged_steps} "
                "where the host double build did (iteration limit or fallback)")
    over = [r for r in reports if not r.within_bound]
    for r in over:
        log(f"pacgen target-test: {r.backend} on {r.target} ({r.real}): a solve took "
            f"{max(r.instructions['startup'], r.instructions['max']):,} instructions > the build's worst-case bound "
            f"{r.bound['instructions']:,}")
    return 1 if failed or over else 0


def register(sub) -> None:
    p = sub.add_parser("target-test", help=help_of("target-test"))
    add_spec(p)
    add_backend(p, "all")
    with_board = [t.name for t in targets.REGISTRY.values() if t.board]
    p.add_argument("--target", default=with_board[0], choices=targets.NAMES,
                   help=f"the target (one with a QEMU board: {', '.join(with_board)}; default {with_board[0]})")
    add_float(p, "the target build in single precision (the host build is double)")
    p.add_argument("--steps", type=int, default=40, help="closed-loop steps (default 40)")
    p.add_argument("--tolerance", type=float, default=backends.FLOAT_DU_TOLERANCE,
                   help=f"largest max |du| vs host double that passes (default {backends.FLOAT_DU_TOLERANCE}; exit 1 above it)")
    add_output(p, "--keep", "dir", metavar="DIR", help="keep the builds and programs in DIR (default: a temporary folder)")
    p.add_argument("--json", action="store_true")
    add_backend_options(p)
    p.set_defaults(func=cmd_target_test)
