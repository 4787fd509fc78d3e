"""The text report and the plots of a Monte Carlo campaign (``pacgen montecarlo``)."""

from __future__ import annotations

import numpy as np

from pacgen.analysis.statistics import METHODS, PROVED, VIOLATED, Summary, clopper_pearson
from pacgen.controllers import status as st
from pacgen.problem.spec import Problem


def agreement_report(a, b, result: dict) -> str:
    """Text of ``agreement``: the verdict, the counts, and the pointwise-disjoint cells."""
    lines = [f"agreement with {b.backend or 'the other run'} ({b.runs} runs): "
             f"{'agree' if result['agree'] else 'DISAGREE'} (simultaneous {100 * result['confidence']:.0f}% "
             f"intervals: {result['disjoint_simultaneous']} of {result['cells']} cells apart; pointwise "
             f"{100 * result['confidence']:.0f}% intervals: {result['disjoint']} apart)"]
    for k, i in result["disjoint_cells"]:
        cells = []
        for s in (a, b):
            lo, hi = clopper_pearson(s.counts[k, i], s.runs, result["confidence"])
            cells.append(f"{s.counts[k, i] / s.runs:.4f} [{float(lo):.4f}, {float(hi):.4f}]")
        lines.append(f"  step {k}, constraint {i}: {cells[0]} vs {cells[1]}"
                     + ("" if (k, i) in result["disjoint_simultaneous_cells"] else " (overlap simultaneously)"))
    return "\n".join(lines)


def text_report(problem: Problem, s: Summary) -> str:
    lines = [f"{problem.name}: {s.runs} runs x {s.steps} steps, controller {s.label or s.backend}, seed {s.seed}, "
             f"{s.jobs} job(s), {s.wall_s:.1f} s "
             f"(tightening {problem.options['tightening']!r}"
             + ("" if problem.options["terminal_set"] else ", no terminal set")
             + ", xe ~ N(mu0, Sigma0) per run)"]
    for row in s.constraint_rows():
        i = row["index"]
        k = row["worst_step"]
        lines.append(
            f"  constraint {i} (eps = {row['epsilon']:.3g}): worst step {k}: "
            f"{row['worst_step_violations']}/{s.runs} = {s.rate[k, i]:.4f}, 95% CI "
            f"[{s.lower[k, i]:.4f}, {s.upper[k, i]:.4f}]; max rate {row['max_rate']:.4f} "
            f"(step {row['max_rate_step']}); step 0 (x0 and prior only): {s.rate[0, i]:.4f} "
            f"[{row['step0_interval'][0]:.4f}, {row['step0_interval'][1]:.4f}]  " + cell_state(row))
    lines.append(f"  runs: {s.feasible_runs} stayed feasible, {s.fallback_runs} fell back at least once "
                 f"({s.fallback_steps} steps), {s.iteration_limit_runs} hit an iteration limit, "
                 f"{s.status_runs.get(st.TERMINAL_RELAXED, 0)} dropped the terminal set at some step; "
                 f"mean closed-loop cost {s.mean_cost:.4f} (sd {s.std_cost:.4f})")
    af = s.after_fallback
    if af.get("steps"):
        lines.append("  after a fallback step, the next step was violated: " + ", ".join(
            f"constraint {i} {v}/{af['steps']} = {r:.4f} [{lo:.4f}, {hi:.4f}]"
            for i, (v, r, (lo, hi)) in enumerate(zip(af["violations"], af["rate"], af["interval"]))))
    lines.extend("  " + line for line in verdict_lines(s))
    lines.append("  " + coverage_text(s))
    if s.max_fallback is not None:
        lines.append("  " + fallback_check_text(s))
    return "\n".join(lines)


def coverage_text(s: Summary) -> str:
    """What the certificate does not cover: the fallback steps and the steps without the terminal set."""
    c = s.coverage
    if c["covered"]:
        return (f"CERTIFICATE: every step of the {s.runs:,} runs solved (8) with the terminal set (8h): "
                "the runs are the controller the certificate (Corollary 3) is about.")
    return (f"CERTIFICATE: Corollary 3 (recursive feasibility from the terminal set (8h)) does NOT cover "
            f"{c['fallback_steps']:,} fallback steps in {c['fallback_runs']:,} runs (of them "
            f"{c['terminal_controller_steps']:,} applied the terminal controller (13)) nor "
            f"{c['terminal_dropped_steps']:,} steps in {c['terminal_dropped_runs']:,} runs that dropped the terminal "
            f"set (status 2): {c['uncovered_runs']:,} of {s.runs:,} runs are not covered at every step.")


def fallback_check_text(s: Summary) -> str:
    """The share of fallback steps against ``--max-fallback``."""
    f = s.fallback_check
    if f["passed"]:
        return (f"Fallback check: {100 * f['steps_share']:.2f} % of the steps fell back, at most --max-fallback "
                f"{100 * f['max_fallback']:g} %: passed.")
    return (f"FALLBACK CHECK FAILED: {100 * f['steps_share']:.2f} % of the steps fell back, more than --max-fallback "
            f"{100 * f['max_fallback']:g} %: the campaign measured the fallback inputs as much as the controller "
            "(exit 1; a larger --max-fallback accepts it).")


def cell_state(row: dict) -> str:
    """A constraint's state: ``ok`` only when no cell's rate is above eps."""
    if row["state"] == VIOLATED:
        return f"VIOLATED at step(s) {step_ranges(row['violated_steps'])}"
    if row["above_eps_steps"]:
        return (f"ABOVE EPS at step(s) {step_ranges(row['above_eps_steps'])} (own 95% interval; "
                "not significant family-wise)")
    if row["rate_above_eps_steps"]:
        return f"rate above eps at step(s) {step_ranges(row['rate_above_eps_steps'])}, within the noise"
    return "ok"


def cells_text(cells: list) -> str:
    """'constraint 0 at step(s) 20-30; constraint 1 at step(s) 2' for (constraint, step, ...) tuples."""
    return "; ".join(f"constraint {c} at step(s) {step_ranges(sorted(k for c2, k, *_ in cells if c2 == c))}"
                     for c in sorted({f[0] for f in cells}))


def verdict_lines(s: Summary) -> list:
    """The verdict in sentences: the outcome and its test, the margin the data prove, the warning
    for cells whose own interval lies above eps, and the fallback share by detail code."""
    v = s.verdict
    cells = int(s.counts[1:].size)
    test = f"{METHODS[v.method]}, family-wise error {v.alpha:g}"
    if v.above:
        worst = min(v.above, key=lambda f: f[3])
        head = (f"VERDICT: VIOLATED. {len(v.above)} of {cells} cells (step >= 1, constraint) are significantly "
                f"above eps ({test}): {cells_text(v.above)}. The strongest is constraint {worst[0]} at step "
                f"{worst[1]} with rate {worst[2]:.4f}.")
    elif v.outcome == PROVED:
        head = (f"VERDICT: PROVED within eps + {s.prove:g} at every cell. No cell of {cells} is significantly "
                f"above eps ({test}).")
    else:
        head = f"VERDICT: NOT SHOWN VIOLATED. No cell of {cells} is significantly above eps ({test})."
    lines = [head]
    proof = (f"The data prove P[violation] <= eps + {v.proved_margin:.4f} at every cell (simultaneous one-sided "
             f"{100 * (1 - v.alpha):.0f}% Clopper-Pearson bounds).")
    if s.prove is not None and not v.proved:
        worst = max(s.failing, key=lambda f: f[3] - s.epsilon[f[0]])
        proof += (f" That is NOT PROVED within eps + {s.prove:g}: {len(s.failing)} cell(s) have an upper bound "
                  f"above it, the worst constraint {worst[0]} at step {worst[1]} (rate {worst[2]:.4f}, "
                  f"upper bound {worst[3]:.4f}).")
    lines.append(proof)
    w = s.warning()
    if w is not None:
        worst = w["worst"]
        lines.append(f"WARNING: {len(w['cells'])} cell(s) have their own 95% interval above eps: "
                     f"{cells_text([(c['constraint'], c['step']) for c in w['cells']])}. "
                     f"The worst, constraint {worst['constraint']} at step {worst['step']} (rate {worst['rate']:.4f}), "
                     f"would be shown violated with {100 * w['power']:.0f}% power at family-wise "
                     f"{100 * w['alpha']:g}% by {runs_text(w['runs_needed'])}, its observed rate taken as true.")
    lines.append(fallback_text(s))
    return lines


def runs_text(runs: int | None) -> str:
    return "an unbounded number of runs" if runs is None else f"{runs:,} runs"


def fallback_text(s: Summary) -> str:
    """The fallback share of runs and steps, in all and by detail code."""
    f = s.fallback_share
    text = (f"Fallbacks: {f['runs']:,} of {s.runs:,} runs ({100 * f['runs_share']:.1f} %) and {f['steps']:,} of "
            f"{s.runs * s.steps:,} steps ({100 * f['steps_share']:.1f} %)")
    if f["by_detail"]:
        text += "; by detail code: " + ", ".join(
            f"{name} {d['steps']:,} steps ({100 * d['steps_share']:.1f} %) in {d['runs']:,} runs "
            f"({100 * d['runs_share']:.1f} %)" for name, d in f["by_detail"].items())
    return text + "."


def step_ranges(steps: list) -> str:
    out, i = [], 0
    while i < len(steps):
        j = i
        while j + 1 < len(steps) and steps[j + 1] == steps[j] + 1:
            j += 1
        out.append(str(steps[i]) if i == j else f"{steps[i]}-{steps[j]}")
        i = j + 1
    return ",".join(out)


def plot(problem: Problem, s: Summary, path) -> None:
    """``figure`` written to ``path``."""
    from pacgen.analysis import plots

    plots.save(figure(problem, s), path)


def figure(problem: Problem, s: Summary):
    """Top: violation rate per step with its 95% band against epsilon, per constraint.
    Bottom: a fan of the constraint margins h_b - h_s x_k - h_e xe_k of the kept runs (< 0: violated)."""
    import matplotlib.pyplot as plt

    from pacgen.analysis import plots  # noqa: F401  (selects the headless backend)

    p = problem
    k = np.arange(s.steps + 1)
    fig, axes = plt.subplots(2, p.nc, figsize=(5.5 * p.nc, 6.5), squeeze=False)
    for i in range(p.nc):
        ax = axes[0, i]
        ax.fill_between(k, s.lower[:, i], s.upper[:, i], color="tab:blue", alpha=0.25, step="mid",
                        label="95% Clopper-Pearson interval")
        ax.plot(k, s.rate[:, i], ".-", color="tab:blue", lw=1, label="violation rate")
        ax.axhline(s.epsilon[i], color="darkred", ls="--", lw=1.2, label=f"eps = {s.epsilon[i]:g}")
        above = [c[1] for c in s.verdict.above if c[0] == i]
        if above:
            ax.plot(above, s.rate[above, i], "o", mfc="none", mec="red", ms=7, label="significantly above eps")
        ax.axvspan(-0.5, 0.5, color="0.85", zorder=0, label="step 0: x0 and prior only")
        ax.set_title(f"constraint {i}: {s.runs} runs, {s.label or s.backend}, verdict: {s.outcome}", fontsize=9)
        ax.set_xlabel("time step k")
        ax.set_ylabel("P[violation]")
        ax.set_xlim(-0.5, s.steps + 0.5)
        ax.legend(fontsize=7)
        ax = axes[1, i]
        for j, t in enumerate(s.trajectories.values()):
            margin = p.h_b[i] - t["x"] @ p.h_s[i] - t["xe"] @ p.h_e[i]
            ax.plot(k, margin, color="tab:gray", lw=0.6, alpha=0.5, label="one run" if j == 0 else None)
        ax.axhline(0.0, color="darkred", lw=1, label="constraint boundary (below: violated)")
        ax.set_xlabel("time step k")
        ax.set_ylabel(f"h_b - h_s x - h_e xe (constraint {i})")
        ax.set_title(f"fan of {len(s.trajectories)} runs", fontsize=9)
        ax.legend(fontsize=7)
    return fig
