"""Parents whose block-maximum law is known exactly, and their exact block maxima.

A `Parent` is given by its upper-tail quantile ``s -> F^{-1}(1 - s)``; `PARENTS` names the
bounded, light and heavy tails the coverage studies (`assay.certify.coverage`) run on. Block
maxima are drawn exactly by inversion, ``M = F^{-1}(U^{1/n})``, evaluated through ``log U / n``
so that the tail is accurate for large n (`exact_maxima`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import numpy as np
import scipy.special
import scipy.stats

from assay._types import Key

__all__ = ["PARENTS", "Parent", "exact_maxima"]


@dataclass(frozen=True)
class Parent:
    """A parent distribution given by its upper-tail quantile.

    Attributes:
        name: identifier.
        tail_quantile: ``s -> F^{-1}(1 - s)`` for survival probabilities s in (0, 1],
            vectorised; taking s rather than p keeps the far tail exact.
        xi: the block maxima's limiting GEV shape (for reference).
    """

    name: str
    tail_quantile: Callable[[np.ndarray], np.ndarray]
    xi: float

    def block_maxima(self, log_u: np.ndarray, n: int) -> np.ndarray:
        """Exact block maxima ``F^{-1}(U^{1/n})`` from ``log U`` (U uniform on (0, 1))."""
        return self.tail_quantile(-np.expm1(log_u / n))

    def block_max_quantile(self, p: float, n: int) -> float:
        """True ``p`` quantile of the maximum of n draws: ``F^{-1}(p^{1/n})``."""
        return (
            float(self.tail_quantile(np.asarray(-math.expm1(math.log(p) / n))))
            if p < 1
            else (float(self.tail_quantile(np.asarray(0.0))))
        )


def _gev_tail(xi: float) -> Callable[[np.ndarray], np.ndarray]:
    def q(s: np.ndarray) -> np.ndarray:
        # GEV(0, 1, xi) quantile at p = 1 - s: ((-log p)^(-xi) - 1) / xi.
        with np.errstate(divide="ignore"):
            y = -np.log1p(-s)
            if xi == 0.0:
                return -np.log(y)
            return np.expm1(-xi * np.log(y)) / xi

    return q


def _pareto_tail(s: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return s ** (-1.0 / 3.0)


def _exp_tail(s: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return -np.log(s)


def _power_tail(a: float) -> Callable[[np.ndarray], np.ndarray]:
    """F(x) = 1 - (1 - x)^a on [0, 1]: the density vanishes (a > 1) or diverges (a < 1) at the
    end point 1; block maxima tend to xi = -1/a."""

    def q(s: np.ndarray) -> np.ndarray:
        return 1.0 - s ** (1.0 / a)

    return q


def _saturated_normal_tail(s: np.ndarray) -> np.ndarray:
    """A standard normal metric clipped at its 0.999 quantile: an atom of 1e-3 at the limit
    (a saturated error), so large blocks' maxima sit at the limit with positive probability."""
    limit = -scipy.special.ndtri(1e-3)
    with np.errstate(divide="ignore"):
        return np.minimum(-scipy.special.ndtri(s), limit)


def _lognormal_tail(s: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", over="ignore"):
        return np.exp(-scipy.special.ndtri(s))


def _student_t3_tail(s: np.ndarray) -> np.ndarray:
    return np.asarray(scipy.stats.t.isf(s, 3), dtype=np.float64)


PARENTS: dict[str, Parent] = {
    "uniform": Parent("uniform", lambda s: 1.0 - s, -1.0),
    "power-diverging": Parent("power-diverging", _power_tail(0.5), -2.0),
    "power-linear": Parent("power-linear", _power_tail(2.0), -0.5),
    "power-vanishing": Parent("power-vanishing", _power_tail(5.0), -0.2),
    "saturated-normal": Parent("saturated-normal", _saturated_normal_tail, -math.inf),
    "normal": Parent("normal", lambda s: -scipy.special.ndtri(s), 0.0),
    "exponential": Parent("exponential", _exp_tail, 0.0),
    "lognormal": Parent("lognormal", _lognormal_tail, 0.0),
    "pareto": Parent("pareto", _pareto_tail, 1.0 / 3.0),
    "student-t3": Parent("student-t3", _student_t3_tail, 1.0 / 3.0),
    "gev-0.3": Parent("gev-0.3", _gev_tail(-0.3), -0.3),
    "gev0": Parent("gev0", _gev_tail(0.0), 0.0),
    "gev0.2": Parent("gev0.2", _gev_tail(0.2), 0.2),
    "gev0.5": Parent("gev0.5", _gev_tail(0.5), 0.5),
}
"""Parents with exactly known block maxima. Bounded: uniform (xi = -1) and the power parents
F(x) = 1 - (1 - x)^a (a = 0.5, 2, 5: xi = -2, -0.5, -0.2; the density diverges at the end point
for a < 1), and a normal saturated at its 0.999 quantile (an atom at the limit). Light: normal,
exponential, lognormal (xi = 0, slow to reach it). Heavy: Pareto with tail index 3 (x >= 1),
Student t with 3 degrees of freedom. The gev parents are GEV(0, 1, xi), whose block maxima are
again GEV. `xi` is the limiting shape of block maxima (-inf for the atom)."""


def _repetition_keys(key: Key, repetitions: int) -> jax.Array:
    return jax.vmap(lambda r: jax.random.fold_in(key, r))(np.arange(repetitions))


def exact_maxima(parent: Parent, *, key: Key, repetitions: int, blocks: int, n: int) -> np.ndarray:
    """(repetitions, blocks) exact block maxima of `n` draws; repetition r from fold_in(key, r).

    Example:
        >>> maxima = exact_maxima(PARENTS["uniform"], key=jax.random.key(0), repetitions=2,
        ...                       blocks=3, n=100)
        >>> maxima.shape, bool(np.all((0.9 < maxima) & (maxima < 1.0)))
        ((2, 3), True)
    """
    keys = _repetition_keys(key, repetitions)
    with jax.enable_x64(True):
        u = jax.vmap(
            lambda k: jax.random.uniform(
                k, (blocks,), dtype=np.float64, minval=np.finfo(np.float64).tiny
            )
        )(keys)
        log_u = np.log(np.asarray(u))
    return parent.block_maxima(log_u, n)
