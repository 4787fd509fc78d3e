"""Design sweeps: a grid of specs, each designed, built once, checked by Monte Carlo and/or timed.

A grid is given by dotted keys into the spec's TOML tables (``cost.S``, ``horizon``,
``chance_constraints.0.epsilon``, ``options.tightening``) with a list of values each; every
combination is one spec. The keys are checked against the spec schema (``pacgen.problem.spec.SCHEMA``)
and every combination is validated (``spec.from_dict``) before anything is designed or run, so a
bad key or value is reported, naming itself, at once.
"""

from __future__ import annotations

import copy
import itertools
import json
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis import montecarlo
from pacgen.backends.result import default_prefix
from pacgen.errors import PacgenError, SpecError
from pacgen.problem import spec

METRICS = ("montecarlo", "bench", "both")
BENCH_BACKENDS = backends.NAMES   # timed by the bench metric


# ----------------------------------------------------------------------------- the grid

def split_values(text: str) -> list:
    """``V1,V2,...`` split at the commas outside brackets (a value may be a list such as [[1,0],[0,1]])."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_value(text: str, option: str):
    """One value: TOML's literals (integers, floats, booleans, arrays), else the text as a string."""
    if not text:
        raise SpecError(option, "an empty value")
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if text[0] in "[{\"'":
            raise SpecError(option, f"{text!r} is not a valid value (numbers, true/false, [arrays] or a word)") \
                from None
        return text


def parse_set(item: str) -> tuple:
    """``KEY=V1,V2,...`` -> (key, [values])."""
    key, sep, values = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SpecError("--set", f"{item!r}: write KEY=V1,V2,... (e.g. cost.S=1,5,20)")
    option = f"--set {key}"
    parsed = [parse_value(v, option) for v in split_values(values)]
    return key, parsed


def _path(key: str, data: dict) -> list:
    """The dotted key as a path into the spec dict, checked against the schema."""
    option = f"--set {key}"
    parts = key.split(".")
    if parts[0] not in spec.SCHEMA[""]:
        raise SpecError(option, f"unknown spec key {parts[0]!r} (allowed: {', '.join(sorted(spec.SCHEMA['']))})")
    if parts[0] == "name":
        raise SpecError(option, "the name is set per grid point")
    if parts[0] == "chance_constraints":
        n = len(data.get("chance_constraints", []))
        if len(parts) != 3 or not parts[1].isdigit() or int(parts[1]) >= n:
            raise SpecError(option, f"write chance_constraints.I.FIELD with I in 0..{n - 1}")
        if parts[2] not in spec.SCHEMA["chance_constraints"]:
            raise SpecError(option, f"unknown key {parts[2]!r} (allowed: "
                            f"{', '.join(sorted(spec.SCHEMA['chance_constraints']))})")
        return [parts[0], int(parts[1]), parts[2]]
    if parts[0] in spec.SCHEMA:
        if len(parts) != 2 or parts[1] not in spec.SCHEMA[parts[0]]:
            raise SpecError(option, f"write {parts[0]}.KEY with KEY one of {', '.join(sorted(spec.SCHEMA[parts[0]]))}")
        return parts
    if parts[0] == "parameters":
        if len(parts) != 2:
            raise SpecError(option, "write parameters.NAME")
        return parts
    if len(parts) != 1:
        raise SpecError(option, f"{parts[0]!r} is a value, not a table")
    return parts


def _assign(data: dict, path: list, value) -> None:
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {}) if isinstance(part, str) else node[part]
    node[path[-1]] = value


def spec_data(source: str) -> dict:
    """The TOML dict of a built-in example name or a spec file (as ``spec.load`` reads it)."""
    text, origin = spec._read_source(str(source))
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(origin, f"not valid TOML: {exc}") from None


def grid_points(data: dict, sets: list) -> tuple:
    """The grid ({key: values}) and one (point, Problem) per combination, all validated.

    Raises
    ------
    SpecError
        Naming ``--set KEY`` for an unknown key, a repeated key, or a value the spec rejects (with
        the spec's own reason).
    """
    if not sets:
        raise SpecError("--set", "give at least one KEY=V1,V2,...")
    grid, paths = {}, {}
    for item in sets:
        key, values = parse_set(item)
        if key in grid:
            raise SpecError(f"--set {key}", "given twice")
        paths[key] = _path(key, data)
        grid[key] = values
    points = []
    for i, combo in enumerate(itertools.product(*grid.values())):
        point = dict(zip(grid, combo))
        d = copy.deepcopy(data)
        for key, value in point.items():
            _assign(d, paths[key], value)
        d["name"] = f"{data.get('name', 'sweep')}_g{i}"
        try:
            points.append((point, spec.from_dict(d)))
        except SpecError as exc:
            shown = ", ".join(f"{k}={json.dumps(v)}" for k, v in point.items())
            raise SpecError(f"--set ({shown})", f"{exc.field}: {exc.reason}") from None
    return grid, points


# ----------------------------------------------------------------------------- one point

def _worst(summary) -> dict:
    """The cell (step >= 1, constraint) with the highest violation rate, with its exact interval."""
    rate = summary.rate[1:]
    k, i = np.unravel_index(int(np.argmax(rate)), rate.shape)
    k += 1
    return {"worst_rate": float(summary.rate[k, i]),
            "worst_interval": [float(summary.lower[k, i]), float(summary.upper[k, i])],
            "worst_step": int(k), "worst_constraint": int(i), "epsilon": float(summary.epsilon[i])}


def run_point(problem, metric: str, backend: str, runs: int, steps: int | None, seed: int | None,
              scheduler: str | None, jobs: int | None, repeat: int, root: Path, progress: bool,
              options: dict | None = None) -> dict:
    """One grid point: the builds (once each, backend ``b`` with ``options[b]``), the Monte Carlo
    campaign and/or the timing."""
    options = options or {}
    from pacgen.analysis import bench

    row = {"workspace_bytes": {}}
    built = {}
    if metric in ("bench", "both"):
        report = bench.run(problem, list(BENCH_BACKENDS), steps=steps, repeat=repeat, cores=None,
                           build_dir=root, log=None, options=options)
        for r in report["results"]:
            row[f"{r['backend']}_median_us"] = r["median_us"]
            row["workspace_bytes"][r["backend"]] = r["workspace_bytes"]
            built[r["backend"]] = root / f"N{problem.horizon}" / default_prefix(problem, r["backend"])
    if metric in ("montecarlo", "both"):
        directory = built.get(backend)
        if directory is None and backend != "reference":
            b = backends.build(problem, backend, root / f"N{problem.horizon}", options=options.get(backend))
            directory = b.directory
            row["workspace_bytes"][backend] = b.workspace_bytes
        s = montecarlo.run(problem, backend, runs=runs, steps=steps, jobs=jobs, seed=seed, directory=directory,
                           scheduler=scheduler, keep=0, progress=progress, options=options.get(backend))
        row.update(_worst(s), consistent=bool(s.consistent), fallback_runs=int(s.fallback_runs),
                   mean_cost=float(s.mean_cost), runs=s.runs, wall_s=s.wall_s)
    return row


def run(source: str, sets: list, runs: int = 1000, metric: str = "montecarlo", backend: str = "rti",
        steps: int | None = None, seed: int | None = None, scheduler: str | None = None, jobs: int | None = None,
        repeat: int = 3, log: Callable | None = None, progress: bool = False, options: dict | None = None) -> dict:
    """Every grid point of ``sets`` on ``source``: ``{"grid": {KEY: [values]}, "results": [row, ...]}``.

    Parameters
    ----------
    source : str
        A spec file or built-in example name.
    sets : list of str
        ``KEY=V1,V2,...`` items (dotted keys into the spec's tables).
    runs, steps, seed, scheduler, jobs
        The Monte Carlo campaign of every point (``pacgen.analysis.montecarlo.run``).
    metric : {"montecarlo", "bench", "both"}
    backend : str
        The controller of the Monte Carlo campaign; ``bench`` times every backend of the registry.
    repeat : int
        Timed closed loops per backend (``bench``).
    log, progress
        A per-point message callback, and whether each campaign draws its progress bar.
    options : dict, optional
        Backend name -> its build options (``backends.build``) at every point; the report names
        each controller by its label (``labels``).

    Returns
    -------
    dict
        One row per point: the point, then worst violation rate with its interval, ``consistent``,
        fallback runs, mean cost (montecarlo), each backend's median solve time (bench), workspace bytes,
        or ``error`` when the point could not be designed, built or run.
    """
    from pacgen.analysis import engines

    log = log or (lambda msg: None)
    if metric not in METRICS:
        raise SpecError("--metric", f"{metric!r} is not one of {', '.join(METRICS)}")
    if runs < 1:
        raise SpecError("--runs", "must be a positive integer")
    if steps is not None and steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    if repeat < 1:
        raise SpecError("--repeat", "must be a positive integer")
    backends.select(backend, with_reference=True)
    engines.check_scheduler(scheduler)
    grid, points = grid_points(spec_data(source), sets)
    results = []
    with tempfile.TemporaryDirectory(prefix="pacgen-sweep-") as tmp:
        for i, (point, problem) in enumerate(points):
            log(f"sweep: point {i + 1}/{len(points)}: " + ", ".join(f"{k}={v}" for k, v in point.items()))
            try:
                row = run_point(problem, metric, backend, runs, steps, seed, scheduler, jobs, repeat,
                                Path(tmp) / f"g{i}", progress, options)
            except PacgenError as exc:
                row = {"error": str(exc)}
            results.append({"point": point, **row})
    labels = {b: backends.label(b, (options or {}).get(b)) for b in (backend, *BENCH_BACKENDS)}
    return {"grid": grid, "metric": metric, "backend": backend, "variant": backends.variant(backend, (options or {}).get(backend)),
            "label": labels[backend], "labels": labels, "options": {b: dict(o) for b, o in (options or {}).items() if o},
            "runs": runs, "results": results}


# ----------------------------------------------------------------------------- reporting

def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    return "-" if v is None else format(v, fmt)


def table(report: dict) -> str:
    """One line per grid point."""
    keys = list(report["grid"])
    mc = f" of {report['label']}" if report.get("label") else ""
    head = keys + [f"worst rate{mc} [95% CI]", "consistent", "fallback runs", "mean cost"] \
        + [f"{report.get('labels', {}).get(b, b)} us" for b in BENCH_BACKENDS] + ["workspace B"]
    lines = []
    for r in report["results"]:
        cells = [json.dumps(r["point"][k]) for k in keys]
        if "error" in r:
            lines.append(cells + [f"error: {r['error']}"])
            continue
        worst = "-" if "worst_rate" not in r else \
            f"{r['worst_rate']:.4f} [{r['worst_interval'][0]:.4f}, {r['worst_interval'][1]:.4f}]"
        cells += [worst, "-" if "consistent" not in r else ("yes" if r["consistent"] else "NO"),
                  _cell(r, "fallback_runs", "d"), _cell(r, "mean_cost", ".4g"),
                  *(_cell(r, f"{b}_median_us", ".1f") for b in BENCH_BACKENDS),
                  " ".join(f"{b}:{n}" for b, n in r["workspace_bytes"].items()) or "-"]
        lines.append(cells)
    widths = [max(len(h), *(len(line[j]) for line in lines if j < len(line))) for j, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths))]
    out += ["  ".join(c.ljust(w) for c, w in zip(line, widths)) for line in lines]
    return "\n".join(out)


def plot(report: dict, path: str) -> None:
    """Worst violation rate with its interval against eps, and the median solve times, per grid point."""
    from pacgen.analysis.plots import plt

    rows = [r for r in report["results"] if "error" not in r]
    labels = [", ".join(f"{k}={v}" for k, v in r["point"].items()) for r in rows]
    x = np.arange(len(rows))
    has_mc, has_bench = any("worst_rate" in r for r in rows), any(f"{b}_median_us" in r for r in rows for b in BENCH_BACKENDS)
    n = has_mc + has_bench
    fig, axes = plt.subplots(max(1, n), 1, figsize=(max(6, 1.2 * len(rows)), 3.2 * max(1, n)), squeeze=False)
    ax_iter = iter(axes[:, 0])
    if has_mc:
        ax = next(ax_iter)
        rate = np.array([r["worst_rate"] for r in rows])
        lo = np.array([r["worst_interval"][0] for r in rows])
        hi = np.array([r["worst_interval"][1] for r in rows])
        ax.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="o", capsize=4, label="worst rate, 95% CI")
        ax.plot(x, [r["epsilon"] for r in rows], "r_", markersize=20, label="epsilon")
        ax.set_ylabel("violation rate")
        ax.legend(fontsize=8)
    if has_bench:
        ax = next(ax_iter)
        for b in BENCH_BACKENDS:
            ax.plot(x, [r.get(f"{b}_median_us", np.nan) for r in rows], "o-",
                    label=f"{report.get('labels', {}).get(b, b)} median")
        ax.set_yscale("log")
        ax.set_ylabel("solve time [us]")
        ax.legend(fontsize=8)
    for ax in axes[:, 0]:
        ax.set_xticks(x, labels, rotation=20, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
