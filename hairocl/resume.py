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
from .io import TEMP_MARK, atomic_write_bytes, save_npz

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


LOCK_FILE = ".hairocl-lock"   # OUT/stages/.hairocl-lock: held by the run using OUT


def made_from(out: str | Path, capture: Capture) -> str | None:
    """None when OUT's results were made from this capture (or OUT does not say); else the
    capture OUT names (its stages/run.json), for a warning."""
    run = Path(out) / "stages" / RUN_FILE
    try:
        theirs = json.loads(run.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(theirs, dict) or theirs.get("capture_identity") in (None,
                                                                            capture_identity(capture)):
        return None
    return str(theirs.get("capture", "another capture"))


def _refuse_inside_capture(out: Path, capture: Path) -> None:
    """OUT must not be the capture folder or lie inside it (results would mix with inputs,
    and the capture's hash would change with every run)."""
    o, c = out.resolve(), capture.resolve()
    if o == c or c in o.parents:
        raise ResultError(out, f"is {'the capture folder' if o == c else 'inside the capture'} "
                               f"{c}; write results elsewhere")


class ResultFolder:
    """OUT: claimed for one capture, checked writable, locked against a second run, with a
    hash-stamped stage cache.

    ``lock``: hold OUT for this process (the batch host's tasks, which share one OUT by
    design, pass False and leave the sweep to the run that holds it). ``force``: OUT may
    hold another capture's results; they are replaced only when ``commit`` is called after
    a successful run (their stages cannot be mistaken for this capture's: stamps differ).
    """

    def __init__(self, out: str | Path, capture: Capture, force: bool = False,
                 lock: bool = True):
        self.out = Path(out)
        self.stages = self.out / "stages"
        self.identity = capture_identity(capture)
        self._pending: dict | None = None
        self._used: set[str] = set()          # stage files this run wrote or reused
        self._lock_fd: int | None = None
        if self.out.exists() and not self.out.is_dir():
            raise ResultError(self.out, "exists and is not a folder")
        _refuse_inside_capture(self.out, Path(capture.path))
        try:
            self.stages.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ResultError(exc.filename or self.out, f"cannot create ({exc.strerror})") from None
        self._check_writable(self.out)
        self._check_writable(self.stages)
        if lock:
            self._lock()
        self._claim(capture, force)
        if lock:
            self.sweep()

    def _check_writable(self, where: Path) -> None:
        probe = where / f".write-test.{os.getpid()}{TEMP_MARK}probe"
        try:
            probe.write_bytes(b"x")
            probe.unlink()
        except OSError as exc:
            raise ResultError(where, f"not writable ({exc.strerror})") from None

    def _lock(self) -> None:
        """One run per OUT: an advisory lock on OUT/stages/.hairocl-lock holding our pid."""
        try:
            import fcntl
        except ImportError:       # pragma: no cover - no POSIX locks here
            return
        path = self.stages / LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                pid = os.read(fd, 32).decode().strip() or "unknown"
            finally:
                os.close(fd)
            raise ResultError(self.out, f"is in use by process {pid} (another hairocl run "
                                        f"writes there; wait for it or choose another OUT)"
                              ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def __del__(self) -> None:
        self.release()

    def release(self) -> None:
        """Give up the lock (also at exit: the OS drops it with the process)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _claim(self, capture: Capture, force: bool) -> None:
        run = self.stages / RUN_FILE
        mine = {"capture_identity": self.identity, "capture": str(Path(capture.path).resolve())}
        if run.is_file():
            try:
                theirs = json.loads(run.read_text())
            except (OSError, ValueError):
                theirs = {}
            if theirs.get("capture_identity") != self.identity:
                if not force:
                    raise ResultError(self.out, f"holds the results of another capture "
                                                f"({theirs.get('capture', 'unknown')}); choose "
                                                f"another OUT or pass --force to replace them")
                self._pending = mine              # replaced on success only (commit)
                return
        elif (self.out / "strands.npz").exists():
            if not force:
                raise ResultError(self.out, "holds strands.npz from an unknown run; choose "
                                            "another OUT or pass --force to replace it")
            self._pending = mine
            return
        atomic_write_bytes(run, (json.dumps(mine, indent=1) + "\n").encode())

    @property
    def replacing(self) -> bool:
        """Whether OUT still holds another run's results that this run will replace."""
        return self._pending is not None

    def commit(self) -> None:
        """After a successful run under --force: OUT now belongs to this capture, and the
        stage files this run neither wrote nor reused (the other capture's) go."""
        if self._pending is None:
            return
        for p in self.stages.glob("*.npz"):
            if p.name not in self._used:
                p.unlink()
        atomic_write_bytes(self.stages / RUN_FILE,
                           (json.dumps(self._pending, indent=1) + "\n").encode())
        self._pending = None

    def sweep(self) -> list[Path]:
        """Remove the temporaries a killed run left: only names hairocl makes (TEMP_MARK),
        never a user's own hidden files."""
        gone = []
        for p in self.out.rglob(f".*{TEMP_MARK}*"):
            if p.is_file():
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
                arrays = {k: z[k] for k in z.files if k != "_stamp"}
            self._used.add(p.name)
            return arrays
        except (OSError, ValueError, zipfile.BadZipFile):
            return None                      # unreadable: recompute, the rename makes it rare

    def save(self, stage: str, stamp: str, arrays: dict[str, Any]) -> Path:
        """Write a stage's arrays with its stamp (stored, not deflated: float fields barely shrink)."""
        data = dict(arrays)
        data["_stamp"] = np.array(stamp)
        self._used.add(self.path(stage).name)
        return save_npz(self.path(stage), compresslevel=0, **data)

    def drop(self, stage: str) -> None:
        p = self.path(stage)
        if p.exists():
            p.unlink()
