"""Benchmark of the rti backend: time per sampling time, measured inside C, over >= 2000 steps.

    python benchmarks/rti_bench.py [SPEC] [--seeds 50] [--steps 40] [--iterations K] [--json]
                                   [--c-loop STEPS] [--set KEY=VALUE ...]

Builds SPEC's rti controller in a temporary directory, runs SEEDS closed loops of STEPS steps
(pacgen.simulate, the spec's scenario with new measurement noise per seed; each loop starts cold, so its first step is
the start-up) through pacgen.load, and reports the distribution of P_info.solve_time_s (clock
inside P_solve) and its split from P_rti_timing: linearization (shift, re-simulation, qpdata),
matrix update (A values + KKT refactorization), vector update + warm start, OSQP iterations.
With --c-loop STEPS it also runs the generated example main.c for STEPS steps of one closed loop
(pure C, no Python between the steps; under `chrt -f 10` when allowed, so that other processes
on a shared machine do not preempt it) and reports the distribution of its per-step times.
Not a test: the numbers depend on the machine (docs/rti.md records them).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cffi
import numpy as np

from pacgen import backends
from pacgen.analysis.simulate import Noise, simulate
from pacgen.backends import common as codegen
from pacgen.controllers import cffi_loader as runtime
from pacgen.problem import spec


class Timed:
    """A C controller wrapper that records P_rti_timing after every solve."""

    def __init__(self, ctrl):
        self.c, self.rows = ctrl, []
        self.r_x, self.r_u = ctrl.r_x, ctrl.r_u
        self.ffi = cffi.FFI()
        self.ffi.cdef(f"void {ctrl.prefix}_rti_timing(const void *ws, double *t);")
        self.lib = self.ffi.dlopen(str((Path(ctrl.directory) / f"lib{ctrl.prefix}.so").resolve()))
        self.ws = self.ffi.cast("void *", int(ctrl.ffi.cast("uintptr_t", ctrl.ws)))
        self.t = self.ffi.new("double[5]")
        self.fn = getattr(self.lib, f"{ctrl.prefix}_rti_timing")

    def reset(self):
        self.c.reset()

    def solve(self, x, mu, Sigma):
        res = self.c.solve(x, mu, Sigma)
        self.fn(self.ws, self.t)
        self.rows.append([res.solve_time_s, *list(self.t), res.iterations, res.status])
        return res


def run(name: str, seeds: int, steps: int, iterations: int | None, out: Path, **settings) -> dict:
    """Build and time; ``settings`` override pacgen.backends.rti.DEFAULTS / OSQP_SETTINGS (the tuning sweeps)."""
    problem = spec.load(name)
    built = backends.build(problem, "rti", out, options={"iterations": iterations, **settings})
    ctrl = runtime.load_controller(built.directory)
    ctrl.directory = built.directory
    timed = Timed(ctrl)
    for seed in range(seeds):
        noise = Noise.draw(problem, steps, problem.seed + seed)   # the spec's scenario, new noise per seed
        simulate(problem, timed, steps=steps, noise=noise)
    R = np.array(timed.rows)
    total, lin, mat, vec, osqp_t, admm, qps, status = R.T
    startup = np.zeros(len(R), bool)
    startup[::steps] = True
    rti = ~startup

    def stats(v):
        return {"median_us": 1e6 * float(np.median(v)), "p99_us": 1e6 * float(np.percentile(v, 99)),
                "max_us": 1e6 * float(np.max(v)), "mean_us": 1e6 * float(np.mean(v))}

    return {
        "spec": name, "N": problem.horizon, "steps_total": int(len(R)), "rti_steps": int(rti.sum()),
        "startup_steps": int(startup.sum()), "qp_iterations_per_step": int(np.median(qps[rti])),
        "statuses": {str(int(k)): int(v) for k, v in zip(*np.unique(status, return_counts=True))},
        "rti_step": stats(total[rti]), "all_steps": stats(total), "startup_step": stats(total[startup]),
        "split_median_us": {"linearization": 1e6 * float(np.median(lin[rti])),
                            "matrix_update": 1e6 * float(np.median(mat[rti])),
                            "vector_update": 1e6 * float(np.median(vec[rti])),
                            "osqp_iterations": 1e6 * float(np.median(osqp_t[rti]))},
        "admm_iterations_median": float(np.median(admm[rti])), "admm_iterations_max": float(np.max(admm[rti])),
        "compile_time_s": built.compile_time_s,
    }


def c_loop(directory: Path, problem, steps: int) -> dict:
    """The example main.c of the build, rendered for ``steps`` steps, compiled and run."""
    import re
    import shutil
    import subprocess

    prefix = f"{problem.name}_rti"
    values = codegen.common_values(problem, prefix, "rti")
    text = codegen.render("main.c", **values, **{**codegen.main_values(problem), "steps": steps})
    src = directory / "bench_main.c"
    src.write_text(text)
    exe = directory / "bench_main"
    subprocess.run(["gcc", "-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", str(src), str(directory / f"lib{prefix}.a"),
                    "-lm", "-o", str(exe)], check=True)
    cmd = [str(exe)]
    rt = shutil.which("chrt") and subprocess.run(["chrt", "-f", "10", "true"], capture_output=True).returncode == 0
    if rt:
        cmd = ["chrt", "-f", "10", *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    us = np.array([float(m) for m in re.findall(r", ([0-9.]+) us$", out, re.M)])
    st = np.array([int(line.split("#")[0].split()[-1]) for line in out.splitlines() if "#" in line])
    rest = us[1:]
    return {"steps": int(len(us)), "realtime_priority": bool(rt), "startup_us": float(us[0]),
            "median_us": float(np.median(rest)), "p99_us": float(np.percentile(rest, 99)),
            "max_us": float(np.max(rest)),
            "statuses": {str(int(k)): int(v) for k, v in zip(*np.unique(st, return_counts=True))}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", default="paper_input")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--c-loop", type=int, metavar="STEPS", help="also time STEPS steps of the C example loop")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override an rti build/OSQP setting (pacgen.backends.rti.DEFAULTS, OSQP_SETTINGS)")
    a = ap.parse_args(argv)
    settings = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        settings[k] = json.loads(v)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pacgen-rti-bench-") as tmp:
        r = run(a.spec, a.seeds, a.steps, a.iterations, Path(tmp), **settings)
        if a.c_loop:
            r["c_loop"] = c_loop(Path(tmp) / f"{a.spec}_rti", spec.load(a.spec), a.c_loop)
    r["settings"] = settings
    r["wall_s"] = time.perf_counter() - t0
    if a.json:
        print(json.dumps(r, indent=1))
    else:
        s, sp_ = r["rti_step"], r["split_median_us"]
        print(f"{r['spec']} (N={r['N']}): {r['rti_steps']} RTI steps ({r['qp_iterations_per_step']} QP/step) + "
              f"{r['startup_steps']} start-up steps, statuses {r['statuses']}")
        print(f"  RTI step: median {s['median_us']:.1f} us, p99 {s['p99_us']:.1f} us, max {s['max_us']:.1f} us")
        print(f"  all steps incl. start-up: median {r['all_steps']['median_us']:.1f} us, "
              f"max {r['all_steps']['max_us']:.1f} us; start-up median {r['startup_step']['median_us']:.1f} us")
        print("  split (median): " + ", ".join(f"{k} {v:.1f} us" for k, v in sp_.items())
              + f"; ADMM iterations median {r['admm_iterations_median']:.0f}, max {r['admm_iterations_max']:.0f}")
        if "c_loop" in r:
            c = r["c_loop"]
            print(f"  C loop ({c['steps']} steps{', SCHED_FIFO' if c['realtime_priority'] else ''}): start-up "
                  f"{c['startup_us']:.0f} us, then median {c['median_us']:.1f} us, p99 {c['p99_us']:.1f} us, "
                  f"max {c['max_us']:.1f} us, statuses {c['statuses']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
