"""The one error type for bad input: it names the file and the fault."""

from __future__ import annotations

from pathlib import Path


class CaptureError(ValueError):
    """A capture (or calibration, or image) that hairocl refuses, with file and fault."""

    def __init__(self, path: str | Path, fault: str):
        self.path = str(path)
        self.fault = fault
        super().__init__(f"{self.path}: {fault}")
