"""Shared fixtures; the strict JAX settings live in the repository's root conftest.py."""

import os
import textwrap

import jax
import pytest

TARGET_PROBLEM = textwrap.dedent(
    """
    import jax.numpy as jnp
    import numpyro.distributions as dist
    import assay

    def make(target=3.0):
        return assay.DesignProblem(
            jnp.array([0.0]),
            exogenous={"target": dist.Normal(target, 0.1)},
            simulate=lambda theta, phi: theta[0] - phi["target"],
            cost=lambda error: error**2,
        )
    """
)


TOY_WITH_RUNS = textwrap.dedent(
    """
    from matplotlib.figure import Figure

    from assay.cases import Case, toy


    def make():
        return toy.problem()


    def run_figure(problem, design, exogenous):
        figure = Figure(figsize=(3, 2))
        figure.add_subplot().plot(exogenous["noise"])
        return figure


    CASE = Case(make, run_figure=run_figure)
    """
)


@pytest.fixture
def toy_with_runs(tmp_path):
    """The toy case with a `run_figure` hook that draws a run's noise, as a file; returns its
    `path:make` case name."""
    path = tmp_path / "toy_with_runs.py"
    path.write_text(TOY_WITH_RUNS)
    return f"{path}:make"


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture(autouse=True)
def _xla_flags_as_they_were(monkeypatch):
    """`assay.cli.main` sets `XLA_FLAGS` for the JAX it is about to start; called in-process
    (JAX has started) the setting does nothing, and it must not outlive the test: the Ray
    fixture checks at the end of the session that the environment is as it found it."""
    # setenv records the value to restore (or its absence); delenv then starts the test as
    # it was, whichever it was.
    original = os.environ.get("XLA_FLAGS")
    monkeypatch.setenv("XLA_FLAGS", "")
    if original is None:
        monkeypatch.delenv("XLA_FLAGS")
    else:
        monkeypatch.setenv("XLA_FLAGS", original)


@pytest.fixture
def target_problem(tmp_path):
    """Writes a problem file whose one design value should reach `make(target=...)`'s target;
    `extra` source (a figures hook, say) is appended. Returns the file's path."""

    def write(extra: str = ""):
        path = tmp_path / "target_problem.py"
        path.write_text(TARGET_PROBLEM + textwrap.dedent(extra))
        return path

    return write
