"""Certificates from extreme-value statistics: block maxima, GEV fits, bounds, soundness."""

from assay.certify.certificate import RULES, Certificate, certify, sensitivity
from assay.certify.coverage import PARENTS, CoverageResult, coverage_study
from assay.certify.fit_methods import MLE, Bayes
from assay.certify.gev import GEVFit, fit_gev
from assay.certify.gev_distribution import (
    gev_cdf,
    gev_endpoint,
    gev_logpdf,
    gev_quantile,
    gev_sample,
)
from assay.certify.sampling import BlockMaxima, block_maxima, slope_maxima
from assay.certify.soundness import Soundness, ks_soundness

__all__ = [
    "MLE",
    "PARENTS",
    "RULES",
    "Bayes",
    "BlockMaxima",
    "Certificate",
    "CoverageResult",
    "GEVFit",
    "Soundness",
    "block_maxima",
    "certify",
    "coverage_study",
    "fit_gev",
    "gev_cdf",
    "gev_endpoint",
    "gev_logpdf",
    "gev_quantile",
    "gev_sample",
    "ks_soundness",
    "sensitivity",
    "slope_maxima",
]
