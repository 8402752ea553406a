"""Resumable result folders: every stage's output stamped with the hash of what made it.

A stage's hash covers the capture's inputs (calibration, frame list, the bytes of every
image, mask and scalp file, capture.toml's settings), the parameters of that stage and
of the stages before it, and the code (hairocl's Python and kernel sources). A second
run on the same OUT loads each stage whose stamp matches and recomputes the first one
that does not, and everything after it. Files go to a temporary name and are renamed,
so a killed run leaves whole files or none; its stale temporaries are swept next time.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .capture import Capture
from .config import Config
from .errors import ResultError
from .io import atomic_write_bytes, save_npz

STAGES = ("maps", "volume", "roots", "growth")
PARTIAL = "growth.partial"
RUN_FILE = "run.json"          # OUT/stages/run.json: which capture this folder belongs to
# the parameter sections each stage depends on (its own and those of the stages feeding it)
STAGE_SECTIONS = {"maps": ("segment", "orientation"),
                  "volume": ("segment", "orientation", "volume"),
                  "roots": ("segment", "orientation", "volume", "roots", "growth"),
                  "growth": ("segment", "orientation", "volume", "roots", "growth")}


def _digest_file(h, path: Path) -> None:
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)


OUTPUT_ONLY = {"cli.py", "export.py", "preview.py", "evaluate.py", "accuracy.py"}


def code_version() -> str:
    """A hash of the sources that make stage outputs (hairocl's stage modules and kernels;
    not the writers, previews, measures or CLI): new code never reuses old stages."""
    from .device import kernel_dir
    h = hashlib.sha256()
    here = Path(__file__).parent
    for p in sorted(here.glob("*.py")) + sorted(Path(kernel_dir()).glob("*.[ch]*")):
        if p.name in OUTPUT_ONLY:
            continue
        h.update(p.name.encode())
        _digest_file(h, p)
    return h.hexdigest()[:16]


def capture_identity(capture: Capture) -> str:
    """Which capture this is: its name, its cameras' names and calibration, its frame numbers.
    (Its images may change, as when a view is re-exported: that redoes stages, not refuses.)"""
    h = hashlib.sha256(capture.name.encode())
    for c in capture.cameras:
        h.update(c.name.encode())
        for a in (c.K, c.dist, c.R, c.t):
            h.update(np.round(np.asarray(a, np.float64), 9).tobytes())
        h.update(np.array([c.width, c.height], np.int64).tobytes())
    h.update(np.asarray(capture.frames, np.int64).tobytes())
    return h.hexdigest()[:16]


def capture_inputs(capture: Capture) -> str:
    """A hash of everything a reconstruction reads from the capture."""
    h = hashlib.sha256(capture_identity(capture).encode())
    files: list[Path] = []
    if capture.image_paths is not None:
        files += [p for row in capture.image_paths for p in row]
    if capture.videos is not None:
        files += [v.path for v in capture.videos]
    if capture.mask_paths is not None:
        files += [p for row in capture.mask_paths for p in row]
    files.append(capture.scalp_path)
    for p in files:
        h.update(Path(p).name.encode())
        _digest_file(h, Path(p))
    h.update(json.dumps(capture.settings, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def stage_hashes(capture: Capture, config: Config, code: str | None = None) -> dict[str, str]:
    """The hash each stage's output must carry to be reused."""
    base = capture_inputs(capture) + (code or code_version())
    cfg = config.to_dict()
    out = {}
    for s in STAGES:
        blob = json.dumps([base, s, {k: cfg[k] for k in STAGE_SECTIONS[s]}], sort_keys=True)
        out[s] = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return out


class ResultFolder:
    """OUT: claimed for one capture, checked writable, with a hash-stamped stage cache."""

    def __init__(self, out: str | Path, capture: Capture, force: bool = False):
        self.out = Path(out)
        self.stages = self.out / "stages"
        self.identity = capture_identity(capture)
        if self.out.exists() and not self.out.is_dir():
            raise ResultError(self.out, "exists and is not a folder")
        try:
            self.stages.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ResultError(exc.filename or self.out, f"cannot create ({exc.strerror})") from None
        self._check_writable()
        self._claim(capture, force)
        self.sweep()

    def _check_writable(self) -> None:
        probe = self.stages / f".write-test.{os.getpid()}.tmp"
        try:
            probe.write_bytes(b"x")
            probe.unlink()
        except OSError as exc:
            raise ResultError(self.out, f"not writable ({exc.strerror})") from None

    def _claim(self, capture: Capture, force: bool) -> None:
        run = self.stages / RUN_FILE
        mine = {"capture_identity": self.identity, "capture": str(Path(capture.path).resolve())}
        if run.is_file():
            try:
                theirs = json.loads(run.read_text())
            except (OSError, ValueError):
                theirs = {}
            if theirs.get("capture_identity") != self.identity and not force:
                raise ResultError(self.out, f"holds the results of another capture "
                                            f"({theirs.get('capture', 'unknown')}); choose another "
                                            f"OUT or pass --force to replace them")
        elif (self.out / "strands.npz").exists() and not force:
            raise ResultError(self.out, "holds strands.npz from an unknown run; choose another "
                                        "OUT or pass --force to replace it")
        if force and run.is_file():
            for p in self.stages.glob("*.npz"):
                p.unlink()
        atomic_write_bytes(run, (json.dumps(mine, indent=1) + "\n").encode())

    def sweep(self) -> list[Path]:
        """Remove temporaries a killed run left (.NAME.XXXX.tmp and the like)."""
        gone = []
        for p in self.out.rglob(".*.*"):
            if p.is_file() and (p.suffix in (".tmp", ".usdc", ".exr") and p.name.startswith(".")):
                p.unlink()
                gone.append(p)
        return gone

    def path(self, stage: str) -> Path:
        return self.stages / f"{stage}.npz"

    def load(self, stage: str, stamp: str) -> dict[str, np.ndarray] | None:
        """The stage's arrays if they carry this stamp, else None."""
        p = self.path(stage)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                if "_stamp" not in z.files or str(z["_stamp"]) != stamp:
                    return None
                return {k: z[k] for k in z.files if k != "_stamp"}
        except (OSError, ValueError, zipfile.BadZipFile):
            return None                      # unreadable: recompute, the rename makes it rare

    def save(self, stage: str, stamp: str, arrays: dict[str, Any]) -> Path:
        """Write a stage's arrays with its stamp (stored, not deflated: float fields barely shrink)."""
        data = dict(arrays)
        data["_stamp"] = np.array(stamp)
        return save_npz(self.path(stage), compresslevel=0, **data)

    def drop(self, stage: str) -> None:
        p = self.path(stage)
        if p.exists():
            p.unlink()
