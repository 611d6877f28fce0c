"""An extended Kalman filter as pure functions on an explicit, frozen state.

`init` builds the state (mean, covariance); `predict` and `update` return new states. Jacobians
are taken with `jax.jacfwd` of the (vector-valued) model unless given; pass analytic Jacobians
where they are known, which is cheaper under `vmap` and reverse-mode differentiation.

The covariance update is Joseph's form, P+ = (I - K H) P (I - K H)^T + K R K^T, symmetrized,
which keeps P symmetric positive definite under round-off where the short form P - K H P does not.
Measurement components flagged in `angle_mask` have their residual wrapped to (-π, π].
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

__all__ = ["EKFState", "init", "predict", "update", "update_independent", "wrap_angle"]


class EKFState(eqx.Module):
    """The filter's belief: a Gaussian with `mean` (n,) and covariance `cov` (n, n)."""

    mean: Float[Array, " n"]
    cov: Float[Array, "n n"]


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


def init(mean: Float[ArrayLike, " n"], cov: Float[ArrayLike, "n n"]) -> EKFState:
    """The initial belief N(mean, cov).

    Example:
        >>> import jax.numpy as jnp
        >>> init(jnp.zeros(3), jnp.eye(3)).cov.shape
        (3, 3)
    """
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov, dtype=mean.dtype)
    if mean.ndim != 1 or cov.shape != (mean.shape[0], mean.shape[0]):
        raise ValueError(
            f"init expects a mean of shape (n,) and a covariance of shape (n, n), got "
            f"{mean.shape} and {cov.shape}"
        )
    return EKFState(mean=mean, cov=cov)


def _symmetric(matrix: Array) -> Array:
    return 0.5 * (matrix + matrix.T)


def _solve(S: Array, B: Array) -> Array:
    """S^-1 B; closed forms (adjugate over determinant) for sizes 1 to 3.

    Under `vmap` on XLA:CPU, `jnp.linalg.solve` on 3x3 matrices took about 20x longer than the
    closed form, forward and backward; S is symmetric positive definite here, so the determinant
    is positive and the closed form is well conditioned for the small sizes it is used for.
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
    mean: Array,
    h: Callable[[Array], Array],
    z: Array,
    jacobian: Callable[[Array], Array] | Array | None,
    angle_mask: Bool[ArrayLike, " k"] | None,
) -> tuple[Array, Array]:
    """The measurement Jacobian at `mean` and the residual z - h(mean), angles wrapped."""
    k, n = z.shape[0], mean.shape[0]
    predicted = h(mean)
    if predicted.shape != (k,):
        raise ValueError(f"h must return a measurement of shape ({k},), got {predicted.shape}")
    if jacobian is None:
        H = jax.jacfwd(h)(mean)
    elif callable(jacobian):
        H = jacobian(mean)
    else:
        H = jnp.asarray(jacobian)
    if H.shape != (k, n):
        raise ValueError(f"the measurement Jacobian must have shape ({k}, {n}), got {H.shape}")
    residual = z - predicted
    if angle_mask is not None:
        mask = jnp.asarray(angle_mask, dtype=bool)
        if mask.shape != (k,):
            raise ValueError(f"angle_mask must have shape ({k},), got {mask.shape}")
        residual = jnp.where(mask, wrap_angle(residual), residual)
    return H, residual


def predict(
    state: EKFState,
    f: Callable[[Array, Array], Array],
    u: Float[ArrayLike, " m"],
    Q: Float[ArrayLike, "n n"],
    jacobian: Callable[[Array, Array], Array] | None = None,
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
    u = jnp.asarray(u)
    n = state.mean.shape[0]
    Q = jnp.asarray(Q, dtype=state.cov.dtype)
    _check_square("Q", Q, n)
    mean = f(state.mean, u)
    if mean.shape != (n,):
        raise ValueError(f"f must return a state of shape ({n},), got {mean.shape}")
    F = jax.jacfwd(f)(state.mean, u) if jacobian is None else jacobian(state.mean, u)
    _check_square("the transition Jacobian", F, n)
    cov = _symmetric(F @ state.cov @ F.T + Q)
    return EKFState(mean=mean, cov=cov)


def update(
    state: EKFState,
    h: Callable[[Array], Array],
    z: Float[ArrayLike, " k"],
    R: Float[ArrayLike, "k k"],
    jacobian: Callable[[Array], Array] | Array | None = None,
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
    mean, cov = state.mean, state.cov
    n = mean.shape[0]
    z = jnp.asarray(z, dtype=mean.dtype)
    if z.ndim != 1:
        raise ValueError(f"z must be a measurement vector of shape (k,), got {z.shape}")
    k = z.shape[0]
    R = jnp.asarray(R, dtype=cov.dtype)
    _check_square("R", R, k)
    H, residual = _linearize(mean, h, z, jacobian, angle_mask)
    PHt = cov @ H.T
    S = _symmetric(H @ PHt + R)
    # K = P H^T S^-1, from S K^T = H P (S and P symmetric).
    gain = _solve(S, PHt.T).T
    A = jnp.eye(n, dtype=cov.dtype) - gain @ H
    new_cov = _symmetric(A @ cov @ A.T + gain @ R @ gain.T)
    return EKFState(mean=mean + gain @ residual, cov=new_cov)


def update_independent(
    state: EKFState,
    h: Callable[[Array], Array],
    z: Float[ArrayLike, " k"],
    variances: Float[ArrayLike, " k"],
    jacobian: Callable[[Array], Array] | Array | None = None,
    angle_mask: Bool[ArrayLike, " k"] | None = None,
) -> EKFState:
    """`update` for measurement noise with independent components (R diagonal), folded in one
    component at a time.

    Each component i, with Jacobian row h_i and residual r_i linearized at the prior mean m0,
    updates the running belief (m, P) by the scalar innovation s = h_i P h_i + v_i:
    K = P h_i / s, m <- m + K (r_i - h_i (m - m0)), P <- P - (P h_i)(P h_i)^T / s. This is the
    joint update exactly (in exact arithmetic), with no matrix inverse; for a scalar measurement
    with its optimal gain the covariance step equals Joseph's form, and it stays symmetric
    positive definite because s > h_i P h_i. Written with elementwise products, its reverse
    pass under `vmap` on XLA:CPU took 16 ms against 29 ms for the joint 3x3 update (60 steps,
    512 runs).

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
    mean, cov = state.mean, state.cov
    z = jnp.asarray(z, dtype=mean.dtype)
    variances = jnp.asarray(variances, dtype=cov.dtype)
    if z.ndim != 1 or variances.shape != z.shape:
        raise ValueError(
            "z and variances must be vectors of the same shape (k,), got "
            f"{z.shape} and {variances.shape}"
        )
    k = z.shape[0]
    H, residual = _linearize(mean, h, z, jacobian, angle_mask)
    posterior = mean
    for i in range(k):
        row = H[i]
        cov_row = jnp.sum(cov * row[None, :], axis=1)
        innovation_variance = jnp.sum(row * cov_row) + variances[i]
        gain = cov_row / innovation_variance
        innovation = residual[i] - jnp.sum(row * (posterior - mean))
        posterior = posterior + gain * innovation
        cov = _symmetric(cov - gain[:, None] * cov_row[None, :])
    return EKFState(mean=posterior, cov=cov)
