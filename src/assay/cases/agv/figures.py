"""The AGV case's figures: simulated trajectories over the navigation function (the paper's
Figure 5), for the run's designs (`figures`) and for one run's draws (`run_figure`)."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from assay._types import Exogenous
from assay.cases.agv.model import (
    GOAL,
    OBSTACLE_RADIUS,
    OBSTACLES,
    AGVTrace,
    Variant,
    _navigation,
    _variant,
    simulate,
)
from assay.problem import DesignProblem

__all__ = ["figures", "plot_trajectories", "run_figure", "trajectories"]


@functools.partial(jax.jit, static_argnums=1)
def _navigation_field(points: Float[Array, "n 2"], smoothing: float) -> Float[Array, " n"]:
    """V at many points, compiled (op by op the figure's field is slow: docs/performance.md)."""
    return jax.vmap(lambda p: _navigation(p, smoothing)[0])(points)


def trajectories(
    design: Float[Array, "6"], phis: Exogenous, variant: str | Variant = "corrected"
) -> tuple[Float[Array, "N T 2"], Float[Array, "N T 2"]]:
    """True and estimated xy paths for a batch of exogenous draws, t = 0 included.

    Returns:
        (true paths, estimated paths), each (N, STEPS + 1, 2).

    Example:
        >>> import jax
        >>> from assay.cases.agv import problem
        >>> p = problem()
        >>> true, est = trajectories(p.design, p.sample_exogenous(jax.random.key(0), 3))
        >>> true.shape
        (3, 61, 2)
    """
    traces = _batched_simulation(jnp.asarray(design), phis, _variant(variant))
    return traces.states[..., :2], traces.estimates[..., :2]


@functools.partial(jax.jit, static_argnums=2)
def _batched_simulation(design: Array, phis: Exogenous, flags: Variant) -> AGVTrace:
    """`simulate` over a batch of draws, compiled once per variant and batch shape (figures of
    the initial and the optimized design share it; docs/performance.md says what it saves)."""
    return jax.vmap(lambda phi: simulate(design, phi, flags))(phis)


def plot_trajectories(
    ax: Any,
    design: Float[Array, "6"],
    true_paths: Float[Array, "N T 2"],
    estimated_paths: Float[Array, "N T 2"] | None = None,
    resolution: int = 200,
    variant: str | Variant = "corrected",
) -> Any:
    """Draw the navigation function, obstacles, beacons and paths on a matplotlib Axes.

    Args:
        ax: a matplotlib Axes to draw on (nothing is shown or saved).
        design: the design whose beacons are drawn.
        true_paths: (N, T, 2) true xy paths, as from `trajectories`.
        estimated_paths: optional (N, T, 2) estimated paths, drawn dashed.
        resolution: grid points per axis for the navigation-function field.
        variant: whose navigation function to draw (exact or smoothed).

    Returns:
        The Axes.

    Example:
        >>> import jax, matplotlib
        >>> matplotlib.use("Agg")
        >>> import matplotlib.pyplot as plt
        >>> from assay.cases.agv import problem
        >>> p = problem()
        >>> true, est = trajectories(p.design, p.sample_exogenous(jax.random.key(0), 2))
        >>> ax = plot_trajectories(plt.figure().gca(), p.design, true, est, resolution=20)
    """
    from matplotlib.patches import Circle

    theta = np.asarray(design, dtype=np.float64)
    if theta.shape != (6,):
        raise ValueError(f"design must have shape (6,), got {theta.shape}")
    paths = np.asarray(true_paths)
    if paths.ndim != 3 or paths.shape[-1] != 2:
        raise ValueError(f"true_paths must have shape (N, T, 2), got {paths.shape}")
    xs = np.linspace(-3.0, 0.5, resolution)
    ys = np.linspace(-1.25, 1.25, resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    smoothing = _variant(variant).navigation_smoothing
    values = _navigation_field(jnp.asarray(grid), smoothing)
    field = np.log10(np.asarray(values).reshape(resolution, resolution))
    mesh = ax.contourf(xs, ys, field, levels=30, cmap="magma_r", alpha=0.8)
    ax.figure.colorbar(mesh, ax=ax, label="log10 V")
    for center in OBSTACLES:
        ax.add_patch(Circle(tuple(center), OBSTACLE_RADIUS, color="0.3", zorder=2))
    for path in paths:
        ax.plot(path[:, 0], path[:, 1], color="tab:blue", lw=0.8, alpha=0.7, zorder=3)
    if estimated_paths is not None:
        for path in np.asarray(estimated_paths):
            ax.plot(path[:, 0], path[:, 1], color="tab:cyan", lw=0.8, ls="--", alpha=0.7, zorder=3)
    beacons = theta[2:].reshape(2, 2)
    ax.scatter(
        beacons[:, 0], beacons[:, 1], marker="^", s=80, color="tab:red", zorder=4, label="beacons"
    )
    ax.scatter([GOAL[0]], [GOAL[1]], marker="s", s=60, color="tab:green", zorder=4, label="goal")
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return ax


def figures(
    problem: DesignProblem,
    designs: dict[str, Any],
    key: Any,
    variant: str = "corrected",
    runs: int = 20,
) -> dict[str, Any]:
    """The run's case figure: simulated trajectories of each design (the paper's Figure 5).

    Args:
        problem: the AGV problem the designs belong to.
        designs: label -> design, e.g. {"initial": ..., "optimized": ...}.
        key: the key the shown runs are drawn from (the same runs for every design).
        variant: the problem's variant.
        runs: how many simulated runs to draw per design.

    Returns:
        {"trajectories.png": Figure}, one panel per design.

    Example:
        >>> from assay.cases.agv import problem
        >>> p = problem()
        >>> figs = figures(p, {"initial": p.design}, jax.random.key(0), runs=2)
        >>> sorted(figs)
        ['trajectories.png']
    """
    from matplotlib.figure import Figure

    phis = problem.sample_exogenous(key, runs)
    figure = Figure(figsize=(6.5, 3.2 * len(designs)), layout="constrained")
    axes = figure.subplots(len(designs), 1, squeeze=False)[:, 0]
    for ax, (label, design) in zip(axes, designs.items(), strict=True):
        true_paths, estimated_paths = trajectories(design, phis, variant)
        plot_trajectories(ax, design, true_paths, estimated_paths, variant=variant)
        ax.set_title(f"{label} design: {runs} runs (solid: true, dashed: estimated)")
    return {"trajectories.png": figure}


def run_figure(
    problem: DesignProblem,
    design: Float[Array, "6"],
    exogenous: Exogenous,
    variant: str = "corrected",
) -> Any:
    """One run's true and estimated path for given draws (the run pipeline draws a certificate's
    worst runs with it).

    Args:
        problem: the AGV problem the design belongs to.
        design: the design simulated.
        exogenous: one run's draws, each name without a batch axis (as `problem.simulate`
            takes them, e.g. `WorstRuns.draws(i)`).
        variant: the problem's variant.

    Returns:
        A matplotlib Figure with one panel.

    Example:
        >>> from assay.cases.agv import problem
        >>> p = problem()
        >>> phi = {k: v[0] for k, v in p.sample_exogenous(jax.random.key(0), 1).items()}
        >>> len(run_figure(p, p.design, phi).axes)  # the panel and its colour bar
        2
    """
    from matplotlib.figure import Figure

    phis = {name: jnp.asarray(value)[None] for name, value in exogenous.items()}
    true_paths, estimated_paths = trajectories(design, phis, variant)
    figure = Figure(figsize=(6.5, 3.4), layout="constrained")
    ax = plot_trajectories(
        figure.add_subplot(), design, true_paths, estimated_paths, variant=variant
    )
    ax.set_title("one run (solid: true path, dashed: estimated)")
    return figure
