"""The box-pushing case's figures: one push per design side by side (the paper's Fig. 10) and a
grid of random pushes of the optimized design (Fig. 13)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from assay._types import Design, Exogenous, Key
from assay.cases.manipulation.metrics import cost
from assay.cases.manipulation.model import BOX_SIDE, ROBOT_RADIUS, PushTrace
from assay.problem import DesignProblem

__all__ = ["figures", "plot_push", "run_figure"]


def _box_corners(pose: np.ndarray) -> np.ndarray:
    half = BOX_SIDE / 2
    local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return local @ np.array([[c, s], [-s, c]]) + pose[:2]


def plot_push(ax: Any, trace: PushTrace, title: str | None = None) -> Any:
    """Draw one push on a matplotlib Axes: box start (light), end (dark), striped target, paths.

    Example:
        >>> import matplotlib.figure
        >>> trace = PushTrace.at_rest([0.3, 0.4, 0.1])
        >>> ax = plot_push(matplotlib.figure.Figure().gca(), trace, "a push")
    """
    from matplotlib.patches import Circle, Polygon

    box = np.asarray(trace.box)
    robots = np.asarray(trace.robots)
    target = np.asarray(trace.target)
    ax.add_patch(Polygon(_box_corners(target), fill=False, hatch="//", ec="tab:green", lw=1.0))
    ax.add_patch(Polygon(_box_corners(box[0]), color="tab:orange", alpha=0.3))
    ax.add_patch(Polygon(_box_corners(box[-1]), color="tab:orange", alpha=0.8))
    colours = ["tab:blue", "tab:purple"]
    for i, colour in enumerate(colours):
        ax.plot(robots[:, i, 0], robots[:, i, 1], color=colour, lw=1.0)
        points = np.asarray(trace.paths[i])
        ax.plot(points[:, 0], points[:, 1], color=colour, lw=0.5, ls=":", marker=".")
        for pose, alpha in [(robots[0, i], 0.3), (robots[-1, i], 0.9)]:
            ax.add_patch(Circle(tuple(pose[:2]), ROBOT_RADIUS, color=colour, alpha=alpha))
    ax.set_xlim(-0.8, 1.2)
    ax.set_ylim(-0.8, 1.2)
    ax.set_aspect("equal")
    if title is not None:
        ax.set_title(title)
    return ax


def figures(problem: DesignProblem, designs: dict[str, Design], key: Key) -> dict[str, Any]:
    """The case's figures: "pushes.png" (one push per design, side by side, paper Fig. 10) and
    "pushes-grid.png" (a 3x3 grid of random pushes of the optimized design, Fig. 13).

    Args:
        problem: the problem (its simulator and exogenous distributions are used).
        designs: designs by label, e.g. {"initial": ..., "optimized": ...}.
        key: the key the pushes' exogenous draws come from.

    Returns:
        Figures by file name (`matplotlib.figure.Figure`s; nothing is shown).

    Example:
        >>> from assay.cases.manipulation import problem
        >>> p = problem()
        >>> sorted(figures(p, {"initial": p.design}, jax.random.key(0)))
        ['pushes-grid.png', 'pushes.png']
    """
    from matplotlib.figure import Figure

    if not designs:
        raise ValueError("designs must name at least one design, got an empty dict")
    with jax.numpy_rank_promotion("allow"):
        phis = problem.sample_exogenous(key, 9)
    batch = jax.jit(jax.vmap(problem.simulate, in_axes=(None, 0)))

    side = Figure(figsize=(4.5 * len(designs), 4.5))
    axes = side.subplots(1, len(designs), squeeze=False)[0]
    first = jax.tree.map(lambda x: x[:1], phis)
    for ax, (label, design) in zip(axes, designs.items(), strict=True):
        trace = jax.tree.map(lambda x: x[0], batch(design, first))
        plot_push(ax, trace, f"{label}: cost {float(cost(trace)):.3g}")
    side.tight_layout()

    label = "optimized" if "optimized" in designs else list(designs)[-1]
    traces = batch(designs[label], phis)
    grid = Figure(figsize=(10, 10))
    for i, ax in enumerate(grid.subplots(3, 3).ravel()):
        trace = jax.tree.map(lambda x, i=i: x[i], traces)
        plot_push(ax, trace, f"cost {float(cost(trace)):.3g}")
    grid.suptitle(f"{label} design, random pushes")
    grid.tight_layout()
    return {"pushes.png": side, "pushes-grid.png": grid}


def run_figure(problem: DesignProblem, design: Design, exogenous: Exogenous) -> Any:
    """One push for given draws (the run pipeline draws a certificate's worst runs, the run that
    refutes an end point and the failure modes' representatives with it).

    Args:
        problem: the box-pushing problem the design belongs to.
        design: the design simulated.
        exogenous: one run's draws, each name without a batch axis.

    Returns:
        A matplotlib Figure with one panel.

    Example:
        >>> from assay.cases.manipulation import problem
        >>> p = problem()
        >>> phi = {k: v[0] for k, v in p.sample_exogenous(jax.random.key(0), 1).items()}
        >>> len(run_figure(p, p.design, phi).axes)
        1
    """
    from matplotlib.figure import Figure

    draws = {name: jnp.asarray(value) for name, value in exogenous.items()}
    with jax.numpy_rank_promotion("allow"):
        # Compiled: op by op, each push compiled its scans again (about 1.3 s a figure). JAX
        # caches the compilation on the function, so a run's figures of one problem share it.
        trace = jax.jit(problem.simulate)(design, draws)
    figure = Figure(figsize=(4.5, 4.5))
    plot_push(figure.add_subplot(), trace, f"one push: cost {float(cost(trace)):.3g}")
    return figure
