"""The quantitative (robustness) semantics of STL on sampled traces, exact or smooth.

The robustness of a formula at time t is a number whose sign says whether the trace satisfies
the formula at t and whose size says by how much (discrete-time semantics, sample i at time
i * dt; the same as rtamt's offline discrete-time STL):

    x > c, x >= c          x(t) - c
    x < c, x <= c          c - x(t)
    !phi                   -rho(phi, t)
    phi & psi, phi | psi   min, max of the children's
    G[a,b] phi, F[a,b] phi min, max of rho(phi, t') over t' in [t + a, t + b]
    phi U[a,b] psi         max over t' in [t + a, t + b] of
                           min(rho(psi, t'), min over t'' in [t, t' - 1] of rho(phi, t''))

Each subformula is computed only on the time points its parent needs (the root on t = 0
alone), so no window is padded. Windows cost O(T log w): min and max by doubling, until by
composing blocks of a monoid over binary decompositions of the window.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from functools import reduce

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from assay._text import format_number
from assay.stl.formula import Always, And, Eventually, Formula, Not, Or, Predicate, Temporal, Until

__all__ = ["robustness", "smooth_error_bound"]

_Op = Callable[[Array, Array], Array]


def _seconds(value: float) -> str:
    return f"{value:.12g}"


def _positive(value: object, what: str, hint: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what} must be a positive Python number ({hint}), got {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{what} must be positive and finite ({hint}), got {value!r}")
    return number


def _check_dt(dt: object) -> float:
    return _positive(dt, "dt", "the time between samples; it fixes the sample counts")


def _check_formula(formula: object) -> Formula:
    if not isinstance(formula, Formula):
        raise ValueError(
            f"expected a Formula, got {formula!r} ({type(formula).__name__}); build one with "
            "assay.stl.signal or read one with assay.stl.parse"
        )
    return formula


def _steps(node: Temporal, dt: float) -> tuple[int, int | None]:
    """The interval of `node` in samples; ValueError unless its ends are whole steps of dt."""

    def whole(value: float) -> int:
        steps = value / dt
        count = round(steps)
        if abs(steps - count) > 1e-9 * max(1.0, abs(steps)):
            raise ValueError(
                f"{node.operator}: {format_number(value)} s is not a whole number of steps of "
                f"dt={format_number(dt)} s; use interval ends that are multiples of dt (or a dt "
                "that divides them)"
            )
        return count

    interval = node.interval
    return whole(interval.start), None if interval.end is None else whole(interval.end)


def _horizon_steps(node: Formula, dt: float) -> int | None:
    """How many samples past t = 0 the formula reads; None with an unbounded operator."""
    if isinstance(node, Predicate):
        return 0
    children = [_horizon_steps(child, dt) for child in node.children_of()]
    if any(child is None for child in children):
        return None
    deepest = max(child for child in children if child is not None)
    if isinstance(node, Temporal):
        end = _steps(node, dt)[1]
        return None if end is None else end + deepest
    return deepest


def _check_fits(formula: Formula, dt: float, samples: int) -> None:
    """ValueError unless every window the formula opens at t = 0 ends inside the trace."""
    horizon = _horizon_steps(formula, dt)
    if horizon is not None:
        if horizon + 1 > samples:
            raise ValueError(
                f"the formula looks {_seconds(horizon * dt)} s ahead ({horizon + 1} samples at "
                f"dt={format_number(dt)}), the trace has {samples}; give a longer trace or "
                "shorten the formula's windows"
            )
        return

    def visit(node: Formula, length: int, outer: Temporal | None) -> None:
        if isinstance(node, Temporal):
            start, end = _steps(node, dt)
            need = length + (start if end is None else end)
            if need > samples:
                raise _too_short(node, need, samples, dt, outer)
            if end is None:
                length, outer = samples, node
            else:
                length = need
        for child in node.children_of():
            visit(child, length, outer)

    visit(formula, 1, None)


def _too_short(
    node: Temporal, need: int, samples: int, dt: float, outer: Temporal | None
) -> ValueError:
    if outer is None:
        return ValueError(
            f"the formula looks {_seconds((need - 1) * dt)} s ahead through {node} ({need} "
            f"samples at dt={format_number(dt)}), the trace has {samples}; give a longer trace "
            "or shorten the formula's windows"
        )
    return ValueError(
        f"{node} lies under the unbounded {outer.operator}, which evaluates it at every sample "
        f"to the trace's last, and there its window reaches {need - samples} samples "
        f"({_seconds((need - samples) * dt)} s) past the trace's end ({samples} samples at "
        f"dt={format_number(dt)}); give {outer.operator} a bounded interval"
    )


def _check_signals(formula: Formula, signals: object) -> tuple[dict[str, Array], int]:
    """The signals the formula reads, as float arrays of one shape (batch..., T)."""
    if not isinstance(signals, Mapping):
        raise ValueError(
            f"signals must be a mapping from signal names to arrays, got {type(signals).__name__}"
        )
    names = sorted(formula.signals)
    for name in names:
        if name not in signals:
            raise ValueError(
                f"the formula reads the signal {name!r}, which the trace does not provide; it "
                f"provides {sorted(map(str, signals))}: add {name!r} to the trace or rename it "
                "in the formula"
            )
    arrays: dict[str, Array] = {}
    for name in names:
        value = signals[name]
        if not isinstance(value, jax.Array | np.ndarray):
            raise ValueError(
                f"signal {name!r} must be an array whose last axis is time, got "
                f"{type(value).__name__}; convert it with jnp.asarray"
            )
        if value.ndim == 0:
            raise ValueError(
                f"signal {name!r} is a scalar; give an array whose last axis is time "
                "(shape (..., T))"
            )
        if not (
            jnp.issubdtype(value.dtype, jnp.floating) or jnp.issubdtype(value.dtype, jnp.integer)
        ):
            raise ValueError(
                f"signal {name!r} has dtype {value.dtype}; give real (float or integer) samples"
            )
        array = jnp.asarray(value)
        if not jnp.issubdtype(array.dtype, jnp.floating):
            array = array.astype(jnp.result_type(float))
        arrays[name] = array
    lengths = {name: array.shape[-1] for name, array in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(
            f"the signals have different numbers of samples {lengths}; sample them all on one "
            "time grid (the last axis is time)"
        )
    samples = next(iter(lengths.values()))
    if samples == 0:
        raise ValueError("the signals have no samples; give at least one (the last axis is time)")
    shapes = {name: array.shape[:-1] for name, array in arrays.items()}
    try:
        batch = np.broadcast_shapes(*shapes.values())
    except ValueError:
        raise ValueError(
            f"the signals' batch axes (all but the last) do not broadcast together: {shapes}"
        ) from None
    return {n: jnp.broadcast_to(a, (*batch, samples)) for n, a in arrays.items()}, samples


def _sliding(x: Array, width: int, op: _Op) -> Array:
    """op (min or max) over every window of `width` consecutive samples of the last axis:
    out[i] = op(x[i..i + width - 1]), by doubling and two overlapping power-of-two windows."""
    span, windows = 1, x
    while 2 * span <= width:
        windows = op(windows[..., :-span], windows[..., span:])
        span *= 2
    rest = width - span
    if rest == 0:
        return windows
    return op(windows[..., : windows.shape[-1] - rest], windows[..., rest:])


def _blocks(x: tuple[Array, ...], width: int, compose: Callable) -> list[tuple[Array, ...]]:
    """Level k holds, at index i, the composition over the block x[i..i + 2**k - 1]."""
    levels = [x]
    span = 1
    while 2 * span <= width:
        block = levels[-1]
        first = tuple(part[..., :-span] for part in block)
        second = tuple(part[..., span:] for part in block)
        levels.append(compose(first, second))
        span *= 2
    return levels


def _disjoint(
    x: tuple[Array, ...], width: int, length: int, compose: Callable
) -> tuple[Array, ...]:
    """The composition over each window x[i..i + width - 1], i < length, of the disjoint
    power-of-two blocks that make up `width` (its binary digits, biggest first)."""
    levels = _blocks(x, width, compose)
    total: tuple[Array, ...] | None = None
    offset = 0
    for k in reversed(range(len(levels))):
        size = 1 << k
        if width & size:
            block = tuple(part[..., offset : offset + length] for part in levels[k])
            total = block if total is None else compose(total, block)
            offset += size
    assert total is not None
    return total


def _until_compose(first: tuple[Array, Array], second: tuple[Array, Array]) -> tuple[Array, Array]:
    """Block `first` then block `second`: (U, P) with U = max over t' of the block of
    min(psi(t'), min phi[start..t' - 1]) and P = min phi over the block."""
    (reach_a, hold_a), (reach_b, hold_b) = first, second
    return jnp.maximum(reach_a, jnp.minimum(hold_a, reach_b)), jnp.minimum(hold_a, hold_b)


def _lse_compose(first: tuple[Array], second: tuple[Array]) -> tuple[Array]:
    return (jnp.logaddexp(first[0], second[0]),)


def _masked_logsumexp(x: Array, mask: np.ndarray | Array) -> Array:
    """log Σ exp(x) over the last axis where `mask` holds (each row has a True); no infinity
    enters, so gradients stay finite."""
    mask = jnp.broadcast_to(mask, x.shape)
    safe = jnp.where(mask, x, jnp.min(x, axis=-1, keepdims=True))
    top = jax.lax.stop_gradient(jnp.max(safe, axis=-1, keepdims=True))
    total = jnp.sum(jnp.where(mask, jnp.exp(safe - top), 0.0), axis=-1)
    return jnp.log(total) + top[..., 0]


class _Evaluator:
    """Robustness of subformulas on their first `length` time points."""

    def __init__(
        self, signals: dict[str, Array], samples: int, dt: float, temperature: float | None
    ) -> None:
        self.signals = signals
        self.samples = samples
        self.dt = dt
        self.tau = temperature

    def __call__(self, node: Formula, length: int) -> Array:
        if isinstance(node, Predicate):
            x = self.signals[node.signal][..., :length]
            return x - node.threshold if node.op in (">", ">=") else node.threshold - x
        if isinstance(node, Not):
            return -self(node.child, length)
        if isinstance(node, And | Or):
            children = [self(child, length) for child in node.children]
            return self.reduce(children, minimum=isinstance(node, And))
        if isinstance(node, Always | Eventually):
            return self.window(node, length, minimum=isinstance(node, Always))
        if isinstance(node, Until):
            return self.until(node, length)
        raise ValueError(
            f"{type(node).__name__} is not one of assay.stl's formula types (Predicate, Not, "
            "And, Or, Always, Eventually, Until); build formulas from those"
        )

    def child_length(self, node: Temporal, length: int) -> tuple[int, int, int | None]:
        start, end = _steps(node, self.dt)
        return (self.samples if end is None else length + end), start, end

    def reduce(self, children: list[Array], minimum: bool) -> Array:
        if self.tau is None:
            return reduce(jnp.minimum if minimum else jnp.maximum, children)
        sign = -1.0 if minimum else 1.0
        stacked = jnp.stack(children) * (sign / self.tau)
        return sign * self.tau * jax.nn.logsumexp(stacked, axis=0)

    def window(self, node: Always | Eventually, length: int, minimum: bool) -> Array:
        child_length, start, end = self.child_length(node, length)
        child = self(node.child, child_length)
        sign = -1.0 if minimum else 1.0
        if length == 1:  # one window, at t = 0 (a formula's top level): one reduction
            values = child[..., start : None if end is None else end + 1]
            if self.tau is None:
                return (jnp.min if minimum else jnp.max)(values, axis=-1, keepdims=True)
            scaled = values * (sign / self.tau)
            return sign * self.tau * jax.nn.logsumexp(scaled, axis=-1, keepdims=True)
        if self.tau is None:
            if end is None:
                scan = jax.lax.cummin if minimum else jax.lax.cummax
                return scan(child, axis=child.ndim - 1, reverse=True)[..., start : start + length]
            return _sliding(
                child[..., start:], end - start + 1, jnp.minimum if minimum else jnp.maximum
            )
        scaled = child * (sign / self.tau)
        if end is None:
            total = jax.lax.cumlogsumexp(scaled, axis=scaled.ndim - 1, reverse=True)
            total = total[..., start : start + length]
        else:
            (total,) = _disjoint((scaled[..., start:],), end - start + 1, length, _lse_compose)
        return sign * self.tau * total

    def until(self, node: Until, length: int) -> Array:
        child_length, start, end = self.child_length(node, length)
        hold = self(node.left, child_length)
        reach = self(node.right, child_length)
        if self.tau is not None:
            return self.smooth_until(hold, reach, start, end, length)
        if end is None:
            blocks = jax.lax.associative_scan(
                lambda later, earlier: _until_compose(earlier, later),
                (reach, hold),
                reverse=True,
                axis=reach.ndim - 1,
            )
            within = blocks[0][..., start : start + length]
        else:
            shifted = (reach[..., start:], hold[..., start:])
            within = _disjoint(shifted, end - start + 1, length, _until_compose)[0]
        if start == 0:
            return within
        return jnp.minimum(_sliding(hold[..., : length + start - 1], start, jnp.minimum), within)

    def smooth_until(
        self, hold: Array, reach: Array, start: int, end: int | None, length: int
    ) -> Array:
        """The flat smooth until, O(length * window) in time and memory: for each t and each
        offset j, a smooth min of {psi(t + j)} and phi over [t, t + j - 1], then a smooth max
        over j in [start, end]."""
        tau = self.tau
        assert tau is not None
        available = hold.shape[-1]
        offsets = available if end is None else end + 1
        t = np.arange(length)[:, None]
        j = np.arange(offsets)[None, :]
        index = np.minimum(t + j, available - 1)
        # Past the trace's end (unbounded until only) the clipped entries are masked out; the
        # running sums along j are unaffected, as they come after every valid entry of a row.
        valid = (t + j <= available - 1) & (j >= start)
        held = jax.lax.cumlogsumexp(-hold[..., index] / tau, axis=hold.ndim)
        reached = -reach[..., index] / tau
        # inner[t, j] = smin({psi(t + j)} and phi over [t, t + j - 1]) / tau
        inner = -jnp.concatenate(
            [reached[..., :1], jnp.logaddexp(reached[..., 1:], held[..., :-1])], axis=-1
        )
        return tau * _masked_logsumexp(inner, valid)


def robustness(
    formula: Formula,
    signals: Mapping[str, Float[ArrayLike, "*batch T"]],
    dt: float,
    *,
    smooth: float | None = None,
) -> Float[Array, "*batch"]:
    """The robustness of `formula` at time 0 of a sampled trace.

    Sample i of every signal is at time i * dt; the semantics are the module's (the same as
    rtamt's offline discrete-time STL). Unbounded operators run to the trace's last sample;
    every bounded window the formula opens must end inside the trace.

    In smooth mode each max over n values becomes tau * logsumexp(x / tau) and each min
    -tau * logsumexp(-x / tau), over the flat set the operator ranges over (an n-ary And is
    one smooth min of its n children, a window G one smooth min of its w samples). The
    result is differentiable everywhere and within `smooth_error_bound` of the exact one.
    Smooth until is built from its flat definition, O(T * w) in time and memory (O(T^2)
    when unbounded); every other operator costs O(T log w) in both modes.

    Args:
        formula: the formula (a Python value: static under `jax.jit`).
        signals: signal names to arrays whose last axis is time; leading axes are batch axes,
            broadcast together. Names the formula does not read are ignored.
        dt: the time between samples, a positive Python number (static); interval ends must
            be whole multiples of it.
        smooth: None for the exact robustness, or a temperature tau > 0 for the smooth one.

    Returns:
        The robustness at t = 0, with the signals' (broadcast) batch shape.

    Raises:
        ValueError: a signal the trace lacks, signals of different lengths or that are not
            arrays, a bad dt or temperature, an interval end that is not a whole number of
            steps, or a window that reaches past the trace's end.

    Example:
        >>> from assay.stl import parse, robustness
        >>> phi = parse("G[0,1](clearance > 0.2) & F[0,1.5](goal_distance < 0.1)")
        >>> trace = {
        ...     "clearance": jnp.array([0.5, 0.4, 0.3, 0.9]),
        ...     "goal_distance": jnp.array([1.0, 0.6, 0.3, 0.05]),
        ... }
        >>> robustness(phi, trace, dt=0.5)
        Array(0.05, dtype=float64)
        >>> robustness(phi, trace, dt=0.5, smooth=0.01)
        Array(0.0499..., dtype=float64)
    """
    formula = _check_formula(formula)
    dt = _check_dt(dt)
    tau = None if smooth is None else _check_temperature(smooth)
    arrays, samples = _check_signals(formula, signals)
    _check_fits(formula, dt, samples)
    return _Evaluator(arrays, samples, dt, tau)(formula, 1)[..., 0]


def _check_temperature(temperature: object) -> float:
    return _positive(temperature, "the smooth temperature", "tau in tau * logsumexp(x / tau)")


def smooth_error_bound(formula: Formula, dt: float, temperature: float, steps: int) -> float:
    """A guaranteed bound on |smooth - exact| robustness at t = 0 for traces of `steps` samples.

    A smooth max or min over n values is within tau * log(n) of the exact one, and max, min
    and their smooth versions are 1-Lipschitz in the sup norm, so the errors add along the
    path: a predicate contributes 0, a negation passes its child's bound on, and an operator
    over n values adds tau * log(n) to the largest of its children's bounds. An n-ary And/Or
    ranges over n values, a window G/F[a,b] over w = (b - a)/dt + 1 samples (unbounded:
    T - a/dt, its largest window), and an until over w outer values each a smooth min of at
    most b/dt + 1 values (unbounded: T), adding tau * (log w + log(b/dt + 1)).

    Args:
        formula: the formula.
        dt: the time between samples.
        temperature: the smooth temperature tau > 0.
        steps: the number of samples T of the traces (it sizes unbounded windows).

    Returns:
        The bound, in the units of the robustness.

    Example:
        >>> from assay.stl import parse, smooth_error_bound
        >>> bound = smooth_error_bound(parse("G[0,1](x > 0) & y > 0"), 0.5, 0.01, 10)
        >>> bool(np.isclose(bound, 0.01 * np.log(3) + 0.01 * np.log(2)))
        True
    """
    formula = _check_formula(formula)
    dt = _check_dt(dt)
    tau = _check_temperature(temperature)
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
        raise ValueError(
            f"steps (the trace's number of samples) must be an int >= 1, got {steps!r}"
        )
    samples = int(steps)
    _check_fits(formula, dt, samples)

    def bound(node: Formula) -> float:
        below = max((bound(child) for child in node.children_of()), default=0.0)
        if isinstance(node, And | Or):
            return below + tau * math.log(len(node.children))
        if isinstance(node, Temporal):
            start, end = _steps(node, dt)
            width = samples - start if end is None else end - start + 1
            added = math.log(width)
            if isinstance(node, Until):
                added += math.log(samples if end is None else end + 1)
            return below + tau * added
        return below

    return bound(formula)
