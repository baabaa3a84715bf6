"""Shared fixtures. Taichi is started once per test session, on the CPU, in f64."""

import os

import pytest

import taichi_shrink
from workers import THREADS


@pytest.fixture(scope="session")
def ti_f64():
    """Initialise Taichi (CPU, this worker's share of the cores, f64) for the whole test session."""
    return taichi_shrink.init(arch="cpu", threads=THREADS, precision="f64")


@pytest.fixture(scope="session", autouse=True)
def _quiet_env():
    os.environ.setdefault("TI_LOG_LEVEL", "warn")
    yield
