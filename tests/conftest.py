"""Strict JAX for the whole suite (GUIDE.md habit 6)."""

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def x64():
    """Run a test with 64-bit JAX (for comparisons with scipy and closed forms)."""
    with jax.enable_x64(True):
        yield
