"""Figures in the style of the paper's Figs. 1-4 (matplotlib, headless).

Every panel has a legend. The axes fit the data: the state and input boxes (2) are drawn, but a
bound far from the trajectories does not set the range (its legend entry says so). Runs are told
apart by colour (``RUN_COLORS``), the covariance components by line style, so no colour means
two things.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from pacgen.problem.spec import Problem  # noqa: E402

RUN_COLORS = ("tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:pink")
COMPONENT_STYLES = ("-", "--", ":", "-.")
BOUND = dict(color="darkred", lw=1)                  # tightened bound -gamma of (9)
ENVIRONMENT = dict(color="red", ls="--", lw=1)       # the true environment
REFERENCE = dict(color="black", lw=1)
BOX = dict(color="0.35", ls=":", lw=1)               # the boxes (2)
REGION = "#9be09b"


def run_color(j: int) -> str:
    return RUN_COLORS[j % len(RUN_COLORS)]


def bounded_state(p: Problem, c: int) -> int | None:
    """The state a chance constraint bounds when h_s has one nonzero entry (x_i against xe), else None."""
    nz = np.flatnonzero(p.h_s[c])
    return int(nz[0]) if nz.size == 1 else None


def fit(ax, values, pad: float = 0.08) -> None:
    """Set the y range to the finite data ``values`` with a margin."""
    v = np.concatenate([np.ravel(a) for a in values])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo if hi > lo else max(1.0, abs(hi))
    ax.set_ylim(lo - pad * span, hi + pad * span)


def box_lines(ax, lo: float, hi: float, name: str, horizontal: bool = True) -> None:
    """Draw the box bounds lo <= v <= hi without changing the view; the legend says which are outside it."""
    view = ax.get_ylim() if horizontal else ax.get_xlim()
    shown = [b for b in (lo, hi) if np.isfinite(b)]
    if not shown:
        return
    for b in shown:
        (ax.axhline if horizontal else ax.axvline)(b, **BOX)
    ax.set_ylim(view) if horizontal else ax.set_xlim(view)
    outside = [b for b in shown if not view[0] <= b <= view[1]]
    label = f"box bounds {name} in [{lo:g}, {hi:g}]" + (" (outside the view)" if len(outside) == len(shown) else "")
    ax.plot([], [], label=label, **BOX)


def save(fig, path) -> None:
    """Write a figure (a path or a file object) and free it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def closed_loop(problem: Problem, trajectories: list, path, **kwargs) -> None:
    """``closed_loop_figure`` written to ``path``."""
    save(closed_loop_figure(problem, trajectories, **kwargs), path)


def closed_loop_figure(problem: Problem, trajectories: list, region=None, labels=None, region_reason=None):
    """State panels with -gamma(M^e) and xe, inputs (perception input on its own axis), covariance;
    with ``region`` (grid a, grid b, feasible mask, (I, J) state indices) also the Fig. 2 phase
    plot on the states I, J. ``labels`` name the runs (default "run 1", ...); ``region_reason``
    says in the figure why there is no region panel."""
    p = problem
    labels = labels or [f"run {j + 1}" for j in range(len(trajectories))]
    n_panels = p.nx + 2 + (1 if region is not None else 0)
    fig, axes = plt.subplots(n_panels, 1, figsize=(7.5, 2.4 * n_panels))
    k = np.arange(trajectories[0].x.shape[0])
    for i in range(p.nx):
        ax = axes[i]
        data = []
        for j, t in enumerate(trajectories):
            ax.plot(k, t.x[:, i], lw=1.4, color=run_color(j), label=f"{p.state_names[i]}, {labels[j]}")
            data.append(t.x[:, i])
        for c in range(p.nc):
            if bounded_state(p, c) != i:
                continue
            for j, t in enumerate(trajectories):
                first = j == 0
                bound = (p.h_b[c] - t.gamma[:, c]) / p.h_s[c, i]
                env = (p.h_b[c] - t.xe @ p.h_e[c]) / p.h_s[c, i]
                ax.plot(k, bound, label=f"tightened bound -gamma (9), constraint {c}" if first else None, **BOUND)
                ax.plot(k, env, label=f"true environment bound, constraint {c}" if first else None, **ENVIRONMENT)
                data += [bound, env]
        ax.axhline(p.r_x[i], label=f"reference r^x = {p.r_x[i]:g}", **REFERENCE)
        data.append([p.r_x[i]])
        fit(ax, data)
        box_lines(ax, p.x_min[i], p.x_max[i], p.state_names[i])
        ax.set_ylabel(p.label("state", i))
        ax.legend(fontsize=6.5, loc="best", ncol=2)
    input_panel(p, axes[p.nx], trajectories, labels, k)
    ax = axes[p.nx + 1]
    for j, t in enumerate(trajectories):
        for i in range(p.ne):
            ax.semilogy(k, t.Sigma[:, i, i], lw=1.2, color=run_color(j), ls=COMPONENT_STYLES[i % len(COMPONENT_STYLES)])
    handles = [Line2D([], [], color="black", ls=COMPONENT_STYLES[i % len(COMPONENT_STYLES)], label=f"Sigma^e_{i + 1}{i + 1} ({p.env_names[i]})")
               for i in range(p.ne)]
    handles += [Line2D([], [], color=run_color(j), label=labels[j]) for j in range(len(trajectories))]
    ax.legend(handles=handles, fontsize=6.5, ncol=2)
    ax.set_ylabel("Sigma^e (diagonal)")
    ax.set_xlabel("time step k" + (f" (dt = {p.dt:g} s)" if p.dt is not None else ""))
    if region is not None:
        region_panel(p, axes[-1], trajectories, labels, region)
    elif region_reason:
        axes[-1].set_title(f"Fig. 2 region not drawn: {region_reason}", fontsize=8)
    return fig


def input_panel(p: Problem, ax, trajectories, labels, k) -> None:
    """u1 per run on the left axis; a second input (the perception input) dashed on the right."""
    data = []
    for j, t in enumerate(trajectories):
        ax.step(k[:-1], t.u[:, 0], where="post", lw=1.4, color=run_color(j), label=f"{p.input_names[0]}, {labels[j]}")
        data.append(t.u[:, 0])
    ax.axhline(p.r_u[0], label=f"reference r^u = {p.r_u[0]:g}", **REFERENCE)
    fit(ax, data + [[p.r_u[0]]])
    box_lines(ax, p.u_min[0], p.u_max[0], p.input_names[0])
    ax.set_ylabel(p.label("input", 0))
    handles, names = ax.get_legend_handles_labels()
    if p.nu > 1:
        twin = ax.twinx()
        for j, t in enumerate(trajectories):
            twin.step(k[:-1], t.u[:, 1], "--", where="post", color=run_color(j), lw=1.0, alpha=0.8)
        twin.set_ylabel(f"{p.label('input', 1)} (right axis, dashed)")
        handles.append(Line2D([], [], color="0.3", ls="--", label=f"{p.input_names[1]} (right axis)"))
        names.append(f"{p.input_names[1]} (right axis)")
    # above the panel, outside it: "best" sees only the left axis, so it would cover the dashed input
    ax.legend(handles, names, fontsize=6.5, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3,
              borderaxespad=0.2)


def region_panel(p: Problem, ax, trajectories, labels, region) -> None:
    """Fig. 2: the initial states where (8) is feasible for the prior belief, on the states (I, J)."""
    ga, gb, mask, (I, J) = region
    ax.contourf(ga, gb, mask.astype(float), levels=[0.5, 1.5], colors=[REGION], alpha=0.6)
    ax.plot([], [], "s", color=REGION, label="(8) feasible at k = 0 for the prior belief")
    for j, t in enumerate(trajectories):
        ax.plot(t.x[:, I], t.x[:, J], ".-", lw=1, ms=3, color=run_color(j), label=labels[j])
    first = True
    for c in range(p.nc):
        i = bounded_state(p, c)
        if i not in (I, J):
            continue
        env = (p.h_b[c] - trajectories[0].xe[0] @ p.h_e[c]) / p.h_s[c, i]
        (ax.axvline if i == I else ax.axhline)(env, label="true environment bound" if first else None, **ENVIRONMENT)
        first = False
    ax.plot(p.r_x[I], p.r_x[J], "kx", ms=9, label="reference r^x")
    ax.set_xlabel(p.label("state", I))
    ax.set_ylabel(p.label("state", J))
    others = [i for i in range(p.nx) if i not in (I, J)]
    fixed = "" if not others else ", " + ", ".join(f"{p.state_names[i]} = {p.x0[i]:g}" for i in others) + " (x0)"
    ax.set_title(f"initial recursive-feasibility region (Fig. 2) on {p.state_names[I]}, {p.state_names[J]}{fixed}",
                 fontsize=8)
    ax.legend(fontsize=6.5, loc="best")


def terminal_set(problem: Problem, slices: list, path, **kwargs) -> None:
    """``terminal_set_figure`` written to ``path``."""
    save(terminal_set_figure(problem, slices, **kwargs), path)


def terminal_set_figure(problem: Problem, slices: list, region=None, axes=(0, 1)):
    """Slices of the terminal set O_inf(eta) (14) at the reference on the states ``axes``, one
    polygon per (label, vertices or None) of ``slices`` (None: the slice is empty), over the
    Fig. 2 recursive-feasibility region (grid a, grid b, feasible mask, axes) when given."""
    p = problem
    I, J = axes
    fig, ax = plt.subplots(figsize=(6, 4.6))
    if region is not None:
        ga, gb, mask = region[:3]
        ax.contourf(ga, gb, mask.astype(float), levels=[0.5, 1.5], colors=[REGION], alpha=0.6)
        ax.plot([], [], "s", color=REGION, label="(8) feasible at k = 0 (Fig. 2)")
    for (label, V), color in zip(slices, ("tab:orange", "tab:cyan", "tab:gray")):
        if V is None:
            ax.plot([], [], color=color, label=f"{label}: empty")
            continue
        c = V.mean(axis=0)
        V = V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]
        ax.fill(V[:, 0], V[:, 1], facecolor="none", edgecolor=color, lw=1.8, label=label)
    ax.plot(p.r_x[I], p.r_x[J], "kx", ms=9, label="reference r^x")
    ax.plot(p.x0[I], p.x0[J], "ko", ms=5, mfc="none", label="x0")
    ax.set_xlabel(p.label("state", I))
    ax.set_ylabel(p.label("state", J))
    ax.legend(fontsize=7, loc="best")
    others = [i for i in range(p.nx) if i not in (I, J)]
    fixed = "" if not others else " (" + ", ".join(f"{p.state_names[i]} = {p.r_x[i]:g}" for i in others) + ")"
    ax.set_title(f"terminal set O_inf(eta) (14) at the reference{fixed}", fontsize=9)
    return fig
