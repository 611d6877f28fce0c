"""assay: certifiable robot design optimization."""

__version__ = "0.1.0"
