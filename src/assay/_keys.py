"""The random streams of a run: each stage draws from its own key, folded into the seed's key.

`assay run`, `assay optimize`, `assay sweep` and `assay ablate` optimize with the same key for
the same seed, so their optimizations of one problem start from the same sample set.
"""

from __future__ import annotations

import jax

OPTIMIZE, CERTIFY, FIT, FIGURES, SENSITIVITY = 0, 1, 2, 3, 4


def optimization_key(seed: int) -> jax.Array:
    """The key a run with this seed draws its optimization sample set from.

    Example:
        >>> optimization_key(0).shape
        ()
    """
    return jax.random.fold_in(jax.random.key(seed), OPTIMIZE)
