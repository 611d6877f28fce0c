"""Diagnostics of a GEV fit that a statistician expects (ismev's ``gev.diag``, evd's ``plot.gev``).

Three entry functions, each returning a frozen, JSON-ready value:

* `gev_diagnostics`: the four panels of ``plot.gev`` as data. A probability plot and a quantile
  plot with simulated pointwise envelopes, a return-level plot with a parametric-bootstrap band
  (each simulated sample refitted), and the profile likelihood of the bound's quantile with the
  cut that defines the bound.
* `anderson_darling`: the Anderson-Darling test of held-out maxima against the fitted GEV, fully
  specified (the fit did not see those maxima). It weighs the tails, where a certificate lives,
  more than the KS tests of `assay.certify.soundness` do.
* `block_size_stability`: does the fit survive doubling the block size? Under the GEV the maximum
  of two consecutive blocks is again GEV, with parameters predicted by the one-block fit; a fit
  of the merged maxima that disagrees says that the blocks may be too small for the GEV.

The figures are drawn by `assay.report.diagnostic_figures`. The three live in
`assay.certify.diagnostics_panels`, `assay.certify.diagnostics_anderson_darling` and
`assay.certify.diagnostics_block_size`; this module gathers them.
"""

from assay.certify.diagnostics_anderson_darling import ADTest, anderson_darling
from assay.certify.diagnostics_block_size import Stability, StabilityRow, block_size_stability
from assay.certify.diagnostics_panels import (
    BoundProfile,
    GEVDiagnostics,
    ProbabilityPlot,
    QuantilePlot,
    ReturnLevelPlot,
    gev_diagnostics,
)

__all__ = [
    "ADTest",
    "BoundProfile",
    "GEVDiagnostics",
    "ProbabilityPlot",
    "QuantilePlot",
    "ReturnLevelPlot",
    "Stability",
    "StabilityRow",
    "anderson_darling",
    "block_size_stability",
    "gev_diagnostics",
]
