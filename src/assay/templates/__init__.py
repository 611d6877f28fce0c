"""Starter files that `assay.new` writes (`assay new NAME`); each is a runnable module."""
