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
