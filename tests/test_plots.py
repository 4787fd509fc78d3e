"""The figures: every panel has a legend naming what it draws, the axes fit the data (box bounds
drawn, not setting the range), runs and covariance components are told apart without sharing a
colour, and the Fig. 2 region is drawn on the chosen 2-D slice (``--slice``) or its absence is
stated. Synthetic trajectories keep these tests free of solvers."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib.colors as mcolors
import numpy as np
import pytest

from pacgen import cli
from pacgen.analysis import mc_report, plots
from pacgen.analysis import statistics as S
from pacgen.problem import spec


def trajectory(p, seed: int, steps: int = 12):
    """A run that stays within a few units of the origin (far inside the +-10 boxes)."""
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(scale=0.3, size=(steps + 1, p.nx)), axis=0)
    xe = np.tile(p.mu0 + rng.normal(size=p.ne), (steps + 1, 1))
    Sigma = np.array([np.diag(np.diag(p.Sigma0)) * 0.7 ** k for k in range(steps + 1)])
    gamma = xe @ p.h_e.T + 0.5
    return SimpleNamespace(x=x, u=rng.uniform(0, 1, size=(steps, p.nu)), xe=xe, Sigma=Sigma, gamma=gamma)


def legend_texts(ax) -> list:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


@pytest.mark.parametrize("name", ["paper_input", "tests/specs/cart3.toml"])
def test_every_closed_loop_panel_has_a_legend_and_the_axes_fit_the_data(name):
    p = spec.load(name)
    trajs = [trajectory(p, 0), trajectory(p, 1)]
    g = np.meshgrid(np.linspace(-10, 10, 5), np.linspace(-10, 10, 5))
    region = (g[0], g[1], g[0] + g[1] < 3, (0, 1))
    fig = plots.closed_loop_figure(p, trajs, region=region, labels=["seed 0", "seed 1"])
    axes = [ax for ax in fig.axes if ax.get_legend() is not None or not ax.get_ylabel().endswith("(right axis, dashed)")]
    assert len(axes) == p.nx + 3                      # states, inputs, covariance, region
    for ax in axes:
        assert legend_texts(ax), ax.get_ylabel()
    for i in range(p.nx):
        texts = " | ".join(legend_texts(axes[i]))
        for what in (f"{p.state_names[i]}, seed 0", "reference r^x", "box bounds"):
            assert what in texts, (i, texts)
        lo, hi = axes[i].get_ylim()
        data = np.concatenate([t.x[:, i] for t in trajs])
        assert lo <= data.min() and data.max() <= hi
        assert hi - lo < 0.5 * (p.x_max[i] - p.x_min[i])   # the +-10 box does not set the range
        assert "outside the view" in texts
    bounded = " | ".join(legend_texts(axes[0]))
    assert "tightened bound -gamma (9)" in bounded and "true environment" in bounded
    assert "u[0], seed 0" in legend_texts(axes[p.nx]) and "u[1] (right axis)" in legend_texts(axes[p.nx])
    cov = axes[p.nx + 1].get_legend()
    components = [h for h, t in zip(cov.legend_handles, legend_texts(axes[p.nx + 1])) if t.startswith("Sigma^e")]
    runs = [h for h, t in zip(cov.legend_handles, legend_texts(axes[p.nx + 1])) if t.startswith("seed")]
    assert len(components) == p.ne and len(runs) == 2
    run_colors = {mcolors.to_hex(h.get_color()) for h in runs}
    assert len(run_colors) == 2 and not run_colors & {mcolors.to_hex(h.get_color()) for h in components}
    region_texts = " | ".join(legend_texts(axes[-1]))
    assert "feasible" in region_texts and "reference r^x" in region_texts and "seed 1" in region_texts


@pytest.mark.parametrize("name", ["paper_input", "quadrotor"])
def test_the_input_legend_lies_outside_the_input_panel(name):
    """The input panel's legend stands above it, over none of its curves (either axis)."""
    p = spec.load(name)
    fig = plots.closed_loop_figure(p, [trajectory(p, 0), trajectory(p, 1)])
    fig.tight_layout()
    fig.canvas.draw()
    ax = next(a for a in fig.axes if a.get_ylabel() == p.label("input", 0))
    leg, box = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert leg.y0 >= box.y1 - 1.0, (leg, box)
    others = [a for a in fig.axes if a.get_window_extent().y1 <= box.y0 or a.get_window_extent().y0 >= box.y1]
    assert len(others) == len(fig.axes) - 1 - (p.nu > 1)      # every panel but the input one and its twin
    assert not any(a.get_window_extent().overlaps(leg) for a in others), "the legend covers the panel above"


def test_the_panels_carry_the_spec_names_units_and_dt():
    p = spec.load("quadrotor")
    fig = plots.closed_loop_figure(p, [trajectory(p, 0)])
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert "p_x [m]" in ylabels and "v_z [m/s]" in ylabels and "a_x [m/s^2]" in ylabels
    assert "a_y [m/s^2] (right axis, dashed)" in ylabels
    assert any("dt = 0.2 s" in ax.get_xlabel() for ax in fig.axes)
    assert any("wall ahead x" in t for ax in fig.axes for t in legend_texts(ax))


def test_a_missing_region_is_stated_in_the_figure():
    p = spec.load("tests/specs/cart3.toml")
    fig = plots.closed_loop_figure(p, [trajectory(p, 0)], region_reason="nx = 3; choose two states with --slice I J")
    assert any("Fig. 2 region not drawn: nx = 3" in ax.get_title() for ax in fig.axes)


def test_terminal_set_and_monte_carlo_panels_have_legends():
    p = spec.load("paper_input")
    fig = plots.terminal_set_figure(p, [("eta = gamma(mu0, Sigma0)", np.array([[0, 0], [1, 0], [0, 1.0]])),
                                        ("eta = gamma(mu0, Sigma^r)", None)])
    texts = legend_texts(fig.axes[0])
    assert "reference r^x" in texts and "eta = gamma(mu0, Sigma^r): empty" in texts
    violated = np.zeros((50, 6, 2), bool)
    violated[:20, 3:, 0] = True
    s = S.summarize(violated, p.epsilon)
    s.trajectories = {j: trajectory(p, j, 5).__dict__ for j in range(3)}
    fig = mc_report.figure(p, s)
    for ax in fig.axes:
        assert legend_texts(ax), ax.get_title()
    assert "significantly above eps" in legend_texts(fig.axes[0]) and "violated" in fig.axes[0].get_title()
    # each constraint's title is its own state; the overall verdict stands once, above them
    assert fig.axes[1].get_title() == "constraint 1: ok" and "violated" in fig._suptitle.get_text()
    assert any("constraint boundary" in t for t in legend_texts(fig.axes[2]))


@pytest.mark.parametrize("args", [["--slice", "1", "1"], ["--slice", "0", "2"], ["--slice", "1", "4"]])
def test_bad_slice_exits_2_naming_the_option(capsys, args):
    assert cli.main(["simulate", "tests/specs/cart3.toml", "--steps", "1", *args]) == 2
    err = capsys.readouterr().err
    assert "--slice" in err and "Traceback" not in err


def test_region_on_a_slice_of_a_three_state_system():
    """x1, x3 of the cart with x2 at x0: the spec's own x0 (the grid's centre) is feasible, a start
    far beyond the wall (x1 = 10) is not."""
    from pacgen.analysis.feasibility import region_grid
    from pacgen.controllers.reference import ReferenceController

    p = spec.load("tests/specs/cart3.toml")
    g1, g2, mask = region_grid(p, ReferenceController(p), n=3, refine=False, axes=(0, 2))
    assert g1[1, 1] == p.x0[0] and g2[1, 1] == p.x0[2] and g2[0, 0] == p.x_min[2]
    assert mask[1, 1] and not mask[1, 2]
