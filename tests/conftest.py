"""Strict JAX for the whole suite (GUIDE.md habit 6), on 8 CPU devices for the sharded tests."""

import os

DEVICES_FLAG = "--xla_force_host_platform_device_count=8"
if DEVICES_FLAG not in os.environ.get("XLA_FLAGS", ""):  # read when JAX first starts its CPU backend
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {DEVICES_FLAG}".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def x64():
    """Run a test with 64-bit JAX (for comparisons with scipy and closed forms)."""
    with jax.enable_x64(True):
        yield


def pytest_collection_modifyitems(config, items):
    """The tests marked ``slow`` first, so that the two workers finish together instead of one
    running a long test alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
