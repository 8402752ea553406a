"""The OpenCL device the tests run on: PoCL's CPU device unless HAIROCL_TEST_DEVICE names
another (an index or a name substring, as --device takes). Every test that runs a kernel,
the end-to-end runs and the batch host included, uses it (the runtime fixture too)."""

from __future__ import annotations

import os

DEVICE: str = os.environ.get("HAIROCL_TEST_DEVICE", "").strip() or "portable"
