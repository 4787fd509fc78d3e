"""``pacgen report``: one self-contained HTML page with the evidence for one problem.

The page puts together what the other commands print: the problem in words and tables, the
stabilizing design and its certificate, the terminal set and the Fig. 2 feasibility region, the
closed loop in the style of Figs. 1-4, the validation of every C backend against IPOPT, the
timing table with its horizon scaling, the Monte Carlo check of the chance constraints (4) and
the versions and machine. Every section states the command that reruns it. The figures are PNGs
inlined as data URIs, so the page is a single file that can be mailed or archived.
"""

from __future__ import annotations

import dataclasses
import datetime
import io
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis import deadline, html
from pacgen.backends.result import default_prefix
from pacgen.controllers import status as st
from pacgen.errors import DesignError, SpecError
from pacgen.problem.spec import Problem
from pacgen.version import __version__

RUNS, QUICK_RUNS = 1000, 200   # Monte Carlo runs of a report, and of a --quick one


@dataclasses.dataclass(frozen=True)
class Check:
    """One verdict of the page: section ``anchor`` checked ``what``; ``passed`` None for a section
    that shows evidence without a pass/fail rule."""

    anchor: str
    section: str
    what: str
    passed: bool | None
    detail: str = ""


def option_flags(options: dict | None) -> str:
    """The build-option flags of every backend's ``options`` once each (``--budget`` is shared)."""
    pairs = []
    for name, opts in (options or {}).items():
        words = backends.get(name).flags(opts).split()
        pairs += [p for p in zip(words[::2], words[1::2]) if p not in pairs]
    return "".join(f" {flag} {value}" for flag, value in pairs)


def summary_html(checks: list) -> str:
    """The verdict of every section, first on the page: how many checks failed and which."""
    ruled = [c for c in checks if c.passed is not None]
    failed = [c for c in ruled if not c.passed]
    head = (f"<p>Summary: {html.verdict(not failed, f'all {len(ruled)} checks pass', f'{len(failed)} of {len(ruled)} checks FAIL')}"
            + ("." if not failed else ": " + html.esc(", ".join(f"{c.section} ({c.what})" for c in failed)) + ".")
            + " The command exits with 1 when a check fails.</p>")
    rows = [[html.Raw(f'<a href="#{html.esc(c.anchor)}">{html.esc(c.section)}</a>'), c.what,
             html.verdict(c.passed) if c.passed is not None else "evidence, no pass/fail rule", c.detail]
            for c in checks]
    return ('<section id="summary"><h2>Summary of the verdicts</h2>' + head
            + html.table(["section", "check", "verdict", "detail"], rows) + "</section>")


@dataclasses.dataclass(frozen=True)
class Settings:
    """How much work each section does (``quick`` or full)."""

    runs: int              # Monte Carlo runs
    bench_steps: int
    bench_repeat: int
    horizons: tuple        # horizon sweep of the bench section
    validate_steps: int
    region_grid: int       # points per axis of the Fig. 2 region
    trajectories: int      # closed loops (noise seeds) in the Figs. 1-4 panels
    jobs: int | None = None   # Monte Carlo worker processes (None: every core, as pacgen montecarlo)

    @staticmethod
    def make(problem: Problem, quick: bool, runs: int | None, jobs: int | None = None) -> "Settings":
        n = problem.horizon
        if runs is not None and runs < 1:
            raise SpecError("--runs", f"must be a positive integer, got {runs}")
        if jobs is not None and jobs < 1:
            raise SpecError("--jobs", f"must be a positive integer, got {jobs}")
        if quick:
            return Settings(runs or QUICK_RUNS, 20, 2, (n,), 10, 9, 2, jobs)   # one horizon: the builds dominate
        return Settings(runs or RUNS, 40, 5, tuple(sorted({max(2, n // 2), n, 2 * n})), 40, 17, 3, jobs)


def writable_dir(out: str | Path) -> Path:
    """``out`` created if needed and checked writable, before any work starts.

    Raises
    ------
    SpecError
        Naming ``--out`` when the folder cannot be created or written.
    """
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".pacgen-write-test-"):
            pass
    except OSError as exc:
        raise SpecError("--out", f"cannot write to {path}: {exc.strerror or exc}") from None
    return path


def _png(draw, *args, **kwargs) -> bytes:
    """The PNG bytes of a plotting function that writes to a path or file object."""
    buf = io.BytesIO()
    draw(*args, buf, **kwargs)
    return buf.getvalue()


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    v = float(v)
    if not np.isfinite(v):
        return str(v)
    return f"{v:,.1f}" if abs(v) >= 100 else f"{v:.{digits}g}"


def _entries(rows) -> str:
    """A matrix of numbers and expressions as the spec writes it, rows separated by ';'."""
    cell = lambda v: f"{v:.4g}" if isinstance(v, (int, float)) else str(v)  # noqa: E731
    return "[" + "; ".join("  ".join(cell(v) for v in row) for row in rows) + "]"


def _cores(cores) -> str:
    """'core 1' or 'cores 0 and 1' (no Python list)."""
    cores = list(cores or [])
    if not cores:
        return "no core"
    names = [str(c) for c in cores]
    return ("core " if len(names) == 1 else "cores ") + (names[0] if len(names) == 1 else
                                                          ", ".join(names[:-1]) + " and " + names[-1])


def _box(lo, hi, names, units) -> str:
    """A box (2) per variable, by name: "-1 <= p_x <= 1 [m]; u[1] unbounded"."""
    out = []
    for a, b, name, unit in zip(lo, hi, names, units):
        unit = f" [{unit}]" if unit else ""
        if np.isinf(a) and np.isinf(b):
            out.append(f"{name} unbounded")
        else:
            out.append(("" if np.isinf(a) else f"{a:.4g} <= ") + name + ("" if np.isinf(b) else f" <= {b:.4g}")
                       + unit)
    return "; ".join(out)


def _matrix(a) -> str:
    a = np.atleast_2d(np.asarray(a, float))
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in a) + "]"


# ----------------------------------------------------------------------------- sections

def problem_section(problem: Problem, spec_arg: str) -> str:
    """The problem in words and tables: dimensions, sensing model, constraints, eps."""
    p = problem
    d = p.to_dict()
    words = (f"<p><b>{html.esc(p.name)}</b>: a linear system x+ = A x + B u (11) with {p.nx} states and {p.nu} "
             f"inputs acts in an environment xe+ = A^e xe + B^e psi (19a) of {p.ne} states. It sees the "
             f"environment only through {p.nye} measurements y = C^e xe + D^e zeta (19b) whose noise depends on "
             f"the state and input. An estimator ({html.esc(p.gain)}, (20)) tracks the belief (mu, Sigma) of xe. "
             f"The MPC (8) with horizon N = {p.horizon} keeps each chance constraint (4) h_s x + h_e xe <= h_b "
             f"with probability at least 1 - eps, tightened by (9) ({html.esc(p.options['tightening'])} "
             f"tightening). It steers x to the reference r^x = {html.esc(_matrix(p.r_x))}.</p>")
    driven = bool(np.any(p.Be))       # B^e = 0: psi does not enter (19a), whatever npsi and Sigma^psi say
    dims = html.table(["quantity", "symbol", "value"], [
        ["states", "nx", p.nx], ["inputs", "nu", p.nu], ["environment states", "ne", p.ne],
        ["environment measurements", "nye", p.nye], ["measurement noise", "nzeta", p.nzeta],
        ["process noise of the environment", "npsi", p.npsi if driven else "none (B^e = 0)"],
        ["chance constraints", "nc", p.nc],
        ["horizon", "N", p.horizon], ["closed-loop steps", "steps", p.steps],
        ["sampling time [s]", "dt", "not given" if p.dt is None else f"{p.dt:g}"]], numeric={2})
    coordinates = html.table(["coordinate", "name", "unit"], [
        [f"{stem}[{i}]", getattr(p, f"{kind}_names")[i], getattr(p, f"{kind}_units")[i] or "-"]
        for kind, stem, n in (("state", "x", p.nx), ("input", "u", p.nu), ("env", "xe", p.ne)) for i in range(n)])
    sensing = html.table(["matrix", "entries (expressions of x, u, xe and the parameters)"], [
        ["C^e", _entries(d["C"])], ["D^e", _entries(d["D"])], ["A^e", _matrix(p.Ae)], ["B^e", _matrix(p.Be)],
        ["Sigma^zeta", _matrix(p.Sigma_zeta)], ["Sigma^psi", _matrix(p.Sigma_psi) if driven else "process noise: none (B^e = 0)"]])
    params = ", ".join(f"{k} = {v:g}" for k, v in p.parameters.items()) if p.parameters else "none"
    rows = [[f"chance constraint {i} (4)", f"{_matrix(p.h_s[i])} x + {_matrix(p.h_e[i])} xe <= {p.h_b[i]:g}",
             f"{p.epsilon[i]:g}"] for i in range(p.nc)]
    rows += [["state box (2)", _box(p.x_min, p.x_max, p.state_names, p.state_units), "hard"],
             ["input box (2)", _box(p.u_min, p.u_max, p.input_names, p.input_units), "hard"]]
    if p.Hx.size:
        rows.append(["state polytope (12)", f"Hx x <= Kx, {p.Hx.shape[0]} rows", "hard"])
    if p.Hu.size:
        rows.append(["input polytope (12)", f"Hu u <= Ku, {p.Hu.shape[0]} rows", "hard"])
    cons = html.table(["constraint", "rows", "eps"], rows)
    start = html.table(["initial state x0", "prior mean mu0", "prior covariance Sigma0"],
                       [[_matrix(p.x0), _matrix(p.mu0), _matrix(p.Sigma0)]])
    return (words + "<h3>Dimensions</h3>" + dims + "<h3>Coordinates</h3>" + coordinates
            + "<h3>Sensing model (19)</h3>" + sensing
            + f"<p>Parameters: {html.esc(params)}.</p><h3>Constraints</h3>" + cons + start
            + html.command(f"pacgen simulate {spec_arg}"))


def design_section(problem: Problem, spec_arg: str) -> tuple[str, object, Check]:
    """The certificate of Sections III-IV, each condition with its margin; returns (html, design,
    the certificate's check)."""
    from pacgen import design

    d, conds, notes = design.certificate(problem)
    o = d.o_inf
    rows = [[c.name, f"{c.margin:+.4e}", "PASS" if c.passed else "FAIL", c.check, c.detail, c.remedy]
            for c in conds]
    ok = all(c.passed for c in conds)
    body = (f"<p>Result: {html.verdict(ok, 'every condition passes', 'a condition fails')} "
            f"({sum(c.passed for c in conds)} of {len(conds)}; margin >= 0 passes).</p>"
            + html.table(["condition", "margin", "verdict", "check", "detail", "remedy (computed)"], rows,
                         numeric={1})
            + html.table(["ingredient", "value"], [
                ["terminal controller (13): K_f", _matrix(d.K_f)], ["F_f", _matrix(d.F_f)],
                ["O_inf(eta) (14)", f"{o.n_rows} rows, determination index {o.index}, {o.lps} LPs"],
                ["theta_Lambda, rho", f"{d.theta_Lambda:.6g}, {d.rho:.6g}"],
                ["W_c (23b)", f"{d.W_c:.6g} ({d.sources['W']})"], ["M_c (23a)", _matrix(d.M_c)],
                ["P_c (23c)", f"{_matrix(d.P_c)} ({d.sources['P']})"]])
            + "".join(f"<p>Note: {html.esc(n)}</p>" for n in notes)
            + reference_risk_html(problem)
            + html.command(f"pacgen design {spec_arg}"))
    failed = [c.name for c in conds if not c.passed]
    return body, d, Check("design", "Stabilizing design", "every condition of the certificate", ok,
                          f"{len(conds) - len(failed)} of {len(conds)} conditions pass"
                          + (f", failing: {', '.join(failed)}" if failed else ""))


def reference_risk_html(problem: Problem) -> str:
    """Per chance constraint, the probability that the reference violates it under the prior, with
    the design command's warning where it exceeds eps."""
    from pacgen.design import reference_risk, reference_risk_lines

    risk = reference_risk(problem)
    rows = [[r["constraint"], f"{r['probability']:.4f}", f"{r['epsilon']:g}",
             html.verdict(not r["exceeds_epsilon"], "below eps", "ABOVE EPS")] for r in risk]
    warnings = [line for line in reference_risk_lines(risk) if line.startswith("WARNING")]
    return ("<p>The probability that the reference r^x itself violates each chance constraint under the prior "
            "belief N(mu0, Sigma0), from (9) at r^x:</p>"
            + html.table(["chance constraint", "P[violation at r^x]", "eps", "against eps"], rows, numeric={1})
            + "".join(f"<p><b>{html.esc(w)}</b></p>" for w in warnings))


def terminal_slices(problem: Problem, d, axes=(0, 1)) -> list:
    """(label, vertices or None) of O_inf(eta) at the reference for eta = gamma(M) at the initial
    belief and at the reference's steady-state covariance Sigma^r (22), on the states ``axes``
    (the other states at the reference)."""
    from pacgen.design import sets
    from pacgen.model import Model

    p = problem
    m = Model(p)
    r = np.concatenate([p.r_x, p.r_u])
    out = []
    for label, Sigma in (("eta = gamma(mu0, Sigma0)", p.Sigma0),
                         ("eta = gamma(mu0, Sigma^r)", m.sigma_ref(p.r_x, p.r_u, p.mu0))):
        H, h = d.o_inf.slice(m.gamma_np(p.mu0, Sigma), r)
        others = [i for i in range(p.nx) if i not in axes]
        h = h - H[:, others] @ p.r_x[others]          # the other states at the reference
        H = H[:, list(axes)]
        try:
            out.append((label, sets.vertices(H, h)))
        except (DesignError, ValueError, RuntimeError):
            out.append((label, None))
    return out


def closed_loop_section(problem: Problem, spec_arg: str, d, s: Settings, log) -> str:
    """Figs. 1-4 style panels of the reference closed loop, and the terminal set over Fig. 2."""
    from pacgen.analysis import plots
    from pacgen.analysis.simulate import simulate
    from pacgen.controllers.reference import ReferenceController

    p = problem
    ctrl = ReferenceController(p)
    trajs = [simulate(p, ctrl, seed=p.seed + j) for j in range(s.trajectories)]
    region, axes = None, (0, 1)
    if p.nx >= 2:
        from pacgen.analysis.feasibility import region_grid

        log(f"  Fig. 2 region on a {s.region_grid} x {s.region_grid} grid ...")
        region = (*region_grid(p, ctrl, n=s.region_grid, axes=axes), axes)
    others = ", ".join(f"x{i + 1} = {p.x0[i]:g}" for i in range(2, p.nx))
    where = ("the states x1, x2" if p.nx == 2 else f"the slice x1, x2 with {others} as in x0") if region else ""
    labels = [f"seed {p.seed + j}" for j in range(len(trajs))]
    rows = [[p.seed + j, t.violations, f"{t.stage_cost.sum():.4f}", int(np.sum(t.status < 0)),
             _matrix(np.round(t.x[-1], 4))] for j, t in enumerate(trajs)]
    body = (html.table(["noise seed", "true violations (all steps)", "closed-loop cost", "fallback steps",
                        "x at the last step"], rows, numeric={1, 2, 3})
            + html.figure(_png(plots.closed_loop, p, trajs, region=region, labels=labels,
                               region_reason=None if region else "nx = 1: there is no 2-D slice"),
                          f"Closed loop with the IPOPT reference from x0 = {_matrix(p.x0)}, {s.trajectories} noise "
                          "seeds (Figs. 1-3 style). The state panels show the tightened bound -gamma (dark red) "
                          "and the true environment (dashed red). The perception input is dashed on the right "
                          "axis of the input panel."
                          + (f" The last panel shows the initial recursive-feasibility region on {where}." if region
                             else " There is no region panel: with one state there is no 2-D slice."),
                          "closed-loop panels"))
    if region is not None:
        body += html.figure(_png(plots.terminal_set, p, terminal_slices(p, d, axes), region=region, axes=axes),
                            "Slices of the terminal set O_inf(eta) (14) at the reference"
                            + ("" if p.nx == 2 else " (the other states at the reference)")
                            + f", over the region of initial states where (8) is feasible for the prior belief "
                            f"(Fig. 2) on {where}.", "terminal set")
    return body + html.command(f"pacgen simulate {spec_arg} --plot closed_loop.png")


def bench_section(bench_report: dict, spec_arg: str, s: Settings, flags: str = "") -> str:
    """The timing table (start-up apart) and the horizon scaling plot."""
    from pacgen.analysis import bench

    rows = []
    dt = bench_report["settings"].get("dt_s")
    for r in bench_report["results"]:
        cs = r.get("code_size")
        rows.append([r.get("label", r["backend"]), r["horizon"], _fmt(r["startup_us"]), _fmt(r["median_us"]), _fmt(r["p90_us"]),
                     _fmt(r["p99_us"]), _fmt(r["max_us"]), r["samples"],
                     _fmt(r["ratio_to_reference"]), _fmt(r["workspace_bytes"]), _fmt(cs["total"] if cs else None)]
                    + ([f"{r['deadline']['misses']} of {r['deadline']['solves']}"] if dt is not None else []))
    m = bench_report["machine"]
    horizons = " ".join(str(n) for n in s.horizons)
    if len(s.horizons) > 1:
        scaling = html.figure(_png(bench.plot, bench_report), "Median solve time (markers) and p90-p99 (bars) "
                              "against the horizon N.", "horizon scaling")
    else:   # one point is no scaling curve
        scaling = (f"<p>No horizon-scaling plot: one horizon (N = {s.horizons[0]}) was timed; the full report "
                   "sweeps N/2, N and 2N.</p>")
    return (f"<p>Solve time per step on {html.esc(m['cpu_model'])} (pinned to {html.esc(_cores(m['pinned_cores']))}), "
            f"{s.bench_steps} steps x {s.bench_repeat} interleaved runs, {html.esc(m['date_utc'])}. Start-up: the first "
            "solve after init; median to max: the other steps. C backends timed inside C, the reference around "
            "its Python call."
            + ("" if dt is None else f" Deadline misses: timed steps (the start-up included) slower than the "
               f"sampling time dt = {dt:g} s, on this host.") + "</p>"
            + html.table(["controller", "N", "start-up [us]", "median [us]", "p90 [us]", "p99 [us]", "max [us]",
                          "samples", "median / reference", "workspace [B]", "code [B]"]
                         + (["deadline misses"] if dt is not None else []), rows,
                         numeric=set(range(1, 11)))
            + scaling
            + html.command(f"pacgen bench {spec_arg} --backend all --steps {s.bench_steps} --repeat {s.bench_repeat} "
                           f"--horizon {horizons}{flags} --plot scaling.png"))


def validation_section(problem: Problem, spec_arg: str, directories: dict, s: Settings,
                       flags: str = "") -> tuple[str, list]:
    """Every C backend against IPOPT on the same states and noise; returns (html, one check per backend)."""
    from pacgen.analysis.validate import reference_runs, validate_backend
    from pacgen.controllers.cffi_loader import load_controller

    runs = reference_runs(problem, s.validate_steps, 1)
    rows, checks = [], []
    for directory in directories.values():
        ctrl = load_controller(directory)
        rep = validate_backend(problem, ctrl, runs)
        checks.append(Check("validation", "Validation", f"{ctrl.label} against IPOPT", bool(rep.passed),
                            rep.verdict_text.split(": ", 1)[-1]))
        rows.append([ctrl.label, html.verdict(rep.passed), rep.verdict_text.split(": ", 1)[-1],
                     f"{rep.max_abs_du:.3g}", f"{rep.max_abs_dx_closed_loop:.3g}",
                     f"{100 * max(rep.cost_increase, default=0.0):+.3f} %", st.counts_text(rep.statuses)])
    return (f"<p>{s.validate_steps} closed-loop steps: the reference's states and noise replayed through each C "
            "controller, and each C controller's own closed loop on the same noise.</p>"
            + html.table(["controller", "verdict", "deciding criteria", "max |du| (replayed steps)",
                          "max |dx| (own closed loop)", "closed-loop cost vs IPOPT", "statuses"], rows,
                         numeric={3, 4, 5})
            + html.command(f"pacgen validate {spec_arg} --backend all{flags} --steps {s.validate_steps}")), checks


def montecarlo_section(problem: Problem, spec_arg: str, backend: str, directory, s: Settings, log,
                       options: dict | None = None, max_fallback: float | None = None) -> tuple[str, Check]:
    """Violation rate over time with its band against eps, the trajectory fan, the verdict, the
    fallback check and what the certificate does not cover; returns (html, the campaign's check)."""
    from pacgen.analysis import mc_report
    from pacgen.analysis import montecarlo as mc

    summary = mc.run(problem, backend, runs=s.runs, directory=directory, keep=60, progress=False,
                     options=options, max_fallback=max_fallback, jobs=s.jobs)
    log(f"  {s.runs} runs in {summary.wall_s:.1f} s")
    rows = [[r["index"], f"{r['epsilon']:g}", f"{r['max_rate']:.4f} (step {r['max_rate_step']})",
             f"{r['max_upper_bound']:.4f}", f"{r['proved_margin']:.4f}",
             "none" if not r["failing_steps"] else mc_report.step_ranges(r["failing_steps"])]
            for r in summary.constraint_rows()]
    lines = mc_report.verdict_lines(summary)
    lines[0] = lines[0].split(". ", 1)[1]          # "VERDICT: X." stands in the first sentence, coloured
    lines += [mc_report.coverage_text(summary)] + ([mc_report.fallback_check_text(summary)]
                                                  if max_fallback is not None else [])
    outcome = html.verdict(summary.consistent, summary.outcome.upper(), summary.outcome.upper())
    share, held = summary.fallback_share["steps_share"], summary.fallback_share["held_share"]
    check = Check("montecarlo", "Monte Carlo", f"chance constraints (4) of {summary.label}"
                  + (f", at most {100 * max_fallback:g} % fallback steps where (8) had a feasible point"
                     if max_fallback is not None else ""),
                  bool(summary.passed), f"{summary.outcome}, {100 * share:.2f} % of the steps fell back, "
                  f"{100 * held:.2f} % where (8) had a feasible point")
    if summary.deadline is not None:
        lines.append(deadline.line(summary.deadline) + ".")
    more = f" --max-fallback {max_fallback:g}" if max_fallback is not None else ""
    return (f"<p>{s.runs} independent closed loops of the {html.esc(summary.label)} controller, {summary.steps} steps, "
            f"xe drawn from the prior per run. Verdict: {outcome}.</p>"
            + "".join(f"<p>{html.esc(line)}</p>" for line in lines)
            + html.table(["constraint", "eps", "max rate (step)", "max upper 95% bound", "proved margin",
                          "steps significantly above eps"], rows)
            + html.figure(_png(mc_report.plot, problem, summary),
                          "Top: violation rate per step with its exact 95% band against eps. Bottom: a fan of "
                          f"{len(summary.trajectories)} runs' constraint margins (below 0: violated).",
                          "Monte Carlo")
            + html.command(f"pacgen montecarlo {spec_arg} --backend {backend}{backends.get(backend).flags(options)}"
                           f" --runs {s.runs}{more} --plot mc.png")), check


def machine_section(bench_report: dict, spec_arg: str) -> str:
    """The versions of pacgen and its dependencies, the compiler and the machine the page ran on."""
    import matplotlib
    import scipy

    m = bench_report["machine"]
    rows = [["pacgen", __version__], ["Python", m["python"]], ["NumPy", m["numpy"]], ["SciPy", scipy.__version__],
            ["CasADi", m["casadi"]], ["OSQP", m.get("osqp", "-")], ["matplotlib", matplotlib.__version__],
            ["C compiler", m["compiler"]], ["CPU", f"{m['cpu_model']}, {m['cores']} cores"],
            ["platform", m["platform"]], ["machine", platform.node() or "-"]]
    return (html.table(["component", "version"], rows)
            + html.command(f"pacgen bench {spec_arg} --backend reference --json   # its \"machine\" object"))


# ----------------------------------------------------------------------------- the page

def write(problem: Problem, spec_arg: str, out_dir: str | Path, runs: int | None = None, quick: bool = False,
          log=None, settings: Settings | None = None, options: dict | None = None,
          max_fallback: float | None = None) -> Path:
    """``write_checked`` without its checks: the path of the page."""
    return write_checked(problem, spec_arg, out_dir, runs, quick, log, settings, options, max_fallback)[0]


def write_checked(problem: Problem, spec_arg: str, out_dir: str | Path, runs: int | None = None,
                  quick: bool = False, log=None, settings: Settings | None = None, options: dict | None = None,
                  max_fallback: float | None = None) -> tuple[Path, list]:
    """Compute every section and write ``out_dir/report.html``, which opens with the verdict of
    every section; returns its path and the checks (``Check``).

    Parameters
    ----------
    problem : Problem
    spec_arg : str
        The SPEC as the user gave it, for the rerun commands.
    out_dir : str or Path
        Created if needed; must be writable (checked before any work).
    runs : int, optional
        Monte Carlo runs (default 1000, 200 with ``quick``).
    quick : bool
        Fewer steps, runs, horizons and grid points (docs/report.md has the measured time).
    log : callable, optional
        Receives one progress message per stage.
    settings : Settings, optional
        Replaces what ``quick`` and ``runs`` choose (smaller pages for tests).
    options : dict, optional
        Backend name -> its build options (``backends.build``): every C controller of the page is
        that variant, named by its label, and the rerun commands carry the flags.
    max_fallback : float, optional
        The Monte Carlo check's largest share of fallback steps (``statistics.MAX_FALLBACK`` by
        default; ``pacgen montecarlo --max-fallback``).
    """
    from pacgen.analysis import bench
    from pacgen.analysis.statistics import MAX_FALLBACK

    settings = settings or Settings.make(problem, quick, runs)
    max_fallback = MAX_FALLBACK if max_fallback is None else max_fallback
    options = {name: opts for name, opts in (options or {}).items() if opts}
    flags = option_flags(options)
    out = writable_dir(out_dir)
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    stages = 6
    sections, checks = [], []

    def stage(i, what):
        log(f"report [{i}/{stages}] {what} ({time.perf_counter() - t0:.0f} s)")

    def evidence(anchor, section, what):
        checks.append(Check(anchor, section, what, None))

    stage(1, "problem and design certificate")
    sections.append(("problem", "The problem", problem_section(problem, spec_arg)))
    evidence("problem", "The problem", "dimensions, sensing model, constraints")
    design_html, d, design_check = design_section(problem, spec_arg)
    sections.append(("design", "Stabilizing design and certificate", design_html))
    checks.append(design_check)
    stage(2, "closed loop, Fig. 2 region and terminal set")
    sections.append(("closed-loop", "Closed loop, terminal set and feasibility region",
                     closed_loop_section(problem, spec_arg, d, settings, log)))
    evidence("closed-loop", "Closed loop", "the IPOPT reference closed loop, Fig. 2 region, terminal set")
    labels = [backends.label(name, options.get(name)) for name in backends.NAMES]
    with tempfile.TemporaryDirectory(prefix="pacgen-report-") as tmp:
        stage(3, f"building and timing {', '.join([backends.REFERENCE] + labels)} at N = "
                 f"{', '.join(map(str, settings.horizons))}")
        bench_report = bench.run(problem, "all", steps=settings.bench_steps, repeat=settings.bench_repeat,
                                 horizons=list(settings.horizons), build_dir=tmp, options=options)
        directories = {name: Path(tmp) / f"N{problem.horizon}" / default_prefix(problem, name)
                       for name in backends.NAMES}
        stage(4, "validation against IPOPT")
        validation_html, validation_checks = validation_section(problem, spec_arg, directories, settings, flags)
        sections.append(("validation", "Validation of the C controllers against IPOPT", validation_html))
        checks += validation_checks
        sections.append(("bench", "Timing and horizon scaling", bench_section(bench_report, spec_arg, settings, flags)))
        evidence("bench", "Timing", "solve times, memory and horizon scaling")
        mc_backend = backends.REAL_TIME
        stage(5, f"Monte Carlo, {settings.runs} runs of {backends.label(mc_backend, options.get(mc_backend))}")
        mc_html, mc_check = montecarlo_section(problem, spec_arg, mc_backend, directories[mc_backend], settings, log,
                                               options.get(mc_backend), max_fallback)
        sections.append(("montecarlo", "Monte Carlo check of the chance constraints (4)", mc_html))
        checks.append(mc_check)
    stage(6, "versions, machine and the page")
    sections.append(("machine", "Versions and machine", machine_section(bench_report, spec_arg)))
    evidence("machine", "Versions and machine", "what the page ran on")
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    command = f"pacgen report {spec_arg} --out {out_dir}" + (" --quick" if quick else "") + \
        (f" --runs {runs}" if runs is not None else "") + flags + \
        (f" --max-fallback {max_fallback:g}" if max_fallback != MAX_FALLBACK else "")
    intro = (f"<p>Generated by pacgen {html.esc(__version__)} on {html.esc(date)} in {time.perf_counter() - t0:.0f} s"
             f"{' (--quick: fewer steps, runs and horizons)' if quick else ''}. Equation numbers refer to "
             "Bonzanini, Mesbah, Di Cairano, <i>On the Stability Properties of Perception-aware "
             "Chance-constrained MPC in Uncertain Environments</i>.</p>" + html.command(command)
             + summary_html(checks))
    path = out / "report.html"
    path.write_text(html.page(f"pacgen report: {problem.name}", intro, sections, f"pacgen {html.esc(__version__)}."))
    log(f"report written to {path} ({time.perf_counter() - t0:.0f} s)")
    return path, checks
