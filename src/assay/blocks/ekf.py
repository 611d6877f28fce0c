"""An extended Kalman filter as pure functions on an explicit, frozen state.

`init` builds the state (mean, covariance); `predict` and `update` return new states. Jacobians
are taken with `jax.jacfwd` of the (vector-valued) model unless given; pass analytic Jacobians
where they are known, which is cheaper under `vmap` and reverse-mode differentiation.

The covariance update is Joseph's form, P+ = (I - K H) P (I - K H)^T + K R K^T, symmetrized,
which keeps P symmetric positive definite under round-off where the short form P - K H P does not.
Measurement components flagged in `angle_mask` have their residual wrapped to (-π, π].

A belief's mean and covariance are arrays or tuples of scalar entries (`assay.blocks.entries`),
and every function returns the form it was given. For states of up to `_UNROLLED_MAX` entries the
matrix products are written out entry by entry: in the tuple form a batched filter step is then
elementwise arithmetic only, which XLA:CPU fuses and vectorizes over the batch.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from assay.blocks import entries as _entries
from assay.blocks.entries import Matrix, Vector

__all__ = ["EKFState", "init", "predict", "update", "update_independent", "wrap_angle"]


class EKFState(eqx.Module):
    """The filter's belief: a Gaussian with `mean` (n,) and covariance `cov` (n, n), both arrays
    or both tuples of entries."""

    mean: Vector
    cov: Matrix


_UNROLLED_MAX = 4
"""Up to this state size the products are written out entry by entry (also for arrays)."""


def wrap_angle(angle: ArrayLike) -> Array:
    """Angles wrapped to (-π, π].

    Example:
        >>> import jax.numpy as jnp
        >>> float(wrap_angle(jnp.array(3 * jnp.pi / 2)))  # doctest: +ELLIPSIS
        -1.57...
    """
    angle = jnp.asarray(angle)
    # ceil rather than mod: float64 fmod is slow on CPU, and this maps -π to π exactly.
    return angle - 2 * jnp.pi * jnp.ceil((angle - jnp.pi) / (2 * jnp.pi))


def init(mean: Vector | ArrayLike, cov: Matrix | ArrayLike) -> EKFState:
    """The initial belief N(mean, cov), as arrays or as tuples of entries.

    Example:
        >>> import jax.numpy as jnp
        >>> init(jnp.zeros(3), jnp.eye(3)).cov.shape
        (3, 3)
    """
    if _entries.is_entries(mean):
        n = len(mean)
        rows = _entries.matrix(cov, n, n, "the initial covariance")
        entries = _entries.vector(mean, n, "the initial mean")
        return EKFState(mean=tuple(entries), cov=tuple(tuple(row) for row in rows))
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov, dtype=mean.dtype)
    if mean.ndim != 1 or cov.shape != (mean.shape[0], mean.shape[0]):
        raise ValueError(
            f"init expects a mean of shape (n,) and a covariance of shape (n, n), got "
            f"{mean.shape} and {cov.shape}"
        )
    return EKFState(mean=mean, cov=cov)


def _as_arrays(state: EKFState) -> EKFState:
    return EKFState(mean=_entries.as_array(state.mean), cov=_entries.as_array(state.cov))


def _as_entries(state: EKFState) -> EKFState:
    n = _entries.length(state.mean, "the mean")
    return init(tuple(_entries.vector(state.mean, n, "mean")), state.cov)


def _symmetric(matrix: Array) -> Array:
    return 0.5 * (matrix + matrix.T)


def _downdate(P: list[list[Array]], c: list[Array], scale: Array, a: int, b: int) -> Array:
    """Entry (a, b) of P - scale · c c^T."""
    return P[a][b] - c[a] * c[b] * scale


def _symmetric_entries(n: int, entry: Callable[[int, int], Array]) -> list[list[Array]]:
    """The rows of the symmetric matrix whose entries (i, j), i <= j, are `entry(i, j)`."""
    upper = {(i, j): entry(i, j) for i in range(n) for j in range(i, n)}
    return [[upper[min(i, j), max(i, j)] for j in range(n)] for i in range(n)]


def _solve(S: Array, B: Array) -> Array:
    """S^-1 B; closed forms (adjugate over determinant) for sizes 1 to 3.

    Under `vmap` on XLA:CPU, `jnp.linalg.solve` on 3x3 matrices is much slower than the closed
    form, forward and backward (docs/performance.md); S is symmetric positive definite here, so
    the determinant is positive and the closed form is well conditioned for the small sizes it
    is used for.
    """
    k = S.shape[0]
    if k == 1:
        return B / S[0, 0]
    if k == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        adj = jnp.stack([jnp.stack([S[1, 1], -S[0, 1]]), jnp.stack([-S[1, 0], S[0, 0]])])
        return adj @ B / det
    if k == 3:
        a, b, c = S[0, 0], S[0, 1], S[0, 2]
        d, e, f = S[1, 0], S[1, 1], S[1, 2]
        g, h, i = S[2, 0], S[2, 1], S[2, 2]
        cof = jnp.stack(
            [
                jnp.stack([e * i - f * h, c * h - b * i, b * f - c * e]),
                jnp.stack([f * g - d * i, a * i - c * g, c * d - a * f]),
                jnp.stack([d * h - e * g, b * g - a * h, a * e - b * d]),
            ]
        )
        det = a * cof[0, 0] + b * cof[1, 0] + c * cof[2, 0]
        return cof @ B / det
    return jnp.linalg.solve(S, B)


def _check_square(name: str, matrix: Array, n: int) -> None:
    if matrix.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {matrix.shape}")


def _linearize(
    mean: Vector,
    h: Callable[[Vector], Vector],
    z: Vector | ArrayLike,
    jacobian: Callable[[Vector], Matrix] | Matrix | None,
    angle_mask: Bool[ArrayLike, " k"] | None,
) -> tuple[list[list[Array]], list[Array]]:
    """The entries of the measurement Jacobian at `mean` and of the residual z - h(mean), angles
    wrapped."""
    n = _entries.length(mean, "the mean")
    z_entries = _entries.vector(z, _entries.length(z, "z"), "z")
    k = len(z_entries)
    predicted = _entries.vector(h(mean), k, "the measurement h returns")
    if jacobian is None:
        H = jax.jacfwd(h)(mean)
    elif callable(jacobian):
        H = jacobian(mean)
    else:
        H = jacobian
    H_entries = _entries.matrix(H, k, n, "the measurement Jacobian")
    residual = [a - b for a, b in zip(z_entries, predicted, strict=True)]
    if angle_mask is not None:
        if np.shape(angle_mask) != (k,):
            raise ValueError(f"angle_mask must have shape ({k},), got {np.shape(angle_mask)}")
        if isinstance(angle_mask, jax.core.Tracer):
            residual = [jnp.where(angle_mask[i], wrap_angle(r), r) for i, r in enumerate(residual)]
        else:
            mask = np.asarray(angle_mask, dtype=bool)
            residual = [wrap_angle(r) if mask[i] else r for i, r in enumerate(residual)]
    return H_entries, residual


def predict(
    state: EKFState,
    f: Callable[[Vector, Vector], Vector],
    u: Vector,
    Q: Matrix | Float[ArrayLike, "n n"],
    jacobian: Callable[[Vector, Vector], Matrix] | None = None,
) -> EKFState:
    """The prior after one step of the model x' = f(x, u) + w, w ~ N(0, Q).

    Args:
        state: the current belief.
        f: the transition model `f(mean, u) -> next mean` (vector-valued).
        u: the control applied during the step.
        Q: the process-noise covariance.
        jacobian: `jacobian(mean, u) -> ∂f/∂x` (n, n); `jax.jacfwd` of `f` if None.

    Returns:
        The predicted belief: mean f(m, u), covariance F P F^T + Q.

    Example:
        >>> import jax.numpy as jnp
        >>> s = predict(init(jnp.zeros(2), jnp.eye(2)), lambda x, u: x + u, jnp.ones(2), jnp.eye(2))
        >>> s.mean, s.cov[0, 0]
        (Array([1., 1.], dtype=float64), Array(2., dtype=float64))
    """
    n = _entries.length(state.mean, "the mean")
    mean = f(state.mean, u)
    if _entries.length(mean, "the state f returns") != n:
        raise ValueError(f"f must return a state of {n} entries, got {_entries.length(mean, 'f')}")
    F = jax.jacfwd(f)(state.mean, u) if jacobian is None else jacobian(state.mean, u)
    if not _entries.is_entries(state.mean) and n > _UNROLLED_MAX:
        P, F = _entries.as_array(state.cov), _entries.as_array(F)
        Q = jnp.asarray(Q, dtype=P.dtype)
        _check_square("Q", Q, n)
        _check_square("the transition Jacobian", F, n)
        return EKFState(mean=mean, cov=_symmetric(F @ P @ F.T + Q))
    F_ = _entries.matrix(F, n, n, "the transition Jacobian")
    P_ = _entries.matrix(state.cov, n, n, "the covariance")
    Q_ = _entries.matrix(Q, n, n, "Q", jnp.result_type(P_[0][0]))
    FP = [[_entries.dot(F_[i], [P_[m][j] for m in range(n)]) for j in range(n)] for i in range(n)]
    cov = _symmetric_entries(n, lambda i, j: _entries.dot(FP[i], F_[j]) + Q_[i][j])
    return EKFState(mean=mean, cov=_entries.pack_matrix(state.mean, cov))


def update(
    state: EKFState,
    h: Callable[[Vector], Vector],
    z: Vector | Float[ArrayLike, " k"],
    R: Float[ArrayLike, "k k"],
    jacobian: Callable[[Vector], Matrix] | Matrix | None = None,
    angle_mask: Bool[ArrayLike, " k"] | None = None,
) -> EKFState:
    """The posterior after observing z = h(x) + v, v ~ N(0, R).

    Args:
        state: the prior belief.
        h: the measurement model `h(mean) -> predicted measurement` (k,).
        z: the measurement.
        R: the measurement-noise covariance (k, k).
        jacobian: ∂h/∂x (k, n), as a function of the mean or as an array already evaluated;
            `jax.jacfwd` of `h` if None.
        angle_mask: True for measurement components that are angles; their residuals z - h(m)
            are wrapped to (-π, π]. None wraps nothing.

    Returns:
        The updated belief, with the Joseph-form covariance (symmetric).

    Example:
        >>> import jax.numpy as jnp
        >>> s = update(init(jnp.zeros(1), jnp.eye(1)), lambda x: x, jnp.ones(1), jnp.eye(1))
        >>> s.mean, s.cov
        (Array([0.5], dtype=float64), Array([[0.5]], dtype=float64))
    """
    if _entries.is_entries(state.mean):
        return _as_entries(_joint_update(_as_arrays(state), h, z, R, jacobian, angle_mask, True))
    return _joint_update(state, h, z, R, jacobian, angle_mask, False)


def _joint_update(
    state: EKFState,
    h: Callable[[Vector], Vector],
    z: Vector | ArrayLike,
    R: ArrayLike,
    jacobian: Callable[[Vector], Matrix] | Matrix | None,
    angle_mask: Bool[ArrayLike, " k"] | None,
    entries_model: bool,
) -> EKFState:
    """`update` on an array belief; `entries_model`: h and jacobian take and return tuples."""
    mean, cov = _entries.as_array(state.mean), _entries.as_array(state.cov)
    n = mean.shape[0]
    model_mean: Vector = tuple(_entries.vector(mean, n, "mean")) if entries_model else mean
    measured = jnp.stack(_entries.vector(z, _entries.length(z, "z"), "z")).astype(mean.dtype)
    k = measured.shape[0]
    R = jnp.asarray(R, dtype=cov.dtype)
    _check_square("R", R, k)
    H_entries, residual_entries = _linearize(model_mean, h, measured, jacobian, angle_mask)
    H = _entries.as_array(_entries.pack_matrix(mean, H_entries))
    residual = jnp.stack(residual_entries)
    PHt = cov @ H.T
    S = _symmetric(H @ PHt + R)
    # K = P H^T S^-1, from S K^T = H P (S and P symmetric).
    gain = _solve(S, PHt.T).T
    A = jnp.eye(n, dtype=cov.dtype) - gain @ H
    new_cov = _symmetric(A @ cov @ A.T + gain @ R @ gain.T)
    return EKFState(mean=mean + gain @ residual, cov=new_cov)


def update_independent(
    state: EKFState,
    h: Callable[[Vector], Vector],
    z: Vector | Float[ArrayLike, " k"],
    variances: Vector | Float[ArrayLike, " k"],
    jacobian: Callable[[Vector], Matrix] | Matrix | None = None,
    angle_mask: Bool[ArrayLike, " k"] | None = None,
) -> EKFState:
    """`update` for measurement noise with independent components (R diagonal), folded in one
    component at a time.

    Each component i, with Jacobian row h_i and residual r_i linearized at the prior mean m0,
    updates the running belief (m, P) by the scalar innovation s = h_i P h_i + v_i:
    K = P h_i / s, m <- m + K (r_i - h_i (m - m0)), P <- P - (P h_i)(P h_i)^T / s. This is the
    joint update exactly (in exact arithmetic), with no matrix inverse; for a scalar measurement
    with its optimal gain the covariance step equals Joseph's form, and it stays symmetric
    positive definite because s > h_i P h_i. Written out entry by entry, its reverse pass under
    `vmap` on XLA:CPU is faster than the joint 3x3 update's (docs/performance.md).
    Every state size takes this entry-by-entry form; it costs O(k n^2) traced operations.

    Args:
        state: the prior belief.
        h: the measurement model `h(mean) -> predicted measurement` (k,).
        z: the measurement.
        variances: each component's noise variance (the diagonal of R), all > 0.
        jacobian: ∂h/∂x (k, n), a function of the mean or an array; `jax.jacfwd` of `h` if None.
        angle_mask: True for components that are angles; their residuals are wrapped.

    Returns:
        The updated belief.

    Example:
        >>> import jax.numpy as jnp
        >>> prior = init(jnp.zeros(2), jnp.eye(2))
        >>> update_independent(prior, lambda x: x, jnp.ones(2), jnp.ones(2)).mean
        Array([0.5, 0.5], dtype=float64)
    """
    mean = state.mean
    n = _entries.length(mean, "the mean")
    k = _entries.length(z, "z")
    if _entries.length(variances, "variances") != k:
        raise ValueError(
            "z and variances must be vectors of the same shape (k,), got "
            f"{k} and {_entries.length(variances, 'variances')} entries"
        )
    H, residual = _linearize(mean, h, z, jacobian, angle_mask)
    P = _entries.matrix(state.cov, n, n, "the covariance")
    dtype = jnp.result_type(P[0][0])
    variance_entries = _entries.vector(variances, k, "variances", dtype)
    prior = _entries.vector(mean, n, "the mean")
    posterior = list(prior)
    for i in range(k):
        row = H[i]
        cov_row = [_entries.dot(P[j], row) for j in range(n)]
        innovation_variance = _entries.dot(row, cov_row) + variance_entries[i]
        shift = [a - b for a, b in zip(posterior, prior, strict=True)]
        scaled = (residual[i] - _entries.dot(row, shift)) / innovation_variance
        posterior = [m + c * scaled for m, c in zip(posterior, cov_row, strict=True)]
        inverse = 1.0 / innovation_variance
        P = _symmetric_entries(n, functools.partial(_downdate, P, cov_row, inverse))
    return EKFState(mean=_entries.pack(mean, posterior), cov=_entries.pack_matrix(mean, P))
