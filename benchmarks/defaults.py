"""The default controllers on mid-size problems: what a user gets from `pacgen build` without options.

    python benchmarks/defaults.py [--specs quadrotor] [--mid-seeds 0] [--variants default legacy]

For each problem (built-ins by name, and the kept ``--scale mid`` draws of the given seeds) and each
backend, builds the default variant (and with ``--variants legacy`` the whole-problem one) and
reports its variant, RAM (data + bss of the library + sizeof the workspace), text, compile time,
whether two workspaces in two threads give bit-identical results to the same runs one after the
other (tests/c/threads.c under ThreadSanitizer), and whether ``validate`` against IPOPT passes. The
limits it checks are those the defaults were switched for: RAM and text <= 320 KiB, compile <= 15 s.
Writes ``benchmarks/results/defaults_<date>.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests" / "c"))

import pgbuild  # noqa: E402

from pacgen import backends, family  # noqa: E402
from pacgen.analysis import bench  # noqa: E402
from pacgen.analysis.validate import reference_runs, validate_backend  # noqa: E402
from pacgen.controllers.cffi_loader import load_controller  # noqa: E402
from pacgen.problem import spec  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
LIMITS = {"ram_bytes": 320 * 1024, "text_bytes": 320 * 1024, "compile_s": 15.0}
LEGACY = {"nlp": {"solver": "sqpmethod"}, "rti": {"qp": "osqp"}}


def problems(args):
    for name in args.specs:
        yield spec.load(name)
    for seed in args.mid_seeds:
        problem, reason = family.keep(seed, "mid")
        if problem is None:
            print(f"mid seed {seed} not kept: {reason}", file=sys.stderr)
        else:
            yield problem


def check(problem, backend: str, options, tmp: Path, runs) -> dict:
    built = backends.build(problem, backend, tmp, options=options)
    ctrl = load_controller(built.directory)
    mem = bench.memory(ctrl.workspace_size, bench.code_size(built.directory / f"lib{built.prefix}.a"),
                       built.compile_time_s, None)
    row = {"spec": problem.name, "label": ctrl.label, "ram_bytes": mem["ram_bytes"], "text_bytes": mem["text_bytes"],
           "compile_s": round(built.compile_time_s, 2)}
    try:
        pgbuild.threads_bit_identical(tmp / f"threads_{built.prefix}", built, problem)
        row["threads_bit_identical"] = True
    except AssertionError as exc:
        row["threads_bit_identical"] = False
        row["threads_failure"] = str(exc)[-400:]
    report = validate_backend(problem, ctrl, runs)
    row["validate_passed"] = bool(report.passed)
    row["within_limits"] = all(row[k] <= v for k, v in LIMITS.items())
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", nargs="*", default=["quadrotor"])
    ap.add_argument("--mid-seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--variants", nargs="+", choices=("default", "legacy"), default=["default"])
    ap.add_argument("--steps", type=int, default=15)
    args = ap.parse_args(argv)
    date = datetime.datetime.now(datetime.UTC)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for problem in problems(args):
            runs = reference_runs(problem, args.steps, 1)
            for backend in backends.NAMES:
                for variant in args.variants:
                    options = None if variant == "default" else LEGACY[backend]
                    print(f"{problem.name} {backend} {variant} ...", file=sys.stderr, flush=True)
                    rows.append(check(problem, backend, options, Path(tmp) / f"{problem.name}_{variant}", runs))
                    print(json.dumps(rows[-1]), flush=True)
    print("| spec | variant | RAM [KiB] | text [KiB] | compile [s] | two threads = sequential | validate |")
    print("|---|---|---:|---:|---:|---|---|")
    for r in rows:
        print(f"| {r['spec']} | {r['label']} | {r['ram_bytes'] / 1024:.0f} | {r['text_bytes'] / 1024:.0f} "
              f"| {r['compile_s']:.1f} | {'yes' if r['threads_bit_identical'] else 'NO'} "
              f"| {'pass' if r['validate_passed'] else 'FAIL'} |")
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"defaults_{date:%Y%m%d}.json"
    out.write_text(json.dumps({"command": "python benchmarks/defaults.py " + " ".join(argv or sys.argv[1:]),
                               "date_utc": date.isoformat(timespec="seconds"), "machine": platform.platform(),
                               "limits": LIMITS, "rows": rows}, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
