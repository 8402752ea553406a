"""Shared fixtures: a small synthetic capture (made once) and the PoCL runtime."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

import pytest

import hairocl


def shared_once(tmp_path_factory, name: str, make) -> Path:
    """make(folder) once per test run, even when pytest-xdist splits the run over several
    processes (the first to take the lock makes it; the others wait, then read it)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return make(tmp_path_factory.mktemp(name) / name)
    root = tmp_path_factory.getbasetemp().parent          # one folder for all the workers
    out, done = root / name / name, root / name / "done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(root / name, ignore_errors=True)   # a worker that died half-way
            make(out)
            done.touch()
    return out


@pytest.fixture(scope="session")
def small_capture_dir(tmp_path_factory) -> Path:
    """The small preset, written once per test run (read-only by convention)."""
    return shared_once(tmp_path_factory, "capture",
                       lambda out: hairocl.synth.make_capture(out, "small", progress=False))


@pytest.fixture
def capture_copy(small_capture_dir, tmp_path) -> Path:
    """A private copy of the small capture that a test may break."""
    dst = tmp_path / "capture"
    shutil.copytree(small_capture_dir, dst)
    return dst


@pytest.fixture(scope="session")
def runtime():
    """PoCL's CPU device unless PYOPENCL_CTX or HAIROCL_TEST_DEVICE says otherwise."""
    choice = os.environ.get("HAIROCL_TEST_DEVICE")
    if choice is None and not os.environ.get("PYOPENCL_CTX"):
        choice = "portable"
    return hairocl.get_runtime(choice)
