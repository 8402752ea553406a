"""Shared fixtures: a small synthetic capture (made once) and the PoCL runtime."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import hairocl


@pytest.fixture(scope="session")
def small_capture_dir(tmp_path_factory) -> Path:
    """The small preset, written once per test session (read-only by convention)."""
    out = tmp_path_factory.mktemp("small") / "capture"
    return hairocl.synth.make_capture(out, "small", progress=False)


@pytest.fixture
def capture_copy(small_capture_dir, tmp_path) -> Path:
    """A private copy of the small capture that a test may break."""
    dst = tmp_path / "capture"
    shutil.copytree(small_capture_dir, dst)
    return dst


@pytest.fixture(scope="session")
def runtime():
    """PoCL's CPU device unless PYOPENCL_CTX or HAIROCL_TEST_DEVICE says otherwise."""
    import os
    choice = os.environ.get("HAIROCL_TEST_DEVICE")
    if choice is None and not os.environ.get("PYOPENCL_CTX"):
        choice = "portable"
    return hairocl.get_runtime(choice)
