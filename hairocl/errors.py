"""Errors for bad input and unusable outputs: each names the file and the fault."""

from __future__ import annotations

from pathlib import Path


class PathError(ValueError):
    """Something at a path that hairocl refuses, with the path and the fault."""

    def __init__(self, path: str | Path, fault: str):
        self.path = str(path)
        self.fault = fault
        super().__init__(f"{self.path}: {fault}")


class CaptureError(PathError):
    """A capture (or calibration, or image) that hairocl refuses, with file and fault."""


class ResultError(PathError):
    """A result folder that cannot be used: another capture's, unwritable, or full."""
