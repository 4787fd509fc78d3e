"""``pacgen build``: generate and compile the C controller(s), print the certificate, validate quickly."""

from __future__ import annotations

import sys
from pathlib import Path

from pacgen import backends
from pacgen.backends import targets
from pacgen.cli.commands import help_of
from pacgen.cli.common import (
    add_backend,
    add_backend_options,
    add_cache,
    add_output,
    add_spec,
    cache_dir,
    selected_options,
)
from pacgen.errors import SpecError
from pacgen.problem import spec

DEFAULT_OUT = "build"   # untracked: the committed generated/ changes only on purpose


def cmd_build(args) -> int:
    problem = spec.load(args.spec)
    names = backends.select(args.backend)
    if args.name and len(names) > 1:
        raise SpecError("--name", "give --name only with a single --backend")
    precision = "float" if args.float else "double"
    target = targets.get(args.target)
    out = Path(args.out)
    options = selected_options(names, args)   # checked before any work
    results, cache = [], cache_dir(args)
    for backend in names:
        print(f"building {backend} backend of {problem.name} for {target.name} ...", file=sys.stderr, flush=True)
        results.append(backends.build(problem, backend, out, args.name, precision=precision,
                                      options=options[backend], target=target.name,
                                      cache=cache))
    for r in results:
        how = "from the build cache" if r.cached else f"compiled in {r.compile_time_s:.1f} s"
        print(f"{r.prefix}: {r.directory}/  ({len(r.files)} source files, lib{r.prefix}.a "
              f"{r.library_bytes / 1024:.0f} KiB, workspace {r.workspace_bytes} B, {how})")
        if r.footprint:
            print(footprint_line(r.prefix, target.name, r.footprint))
    certified = _print_certificate(problem, results, cache)
    if target.name != targets.HOST:
        print(f"the {target.name} libraries run on the target only: `pacgen target-test` runs them under QEMU "
              "against the host build")
    elif not args.no_validate:
        from pacgen.analysis.validate import reference_runs, validate_backend
        from pacgen.controllers.cffi_loader import load_controller

        runs = reference_runs(problem, min(problem.steps, 15), 1)
        failed = []
        for backend, r in zip(names, results):
            ctrl = load_controller(r.directory)
            rep = validate_backend(problem, ctrl, runs)
            print(f"quick validation of {r.prefix}, {ctrl.label} ({rep.steps} steps vs IPOPT): max |du| = "
                  f"{rep.max_abs_du:.2e}, closed-loop max |dx| = {rep.max_abs_dx_closed_loop:.2e}: "
                  f"{rep.verdict_text}")
            if not rep.passed:
                failed.append((backend, r))
        for backend, r in failed:
            flags = backends.get(backend).flags(options[backend])
            print(f"pacgen build: the quick validation of {r.prefix} FAILED (exit 1); the library stays in "
                  f"{r.directory}/. Details: pacgen validate {args.spec} --backend {backend}{flags}; "
                  "--no-validate skips the check.", file=sys.stderr)
        if failed:
            return 1
    if not certified and not args.allow_uncertified:
        print(f"pacgen build: the design of {problem.name} is not certified (exit 1): a condition of the "
              "certificate (Corollary 3) fails, so the controller has no stability guarantee; the library stays in "
              f"{', '.join(str(r.directory) + '/' for r in results)}. Details and remedies: pacgen design "
              f"{args.spec}; --allow-uncertified accepts it.", file=sys.stderr)
        return 1
    return 0


def footprint_line(prefix: str, target: str, fp: dict) -> str:
    """Flash, RAM and stack of a cross-compiled library (pacgen.backends.targets.Footprint)."""
    return (f"  {target}: flash {fp['flash_bytes']:,} B (text {fp['text']:,} + data {fp['data']:,}), "
            f"RAM {fp['ram_bytes']:,} B (data {fp['data']:,} + bss {fp['bss']:,} + workspace "
            f"{fp['workspace_bytes']:,}), largest stack frame {fp['largest_frame_bytes']:,} B "
            f"({fp['largest_frame_function']}), soft-double call sites {fp['soft_double_calls']:,}")


def _print_certificate(problem, results, cache) -> bool:
    """The Corollary 3 certificate in short (`pacgen build` prints it; `pacgen design` in full):
    its count, each failing condition with its remedy, and ``"certified"`` in every build's
    problem.json. Computed once per spec and kept with the build in the cache
    (``cache.annotate``), so that a build from the cache neither designs nor checks again.
    Returns whether the design is certified."""
    outcome = next((r.certificate for r in results if r.certificate is not None), None)
    if outcome is None or "certified" not in outcome:
        from pacgen.design.certificate import summary

        outcome = summary(problem)
        if cache is not None:
            from pacgen.backends import cache as build_cache

            for r in results:
                if r.cache_key is not None:
                    build_cache.annotate(cache, r.cache_key, {"certificate": outcome})
    certified = bool(outcome["certified"])
    for r in results:
        _mark_certified(Path(r.directory) / "problem.json", certified)
    if "error" in outcome:
        print(f"design certificate: no stabilizing design ({outcome['error']})")
        return False
    n, failing = outcome["conditions"], outcome["failing"]
    print(f"design certificate: {n - len(failing)}/{n} conditions pass"
          + ("" if not failing else " (failing: " + "; ".join(failing) + ")") + "; details: pacgen design")
    by_fix: dict = {}
    for name, fix in zip(failing, outcome["remedies"]):
        by_fix.setdefault(fix, []).append(name.split(" ")[0])
    for fix, names in by_fix.items():
        print(f"  remedy for {', '.join(names)}: {fix}")
    return certified


def _mark_certified(path: Path, certified: bool) -> None:
    """``"certified"`` in a build's problem.json: whether its design passes every condition of the
    certificate (``pacgen design``)."""
    import json

    if path.is_file():
        meta = json.loads(path.read_text())
        meta["certified"] = certified
        path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def register(sub) -> None:
    p = sub.add_parser("build", help=help_of("build"))
    add_spec(p)
    add_backend(p, "nlp")
    add_output(p, "--out", "dir", default=DEFAULT_OUT, metavar="DIR",
               help=f"output folder; the controller goes to DIR/<prefix>/ (default {DEFAULT_OUT}/)")
    p.add_argument("--name", help="C symbol prefix (default <name>_<backend>)")
    p.add_argument("--float", action="store_true",
                   help="compute in single precision, the API included (float arrays)")
    p.add_argument("--target", default=targets.HOST, choices=targets.NAMES,
                   help=f"where the library runs: {'; '.join(f'{t.name}: {t.summary}' for t in targets.REGISTRY.values())} "
                        f"(default {targets.HOST})")
    p.add_argument("--no-validate", action="store_true", help="skip the quick validation")
    p.add_argument("--allow-uncertified", action="store_true",
                   help="exit 0 even when the design certificate (Corollary 3, `pacgen design`) fails")
    add_backend_options(p)
    add_cache(p)
    p.set_defaults(func=cmd_build)
