"""How tight a 97%/97% bound of block maxima can be at all: a known-shape oracle.

The coverage battery's tightness target (median bound / true quantile at most 1.10 on GEV
parents) is checked here against what no method can beat without knowing more than the data:
an oracle that knows the GEV's shape exactly and estimates only location and scale by maximum
likelihood (SciPy's `genextreme.fit` with the shape fixed) has an exactly pivotal
`(q_hat - q) / sigma_hat`, so its bound `q_hat - t * sigma_hat`, with `t` the pivot's
1 - confidence quantile (simulated), covers at exactly `confidence`. Its median bound / truth is
a floor for any sound bound that must also learn the shape.

Run: `python -m benchmarks.tightness_oracle` (a few minutes on 2 cores; seed fixed), which
prints the table docs/soundness.md quotes, for the battery's GEV parents at each block size and
block count.
"""

import math

import numpy as np
import scipy.stats

from assay.certify.coverage import PARENTS

CONTENT = 0.97
CONFIDENCE = 0.97
SHAPES = (0.0, 0.2, 0.5)
BLOCKS = (100, 200, 1000)
BLOCK_SIZES = (10, 100, 1000)
REPETITIONS = 400
SEED = 0


def _quantile_estimate(maxima: np.ndarray, c: float, z: float) -> tuple[float, float]:
    """The known-shape fit's `content` quantile and scale (SciPy's shape `c` is -xi)."""
    _, loc, scale = scipy.stats.genextreme.fit(maxima, f0=c)
    return loc + scale * z, scale


def oracle_median_bound(xi: float, blocks: int, rng: np.random.Generator) -> float:
    """The known-shape oracle's median bound on GEV(0, 1, xi) maxima (its truth: the quantile)."""
    c = -xi
    z = float(scipy.stats.genextreme.ppf(CONTENT, c))

    def estimates() -> tuple[float, float]:
        maxima = scipy.stats.genextreme.rvs(c, size=blocks, random_state=rng)
        return _quantile_estimate(maxima, c, z)

    pivots = [(q - z) / scale for q, scale in (estimates() for _ in range(REPETITIONS))]
    t = float(np.quantile(pivots, 1.0 - CONFIDENCE))
    return float(
        np.median([q - t * scale for q, scale in (estimates() for _ in range(REPETITIONS))])
    )


def main() -> None:
    """Print the oracle's median bound / truth for each GEV parent of the battery.

    A parent gevX draws GEV(0, 1, xi) runs; a block of n runs has its maximum GEV(mu_n,
    sigma_n, xi) with sigma_n = n^xi and mu_n = (n^xi - 1) / xi (log n for xi = 0). The
    known-shape fit is location-scale equivariant, so its bound on such maxima is mu_n +
    sigma_n times its bound on standard ones: one simulation per shape and block count serves
    every block size.
    """
    rng = np.random.default_rng(SEED)
    print("| parent | block size | blocks | known-shape oracle: median bound / truth |")
    print("|---|---|---|---|")
    for xi in SHAPES:
        parent = PARENTS[f"gev{xi:g}"]
        for blocks in BLOCKS:
            bound = oracle_median_bound(xi, blocks, rng)
            for size in BLOCK_SIZES:
                scale = size**xi
                location = math.log(size) if xi == 0.0 else (scale - 1.0) / xi
                ratio = (location + scale * bound) / parent.block_max_quantile(CONTENT, size)
                print(f"| {parent.name} | {size:,} | {blocks:,} | {ratio:.3f} |", flush=True)


if __name__ == "__main__":
    main()
