"""Timing of the controllers on the spec's closed-loop scenario, in one process, interleaved.

Every selected controller runs the same closed loop (the spec's x0, environment and noise, seed
``simulation.seed``) one after the other, and the order rotates from repeat to repeat, so slow
drifts of the machine (frequency scaling, other load) spread evenly over the controllers. One
warm-up run per controller precedes the measured ones. The per-step solve time is the C
library's own measurement (``P_info.solve_time_s``, taken inside ``P_solve``) for the C backends
and a ``perf_counter`` around the whole ``solve`` call for the IPOPT reference. The process pins
itself to one core by default. Static memory is the workspace size (``P_workspace_size()``), code
size the text + data + bss totals that ``size`` reports for the static library ``lib<prefix>.a``.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis.simulate import Noise, simulate
from pacgen.errors import SpecError
from pacgen.problem.spec import Problem


def select_backends(choice) -> list:
    """``--backend`` value(s) -> ordered list of controller names; "all" means every one of the registry.

    Raises
    ------
    SpecError
        Naming ``--backend`` for an unknown name.
    """
    names = [choice] if isinstance(choice, str) else list(choice)
    out = []
    for n in names:
        for b in backends.select(n, with_reference=True):
            if b not in out:
                out.append(b)
    return out


# ----------------------------------------------------------------------------- machine

def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def pin(cores) -> list | None:
    """Pin this process to ``cores`` (a list of CPU ids); ``None``: leave the affinity alone.
    Returns the affinity in force afterwards (``None`` where the OS has no affinity call)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    if cores is not None:
        allowed = os.sched_getaffinity(0)
        bad = [c for c in cores if c not in allowed]
        if bad:
            raise SpecError("--cores", f"core(s) {bad} not available to this process (allowed: {sorted(allowed)})")
        os.sched_setaffinity(0, set(cores))
    return sorted(os.sched_getaffinity(0))


def default_core() -> list:
    """One core: the highest-numbered one this process may use (core 0 takes most interrupts)."""
    if hasattr(os, "sched_getaffinity"):
        return [max(os.sched_getaffinity(0))]
    return [0]


def machine_info(pinned=None) -> dict:
    import casadi
    import numpy

    info = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "pinned_cores": pinned,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "casadi": casadi.__version__,
        "compiler": _compiler(),
        "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }
    try:
        import osqp

        info["osqp"] = getattr(osqp, "__version__", "unknown")
    except ImportError:
        pass
    return info


def _compiler() -> str:
    try:
        out = subprocess.run(["cc", "--version"], capture_output=True, text=True, timeout=10).stdout
        return out.splitlines()[0].strip() if out else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def code_size(lib: str | Path) -> dict | None:
    """text, data, bss and their total over all members of a static library (``size -t``)."""
    try:
        proc = subprocess.run(["size", "-t", str(lib)], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    return parse_size(proc.stdout)


def parse_size(text: str) -> dict | None:
    """The TOTALS line of ``size -t`` (Berkeley format): text data bss dec hex."""
    for line in reversed(text.strip().splitlines()):
        m = re.match(r"\s*(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+[0-9a-fA-F]+\s+", line + " ")
        if m:
            text_b, data_b, bss_b, total = (int(g) for g in m.groups())
            return {"text": text_b, "data": data_b, "bss": bss_b, "total": total}
    return None


# ----------------------------------------------------------------------------- controllers

class TimedReference:
    """The IPOPT reference with its solve timed around the whole call (guess + IPOPT + unpack)."""

    backend = name = "reference"

    def __init__(self, problem: Problem):
        from pacgen.controllers.reference import ReferenceController

        self.inner = ReferenceController(problem)
        self.r_x, self.r_u = self.inner.r_x, self.inner.r_u

    def reset(self):
        self.inner.reset()

    def solve(self, x, mu, Sigma):
        t0 = time.perf_counter()
        res = self.inner.solve(x, mu, Sigma)
        res.solve_time_s = time.perf_counter() - t0
        return res


@dataclasses.dataclass
class Entry:
    backend: str
    horizon: int
    controller: object
    workspace_bytes: int | None = None
    code_size: dict | None = None
    library_bytes: int | None = None
    compile_time_s: float | None = None
    times: list = dataclasses.field(default_factory=list)
    iterations: list = dataclasses.field(default_factory=list)
    statuses: list = dataclasses.field(default_factory=list)

    def row(self, reference_median: float | None) -> dict:
        t = np.concatenate(self.times) if self.times else np.zeros(0)
        it = np.concatenate(self.iterations) if self.iterations else np.zeros(0)
        stat = np.concatenate(self.statuses) if self.statuses else np.zeros(0, int)
        us = 1e6 * t
        median = float(np.median(us)) if us.size else float("nan")
        codes, counts = np.unique(stat, return_counts=True)
        return {
            "backend": self.backend, "horizon": self.horizon,
            "median_us": median,
            "p90_us": float(np.percentile(us, 90)) if us.size else float("nan"),
            "p99_us": float(np.percentile(us, 99)) if us.size else float("nan"),
            "max_us": float(us.max()) if us.size else float("nan"),
            "mean_us": float(us.mean()) if us.size else float("nan"),
            "samples": int(us.size),
            "iterations_median": float(np.median(it)) if it.size else float("nan"),
            "ratio_to_reference": (median / reference_median) if reference_median else None,
            "speedup_vs_reference": (reference_median / median) if reference_median and median > 0 else None,
            "workspace_bytes": self.workspace_bytes,
            "code_size": self.code_size,
            "library_bytes": self.library_bytes,
            "compile_time_s": self.compile_time_s,
            "statuses": {str(int(c)): int(n) for c, n in zip(codes, counts)},
        }


def make_entry(problem: Problem, backend: str, build_dir: Path, cache: dict | None = None,
               options: dict | None = None) -> Entry:
    """The controller for one (backend, horizon), built and compiled into ``build_dir`` once."""
    key = (backend, problem.horizon)
    if cache is not None and key in cache:
        return cache[key]
    if backend == "reference":
        entry = Entry(backend, problem.horizon, TimedReference(problem))
    else:
        from pacgen.controllers.cffi_loader import load_controller

        built = backends.build(problem, backend, build_dir / f"N{problem.horizon}", options=options)
        lib_a = built.directory / f"lib{built.prefix}.a"
        ctrl = load_controller(built.directory)
        entry = Entry(backend, problem.horizon, ctrl, workspace_bytes=int(ctrl.workspace_size),
                      code_size=code_size(lib_a), library_bytes=built.library_bytes,
                      compile_time_s=built.compile_time_s)
    if cache is not None:
        cache[key] = entry
    return entry


# ----------------------------------------------------------------------------- the benchmark

def run(problem: Problem, backends, steps: int | None = None, repeat: int = 5, horizons=None,
        cores="default", warmup: int = 1, build_dir: str | Path | None = None, log=None,
        options: dict | None = None) -> dict:
    """Build every (backend, horizon), pin, warm up, then time interleaved closed loops.

    ``cores``: "default" (one core), ``None`` (no pinning) or a list of CPU ids; ``options``:
    build options per backend name (``{"nlp": {...}}``).
    Returns ``{"machine", "settings", "results"}`` with one result row per (horizon, backend).
    """
    backends = select_backends(backends)
    steps = problem.steps if steps is None else int(steps)
    if steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    if repeat < 1:
        raise SpecError("--repeat", "must be a positive integer")
    horizons = [problem.horizon] if not horizons else [int(n) for n in horizons]
    if any(n < 1 for n in horizons):
        raise SpecError("--horizon", "must be positive integers")
    if cores not in ("default", None) and hasattr(os, "sched_getaffinity"):
        bad = [c for c in cores if c not in os.sched_getaffinity(0)]
        if bad:
            raise SpecError("--cores", f"core(s) {bad} not available to this process "
                            f"(allowed: {sorted(os.sched_getaffinity(0))})")
    log = log or (lambda msg: None)
    with tempfile.TemporaryDirectory(prefix="pacgen-bench-") as tmp:
        root = Path(build_dir) if build_dir else Path(tmp)
        cache, groups = {}, []
        for n in horizons:  # build everything before pinning: make runs in parallel
            prob_n = problem if n == problem.horizon else problem.replace(horizon=n)
            entries = []
            for b in backends:
                log(f"preparing {b} at N = {n} ...")
                entries.append(make_entry(prob_n, b, root, cache, (options or {}).get(b)))
            groups.append((prob_n, entries))
        before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        try:
            pinned = pin(default_core() if cores == "default" else cores)
            _measure(groups, steps, repeat, warmup, log)
        finally:  # a library caller (tests) gets its affinity back
            if before is not None:
                os.sched_setaffinity(0, before)
        results = []
        for _prob_n, entries in groups:
            ref = next((e for e in entries if e.backend == "reference"), None)
            ref_median = float(np.median(np.concatenate(ref.times))) * 1e6 if ref else None
            results.extend(e.row(ref_median) for e in entries)
    return {
        "machine": machine_info(pinned),
        "settings": {"spec": problem.name, "steps": steps, "repeat": repeat, "warmup": warmup,
                     "horizons": horizons, "backends": backends,
                     "timing": {"reference": "perf_counter around ReferenceController.solve",
                                "nlp": "inside C (P_info.solve_time_s)", "rti": "inside C (P_info.solve_time_s)"}},
        "results": results,
    }


def _measure(groups, steps, repeat, warmup, log):
    """Warm-up, then ``repeat`` rounds in which every controller runs the closed loop once; the
    order rotates by one controller per round."""
    for prob_n, entries in groups:
        noise = Noise.draw(prob_n, steps, prob_n.seed)
        log(f"timing N = {prob_n.horizon}: {len(entries)} controller(s) x {repeat} repeat(s) x {steps} steps")
        for _ in range(warmup):
            for e in entries:
                simulate(prob_n, e.controller, steps=steps, noise=noise)
        for rep in range(repeat):
            order = entries[rep % len(entries):] + entries[:rep % len(entries)]
            for e in order:
                tr = simulate(prob_n, e.controller, steps=steps, noise=noise)
                e.times.append(np.asarray(tr.solve_time_s, float))
                e.iterations.append(np.asarray(tr.iterations, float))
                e.statuses.append(np.asarray(tr.status, int))


# ----------------------------------------------------------------------------- reporting

def _fmt_us(v) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:,.0f}" if v >= 100 else f"{v:.1f}"


def table(report: dict) -> str:
    m = report["machine"]
    pinned = m.get("pinned_cores")
    lines = [f"machine: {m['cpu_model']}, {m['cores']} cores; pinned to {pinned if pinned else 'no core'}; "
             f"{m['date_utc']}",
             f"scenario: {report['settings']['spec']}, {report['settings']['steps']} steps x "
             f"{report['settings']['repeat']} repeats (interleaved, after {report['settings']['warmup']} warm-up)",
             "",
             f"{'backend':10s} {'N':>4s} {'median us':>10s} {'p90 us':>9s} {'p99 us':>9s} {'max us':>9s} "
             f"{'samples':>7s} {'iters':>5s} {'x ref':>8s} {'workspace B':>11s} {'code B':>9s}"]
    for r in report["results"]:
        ratio = r["ratio_to_reference"]
        cs = r["code_size"]["total"] if r.get("code_size") else None
        lines.append(f"{r['backend']:10s} {r['horizon']:4d} {_fmt_us(r['median_us']):>10s} {_fmt_us(r['p90_us']):>9s} "
                     f"{_fmt_us(r['p99_us']):>9s} {_fmt_us(r['max_us']):>9s} {r['samples']:7d} "
                     f"{r['iterations_median']:5.0f} {('%.4f' % ratio) if ratio is not None else '-':>8s} "
                     f"{r['workspace_bytes'] if r['workspace_bytes'] is not None else '-':>11} "
                     f"{cs if cs is not None else '-':>9}")
    lines.append("x ref: median / reference median of the same run; code B: text+data+bss of lib<prefix>.a")
    return "\n".join(lines)


def plot(report: dict, path: str) -> None:
    """Median (markers) and p90-p99 (bars) solve time against N, log-log, one line per backend."""
    import matplotlib.pyplot as plt

    from pacgen.analysis import plots  # noqa: F401  (headless backend)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for b in dict.fromkeys(r["backend"] for r in report["results"]):
        rows = sorted((r for r in report["results"] if r["backend"] == b), key=lambda r: r["horizon"])
        N = np.array([r["horizon"] for r in rows], float)
        med = np.array([r["median_us"] for r in rows])
        p90 = np.array([r["p90_us"] for r in rows])
        p99 = np.array([r["p99_us"] for r in rows])
        line, = ax.loglog(N, med, "o-", label=f"{b} (median)")
        ax.vlines(N, p90, p99, color=line.get_color(), alpha=0.6)
        if len(N) >= 2 and np.all(med > 0):
            slope = np.polyfit(np.log(N), np.log(med), 1)[0]
            line.set_label(f"{b} (median, slope {slope:.2f})")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    horizons = sorted({r["horizon"] for r in report["results"]})
    ax.set_xticks(horizons)
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("horizon N")
    ax.set_ylabel("solve time per step [us]")
    m = report["machine"]
    ax.set_title(f"{report['settings']['spec']}: {m['cpu_model']}", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main_log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
