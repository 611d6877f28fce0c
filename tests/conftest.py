"""Shared fixtures; the strict JAX settings live in the repository's root conftest.py."""

import jax
import pytest


@pytest.fixture
def key():
    return jax.random.key(0)
