"""Timing of the controllers on the spec's closed-loop scenario, in one process, interleaved.

Every selected controller runs the same closed loop (the spec's x0, environment and noise, seed
``simulation.seed``) one after the other, and the order rotates from repeat to repeat, so slow
drifts of the machine (frequency scaling, other load) spread evenly over the controllers. One
warm-up run per controller precedes the measured ones. The per-step solve time is the C
library's own measurement (``P_info.solve_time_s``, taken inside ``P_solve``) for the C backends
and a ``perf_counter`` around the whole ``solve`` call for the IPOPT reference. The process pins
itself to one core by default. Memory of a compiled controller: ``ram_bytes`` is data + bss of
every object of the static library ``lib<prefix>.a`` (``size``) plus the workspace
(``P_workspace_size()``): all the RAM it needs except its stack, which is not measured on the host
(``largest_frame_bytes``, from gcc -fstack-usage, is one function's frame, not the depth);
``text_bytes`` its code; ``compile_s`` the compiler's wall time. With several horizons the report
has the least-squares growth exponent in N of the median step, RAM and text (``growth``).

Every run starts from a fresh ``init``/``reset``: its first solve is the start-up (a cold start:
rti iterates its QP up to its start-up budget there), reported apart as ``startup_us``; median,
p90, p99 and max are over the other steps, the steady state a control loop lives in.

``loop = "c"`` times the C backends in the generated example ``main.c`` instead (plant, estimator
and controller in C, no Python between the steps; its own noise generator), compiled with
``make main`` and run ``repeat`` times, under SCHED_FIFO (``chrt -f``) where the process may
raise its priority; where it may not, the loop runs at normal priority and the result says so.
The reference has no C loop: it is always timed from Python.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen import backends as backends_registry  # ``run``'s argument shadows the name
from pacgen.analysis import deadline
from pacgen.analysis.simulate import Noise, simulate
from pacgen.backends import targets
from pacgen.backends.precision import check as check_precision
from pacgen.backends.result import default_prefix
from pacgen.controllers import status
from pacgen.errors import SolverError, SpecError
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


def _variant_list(options) -> list:
    """The build options of each variant of one backend: a list of them, or one (None: the defaults)."""
    return list(options) if isinstance(options, list) else [options]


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
    """text, data, bss and their total over all members of a static library (``size -t``), None
    where ``size`` is missing or fails."""
    try:
        text, data, bss = targets.section_sizes(targets.get(targets.HOST), Path(lib))
    except (OSError, SolverError):
        return None
    return {"text": text, "data": data, "bss": bss, "total": text + data + bss}


def growth_exponent(horizons, values) -> float | None:
    """The exponent p of values ~ c N^p: the least-squares slope of log(values) on log(N).

    None with fewer than two distinct horizons or a value that is not positive (no logarithm).
    """
    N = np.asarray(horizons, float)
    y = np.asarray([np.nan if v is None else v for v in values], float)
    if N.size < 2 or np.unique(N).size < 2 or not np.all(np.isfinite(y)) or np.any(y <= 0) or np.any(N <= 0):
        return None
    return float(np.polyfit(np.log(N), np.log(y), 1)[0])


GROWTH = {"time": "median_us", "ram": "ram_bytes", "text": "text_bytes"}


def growth(rows: list) -> dict:
    """Per backend, the growth exponents in N (:func:`growth_exponent`) of the median step time,
    ``ram_bytes`` and ``text_bytes`` over the horizons of ``rows`` (None where not defined)."""
    out = {}
    for b in dict.fromkeys(r.get("label", r["backend"]) for r in rows):
        mine = sorted((r for r in rows if r.get("label", r["backend"]) == b), key=lambda r: r["horizon"])
        out[b] = {name: growth_exponent([r["horizon"] for r in mine], [r[key] for r in mine])
                  for name, key in GROWTH.items()}
    return out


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


def timing_stats(runs_s) -> dict:
    """Start-up and steady-state statistics of per-run solve times (seconds; one array per run).

    The first step of every run is its start-up (median and max over the runs); the percentiles
    are over all other steps of all runs. Every figure in microseconds (None without samples).
    """
    runs_us = [1e6 * np.asarray(r, float) for r in runs_s if len(r)]
    first = np.array([r[0] for r in runs_us])
    rest = np.concatenate([r[1:] for r in runs_us]) if runs_us else np.zeros(0)
    out = dict.fromkeys(("startup_us", "startup_max_us", "median_us", "p90_us", "p99_us", "max_us", "mean_us"))
    if first.size:
        out.update(startup_us=float(np.median(first)), startup_max_us=float(first.max()))
    if rest.size:
        out.update(median_us=float(np.median(rest)), p90_us=float(np.percentile(rest, 90)),
                   p99_us=float(np.percentile(rest, 99)), max_us=float(rest.max()), mean_us=float(rest.mean()))
    return {**out, "samples": int(rest.size), "startup_samples": int(first.size)}


def add_ratios(rows: list) -> None:
    """``ratio_to_reference`` and ``speedup_vs_reference`` from the reference row of the same
    horizon: its median is the very same number in numerator and denominator, so the
    reference's ratio is exactly 1."""
    for r in rows:
        ref = next((q for q in rows if q["backend"] == "reference" and q["horizon"] == r["horizon"]), None)
        ok = ref is not None and bool(ref["median_us"]) and bool(r["median_us"])
        r["ratio_to_reference"] = r["median_us"] / ref["median_us"] if ok else None
        r["speedup_vs_reference"] = ref["median_us"] / r["median_us"] if ok else None


@dataclasses.dataclass
class Entry:
    backend: str
    horizon: int
    controller: object
    variant: str = ""                     # the build's variant and its name in tables (``backends.label``)
    label: str = ""
    workspace_bytes: int | None = None
    code_size: dict | None = None
    library_bytes: int | None = None
    compile_time_s: float | None = None
    largest_frame: tuple | None = None    # (bytes, function) of -fstack-usage over the library's objects
    times: list = dataclasses.field(default_factory=list)
    iterations: list = dataclasses.field(default_factory=list)
    statuses: list = dataclasses.field(default_factory=list)
    loop: str = "python"                  # "c": timed in the generated main.c, not through Python
    executable: Path | None = None        # loop "c": the compiled main.c
    realtime: dict | None = None          # loop "c": the scheduling policy it ran under

    def row(self) -> dict:
        it = np.concatenate(self.iterations) if self.iterations else np.zeros(0)
        stat = np.concatenate(self.statuses) if self.statuses else np.zeros(0, int)
        codes, counts = np.unique(stat, return_counts=True)
        return {
            "backend": self.backend, "variant": self.variant, "label": self.label or self.backend,
            "horizon": self.horizon, "loop": self.loop,
            **timing_stats(self.times),
            "iterations_median": float(np.median(it)) if it.size else None,
            "workspace_bytes": self.workspace_bytes,
            "code_size": self.code_size,
            "library_bytes": self.library_bytes,
            "compile_time_s": self.compile_time_s,
            **memory(self.workspace_bytes, self.code_size, self.compile_time_s, self.largest_frame),
            "statuses": {str(int(c)): int(n) for c, n in zip(codes, counts)},
            **({"realtime": self.realtime} if self.realtime is not None else {}),
        }


STACK_NOT_MEASURED = ("not measured on the host: the deepest stack of a solve is measured on a board by "
                      "pacgen target-test; largest_frame_bytes is the largest frame of one function")


def memory(workspace_bytes, sizes, compile_s, largest_frame) -> dict:
    """What a compiled controller needs: ``ram_bytes`` = data + bss of every object of the static
    library + sizeof the workspace (all its RAM but the stack), ``text_bytes``, ``compile_s``; the
    stack apart (``stack_bytes`` None: not measured here, ``largest_frame_bytes`` from gcc
    -fstack-usage). Every field None for the reference (nothing compiled)."""
    if workspace_bytes is None or sizes is None:
        return dict.fromkeys(("ram_bytes", "text_bytes", "compile_s", "stack_bytes", "stack",
                              "largest_frame_bytes", "largest_frame_function"))
    return {"ram_bytes": sizes["data"] + sizes["bss"] + int(workspace_bytes), "text_bytes": sizes["text"],
            "compile_s": compile_s, "stack_bytes": None, "stack": STACK_NOT_MEASURED,
            "largest_frame_bytes": largest_frame[0] if largest_frame else None,
            "largest_frame_function": largest_frame[1] if largest_frame else None}


def make_entry(problem: Problem, backend: str, build_dir: Path, cache: dict | None = None,
               options: dict | None = None, loop: str = "python", prefix: str | None = None,
               precision: str = "double") -> Entry:
    """The controller for one (backend, its variant's ``options``, horizon), built and compiled into
    ``build_dir`` once (as ``prefix``, the default prefix when None) in ``precision`` (the IPOPT
    reference is double); with ``loop = "c"`` also its example ``main.c`` (``make main``), looping
    ``problem.steps``."""
    named = {"variant": backends.variant(backend, options), "label": backends.label(backend, options)}
    key = (backend, tuple(sorted(dict(options or {}).items())), problem.horizon)
    if cache is not None and key in cache:
        return cache[key]
    if backend == "reference":
        entry = Entry(backend, problem.horizon, TimedReference(problem), **named)
    else:
        from pacgen.controllers.cffi_loader import load_controller

        built = backends.build(problem, backend, build_dir / f"N{problem.horizon}", prefix, options=options,
                               precision=precision)
        lib_a = built.directory / f"lib{built.prefix}.a"
        ctrl = load_controller(built.directory)

        frame = targets.largest_frame(built.directory)
        entry = Entry(backend, problem.horizon, ctrl, **named, workspace_bytes=int(ctrl.workspace_size),
                      code_size=code_size(lib_a), library_bytes=built.library_bytes,
                      compile_time_s=built.compile_time_s, largest_frame=frame if frame[0] > 0 else None)
        if loop == "c":
            entry.loop, entry.executable = "c", compile_main(built.directory)
    if cache is not None:
        cache[key] = entry
    return entry


# ----------------------------------------------------------------------------- the C-only loop

def compile_main(directory: Path) -> Path:
    """``make main`` in a build directory: the example closed loop of the generated controller."""
    proc = subprocess.run(["make", "-s", "-C", str(directory), "main"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SolverError(f"compiling {directory}/main.c failed:\n{proc.stderr.strip()}")
    return directory / "main"


def realtime_prefix() -> tuple[list, dict]:
    """The command prefix that runs a program under SCHED_FIFO, and what was obtained.

    ``chrt -f`` where this process may use it; otherwise no prefix and the policy SCHED_OTHER with
    the reason (the loop then competes with other processes, which shows in p99 and max).
    """
    chrt = shutil.which("chrt")
    if chrt is None:
        return [], {"policy": "SCHED_OTHER", "reason": "chrt (util-linux) not found"}
    try:
        ok = subprocess.run([chrt, "-f", str(FIFO_PRIORITY), "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        ok = False
    if not ok:
        return [], {"policy": "SCHED_OTHER", "reason": "not permitted to use SCHED_FIFO (needs CAP_SYS_NICE)"}
    return [chrt, "-f", str(FIFO_PRIORITY)], {"policy": "SCHED_FIFO", "priority": FIFO_PRIORITY}


FIFO_PRIORITY = 10
LOOPS = ("python", "c")
_MAIN_STEP = re.compile(r"^\d+ .* (-?\d+)  # .*, ([0-9.]+) us$")


def run_main(executable: Path, prefix: list, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """One run of the example loop: per-step solve times [s] and statuses, from its output lines
    (``k x.. u.. diag(Sigma).. status  # message, T us``)."""
    proc = subprocess.run([*prefix, str(executable)], capture_output=True, text=True, timeout=600)
    matches = [m for m in map(_MAIN_STEP.match, proc.stdout.splitlines()) if m]
    if proc.returncode != 0 or len(matches) != steps:
        raise SolverError(f"{executable} exited with {proc.returncode} after {len(matches)} of {steps} steps: "
                          f"{proc.stderr.strip()[-500:]}")
    return (1e-6 * np.array([float(m.group(2)) for m in matches]),
            np.array([int(m.group(1)) for m in matches]))


# ----------------------------------------------------------------------------- the benchmark

def run(problem: Problem, backends, steps: int | None = None, repeat: int = 5, horizons=None,
        cores="default", warmup: int = 1, build_dir: str | Path | None = None, log=None,
        options: dict | None = None, loop: str = "python", precision: str = "double") -> dict:
    """Build every (backend, horizon), pin, warm up, then time interleaved closed loops.

    Parameters
    ----------
    cores : "default", None or list of int
        "default" pins to one core, ``None`` leaves the affinity alone, a list pins to those CPUs.
    options : dict, optional
        Build options per backend name (``{"nlp": {...}}``), or a list of them: one variant each,
        timed side by side (``{"nlp": [{"solver": "stage"}, {"solver": "sqpmethod"}]}``; each is
        built under the prefix ``<name>_<backend>_<variant>`` and named by its ``label``).
    loop : "python" or "c"
        "c" times the C backends in their generated ``main.c`` (no Python between the steps).
    precision : {"double", "float"}
        The arithmetic of the C backends (``pacgen bench --float``); the reference stays double.

    Returns
    -------
    dict
        ``{"machine", "settings", "results"}`` with one result row per (horizon, backend variant).
    """
    backends = select_backends(backends)
    precision = check_precision(precision)
    variants = [(b, o) for b in backends for o in _variant_list((options or {}).get(b))]
    labels = [backends_registry.label(b, o) for b, o in variants]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise SpecError("--backend", f"{', '.join(twice)} would be timed twice: give each variant once")
    steps = problem.steps if steps is None else int(steps)
    if steps < 2:
        raise SpecError("--steps", "must be at least 2 (the first step of each run is the start-up, reported apart)")
    if loop not in LOOPS:
        raise SpecError("--loop", f"must be one of {', '.join(LOOPS)}, got {loop!r}")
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
            if loop == "c" and prob_n.steps != steps:  # main.c loops simulation.steps steps
                prob_n = prob_n.replace(steps=steps)
            entries = []
            for b, o in variants:
                several = sum(v[0] == b for v in variants) > 1
                prefix = f"{default_prefix(prob_n, b)}_{backends_registry.variant(b, o)}" if several else None
                log(f"preparing {backends_registry.label(b, o)} at N = {n} ...")
                entries.append(make_entry(prob_n, b, root, cache, o, loop, prefix, precision))
            groups.append((prob_n, entries))
        before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        try:
            pinned = pin(default_core() if cores == "default" else cores)
            _measure(groups, steps, repeat, warmup, log)
        finally:  # a library caller (tests) gets its affinity back
            if before is not None:
                os.sched_setaffinity(0, before)
        results = [e.row() for _prob_n, entries in groups for e in entries]
        if problem.dt is not None:   # every timed step, the start-up included, against the sampling time
            for r, e in zip(results, [e for _prob_n, entries in groups for e in entries]):
                r["deadline"] = deadline.count(np.concatenate(e.times), problem.dt)
        add_ratios(results)
    fitted = growth(results) if len(horizons) >= 2 else None
    c_timing = "inside C (P_info.solve_time_s)" + (", in the generated main.c loop" if loop == "c" else "")
    return {
        "machine": machine_info(pinned),
        "settings": {"spec": problem.name, "steps": steps, "repeat": repeat, "warmup": warmup,
                     "horizons": horizons, "backends": backends, "loop": loop, "dt_s": problem.dt,
                     "precision": precision,
                     "options": {b: dict(o) for b, o in sorted((options or {}).items())
                                 if o and not isinstance(o, list) and b in backends},
                     "variants": [{"backend": b, "variant": backends_registry.variant(b, o),
                                   "label": backends_registry.label(b, o), "options": dict(o or {})} for b, o in variants],
                     "startup": "the first solve of every run (after init/reset), apart from the percentiles",
                     "timing": {b: ("perf_counter around ReferenceController.solve" if b == "reference" else c_timing)
                                for b in backends}},
        "results": results,
        **({"growth": fitted} if fitted is not None else {}),
    }


def _measure(groups, steps, repeat, warmup, log):
    """Warm-up, then ``repeat`` rounds in which every controller runs the closed loop once; the
    order rotates by one controller per round."""
    prefix, realtime = realtime_prefix() if any(e.loop == "c" for _p, es in groups for e in es) else ([], None)
    for prob_n, entries in groups:
        noise = Noise.draw(prob_n, steps, prob_n.seed)
        log(f"timing N = {prob_n.horizon}: {len(entries)} controller(s) x {repeat} repeat(s) x {steps} steps")
        for e in entries:
            e.realtime = realtime if e.loop == "c" else None
        for _ in range(warmup):
            for e in entries:
                _one_run(prob_n, e, steps, noise, prefix)
        for rep in range(repeat):
            order = entries[rep % len(entries):] + entries[:rep % len(entries)]
            for e in order:
                times, iterations, statuses = _one_run(prob_n, e, steps, noise, prefix)
                e.times.append(times)
                e.statuses.append(statuses)
                if iterations is not None:
                    e.iterations.append(iterations)


def _one_run(prob_n, entry, steps, noise, prefix):
    """One closed loop from a fresh start: (solve times [s], iterations or None, statuses)."""
    if entry.loop == "c":
        times, statuses = run_main(entry.executable, prefix, steps)
        return times, None, statuses
    tr = simulate(prob_n, entry.controller, steps=steps, noise=noise)
    return (np.asarray(tr.solve_time_s, float), np.asarray(tr.iterations, float), np.asarray(tr.status, int))


# ----------------------------------------------------------------------------- reporting

def _fmt_us(v) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:,.0f}" if v >= 100 else f"{v:.1f}"


def table(report: dict) -> str:
    """The result rows as a fixed-width text table, with the machine and the scenario."""
    m = report["machine"]
    pinned = m.get("pinned_cores")
    st = report["settings"]
    lines = [f"machine: {m['cpu_model']}, {m['cores']} cores; pinned to {pinned if pinned else 'no core'}; "
             f"{m['date_utc']}",
             f"scenario: {st['spec']}, {st['steps']} steps x {st['repeat']} repeats (interleaved, after "
             f"{st['warmup']} warm-up); C backends in {st.get('precision', 'double')}, timed in the "
             f"{'generated main.c' if st.get('loop') == 'c' else 'Python'} loop",
             "",
             f"{'controller':16s} {'N':>4s} {'start-up us':>11s} {'median us':>10s} {'p90 us':>9s} {'p99 us':>9s} "
             f"{'max us':>9s} {'samples':>7s} {'iters':>5s} {'x ref':>8s} {'workspace B':>11s} {'RAM B':>10s} "
             f"{'text B':>10s} {'compile s':>9s}"]
    for r in report["results"]:
        ratio = r["ratio_to_reference"]
        iters = r["iterations_median"]
        lines.append(f"{r.get('label', r['backend']):16s} {r['horizon']:4d} {_fmt_us(r['startup_us']):>11s} "
                     f"{_fmt_us(r['median_us']):>10s} {_fmt_us(r['p90_us']):>9s} "
                     f"{_fmt_us(r['p99_us']):>9s} {_fmt_us(r['max_us']):>9s} {r['samples']:7d} "
                     f"{('%.0f' % iters) if iters is not None else '-':>5s} "
                     f"{('%.4f' % ratio) if ratio is not None else '-':>8s} "
                     f"{_fmt_int(r['workspace_bytes']):>11s} {_fmt_int(r.get('ram_bytes')):>10s} "
                     f"{_fmt_int(r.get('text_bytes')):>10s} "
                     f"{('%.1f' % r['compile_s']) if r.get('compile_s') is not None else '-':>9s}")
    for r in report["results"]:
        if set(r.get("statuses") or {}) - {"0"}:   # a timed step that did not solve to the tolerance
            lines.append(f"{r.get('label', r['backend'])} N = {r['horizon']}: statuses "
                         f"{status.counts_text(r['statuses'])}")
    for r in report["results"]:
        if r.get("deadline"):
            lines.append(f"{r['backend']} N = {r['horizon']}: " + deadline_line(r))
    rt = next((r["realtime"] for r in report["results"] if r.get("realtime")), None)
    if rt:
        lines.append(f"C loop scheduling: {rt['policy']}" + (f" ({rt['reason']})" if rt.get("reason") else
                                                              f" priority {rt.get('priority')}"))
    lines.append("start-up: first solve after init (median over the runs); median..max, samples: the other steps; "
                 "x ref: median / reference median of the same run; RAM B: data + bss of lib<prefix>.a + "
                 "sizeof the workspace (the stack apart: not measured here); text B: text of lib<prefix>.a")
    if report.get("growth"):
        lines.append("growth in N (least-squares exponent p of c N^p over the horizons):")
        for b, g in report["growth"].items():
            lines.append(f"  {b:16s} " + ", ".join(f"{k} {_fmt_exp(v)}" for k, v in g.items()))
    return "\n".join(lines)


def deadline_line(row: dict) -> str:
    """The deadline sentence of a result row, its counts tied to the table's: the deadline counts
    every timed solve, the start-ups with them (a controller must meet dt from its first step),
    while the table's samples and max are the steady state's."""
    d = row["deadline"]
    text = deadline.line(d, f"timed solves ({row['samples']:,} steady-state + {row['startup_samples']:,} start-up)")
    if d["worst_s"] is not None and row.get("max_us") is not None and 1e6 * d["worst_s"] > row["max_us"]:
        text += f" (a start-up; steady-state max {_fmt_us(row['max_us'])} us)"
    return text


def _fmt_int(v) -> str:
    return "-" if v is None else f"{int(v):,}"


def _fmt_exp(v) -> str:
    return "-" if v is None else f"N^{v:.2f}"


def plot(report: dict, path: str) -> None:
    """Median (markers) and p90-p99 (bars) solve time against N, log-log, one line per backend."""
    import matplotlib.pyplot as plt

    from pacgen.analysis import plots  # noqa: F401  (headless backend)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for b in dict.fromkeys(r.get("label", r["backend"]) for r in report["results"]):
        rows = sorted((r for r in report["results"] if r.get("label", r["backend"]) == b), key=lambda r: r["horizon"])
        N = np.array([r["horizon"] for r in rows], float)
        med = np.array([r["median_us"] for r in rows])
        p90 = np.array([r["p90_us"] for r in rows])
        p99 = np.array([r["p99_us"] for r in rows])
        line, = ax.loglog(N, med, "o-", label=f"{b} (median)")
        ax.vlines(N, p90, p99, color=line.get_color(), alpha=0.6)
        slope = growth_exponent(N, med)
        if slope is not None:
            line.set_label(f"{b} (median, slope {slope:.2f})")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    horizons = sorted({r["horizon"] for r in report["results"]})
    if len(horizons) == 1:  # one N: an invisible pair of points gives the axis a range around it
        y = next(r["median_us"] for r in report["results"])
        ax.plot([horizons[0] / 1.5, horizons[0] * 1.5], [y, y], linestyle="none")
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
