"""One capture's reconstruction as public steps: prepare, grow, merge, finish, write.

``hairocl.reconstruct`` runs them in order. The batch host composes the same steps to
spread one capture over workers: one prepares (maps, volume, roots, flow), several grow
ranges of the roots, the host merges the ranges in root order and finishes. Every step
reads and writes the result folder's hash-stamped stages, so a step that dies part way
is run again and picks up what it left.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .capture import Capture
from .config import Config
from .device import get_runtime
from .memory import check_fits
from .roots import Roots
from .strands import Strands, growth_machinery
from .volume import Volume


class StageCache:
    """Load-or-compute for each stage, through a ResultFolder when there is one: once a
    stage is recomputed, every later one is too."""

    def __init__(self, folder, hashes: dict, log=lambda m: None):
        self.folder, self.hashes, self.log = folder, hashes, log
        self.stale = False
        self.reused: list[str] = []

    def get(self, stage: str):
        """The stage's arrays if its stamp matches (and no earlier stage was redone)."""
        if self.folder is None or self.stale:
            return None
        a = self.folder.load(stage, self.hashes[stage])
        if a is None:
            self.stale = True
        else:
            self.reused.append(stage)
            self.log(f"{stage}: reusing {self.folder.path(stage)}")
        return a

    def put(self, stage: str, arrays: dict, keep: bool) -> None:
        if self.folder is not None and keep:
            self.folder.save(stage, self.hashes[stage], arrays)


@dataclass
class Prepared:
    """What growth reads: the maps, the volume, the roots and (with E_F) the flow."""

    labels: np.ndarray        # [C, F, H, W] segmentation
    theta: np.ndarray         # [F, C, H, W] orientation
    confidence: np.ndarray    # [F, C, H, W]
    volume: Volume
    roots: Roots
    flow: np.ndarray | None = None


@dataclass
class Growth:
    """Grown hairs: positions [R, F, P, 3], point counts [R], stop codes [R] (STOP_REASONS)."""

    positions: np.ndarray
    count: np.ndarray
    stop: np.ndarray
    seconds: dict = field(default_factory=dict)


def range_stage(lo: int, hi: int) -> str:
    """The stage file that holds the growth of roots lo..hi-1."""
    return f"growth.{lo}-{hi}"


class Pipeline:
    """The steps of one reconstruction of ``capture`` (see the module docstring).

    Parameters are checked, against the capture and the machine's memory too, before any
    step runs. ``out``: the result folder (None: nothing written or reused); ``lock``:
    hold OUT against other runs (the batch host's workers share one OUT and pass False);
    ``force``: replace another capture's results there, once ``write`` succeeds.
    """

    def __init__(self, capture: Capture, config: Config | None = None, device=None,
                 out: str | Path | None = None, force: bool = False, progress: bool = False,
                 lock: bool = True):
        from .reconstruct import check_against_capture
        from .resume import ResultFolder, stage_hashes
        self.capture = capture
        self.config = (config or Config()).validate()
        check_against_capture(self.config, capture)
        check_fits(capture, self.config)
        self._device, self._rt = device, None
        self.progress = progress
        self.folder = ResultFolder(out, capture, force, lock=lock) if out is not None else None
        self.hashes = stage_hashes(capture, self.config) if self.folder is not None else {}
        self.log = (lambda m: print(m, file=sys.stderr)) if progress else (lambda m: None)
        self.cache = StageCache(self.folder, self.hashes, self.log)
        self.seconds: dict[str, float] = {}
        self._roots: Roots | None = None

    # -- steps ---------------------------------------------------------------------------
    def prepare(self) -> Prepared:
        """Maps, volume, roots and flow, each loaded when its stamp matches, else computed."""
        from .reconstruct import flow_stage, prepare
        labels, theta, conf, volume, r = prepare(self.capture, self.config, self.rt,
                                                 self.cache, self.seconds, self.progress)
        flow = flow_stage(self.capture, self.config, self.folder, self.hashes, self.seconds,
                          self.progress, self.log)
        return Prepared(labels, theta, conf, volume, r, flow)

    def prepared(self) -> Prepared:
        """A prepared capture from OUT's stages only (a worker's grow step): RuntimeError
        when a stage is missing or stale (the capture or its parameters changed)."""
        from .reconstruct import flow_stage
        f = self._folder("prepared")
        a = {name: f.load(name, self.hashes[name]) for name in ("maps", "volume", "roots")}
        missing = [name for name, v in a.items() if v is None]
        if missing:
            raise RuntimeError(f"{f.path(missing[0])}: missing or stale (the capture or its "
                               f"parameters changed since it was prepared)")
        m = a["maps"]
        return Prepared(m["labels"], m["theta"], m["confidence"],
                        Volume.from_arrays(a["volume"], self.capture.cameras),
                        Roots(**a["roots"]),
                        flow_stage(self.capture, self.config, f, self.hashes, {}))

    def grow(self, p: Prepared, lo: int = 0, hi: int | None = None) -> Growth:
        """Grow roots lo..hi-1 (all by default), checkpointed and resumed through OUT. All
        roots make the growth stage (the seeded hairs after them, growth.seed_spacing); a
        range makes its own stage file (range_stage)."""
        from .reconstruct import grow_stage
        from .resume import PARTIAL
        n = len(p.roots)
        hi = n if hi is None else hi
        t0 = time.perf_counter()
        if lo == 0 and hi == n:
            a = self.cache.get("growth")
            if a is None:
                machinery = growth_machinery(p.volume, p.theta, p.confidence, self.config,
                                             self.rt, p.flow)
                pos, count, stop = grow_stage(p.volume, p.roots, p.theta, p.confidence,
                                              self.config, self.rt, self.folder,
                                              self.hashes.get("growth", ""), self.progress,
                                              self.log, PARTIAL, p.labels, p.flow, machinery)
                pos, count, stop = self._seeded(p, pos, count, stop, machinery)
                self.cache.put("growth", {"positions": pos, "count": count, "stop": stop},
                               self.config.run.keep_stages)
                if self.folder is not None:
                    self.folder.drop(PARTIAL)
            else:
                pos, count, stop = a["positions"], a["count"], a["stop"]
        else:
            f = self._folder("growing a range")
            name, stamp = range_stage(lo, hi), self._range_stamp(lo, hi)
            a = f.load(name, stamp)
            if a is None:
                pos, count, stop = grow_stage(p.volume, p.roots.take(slice(lo, hi)), p.theta,
                                              p.confidence, self.config, self.rt, f, stamp,
                                              name=name + ".partial", labels=p.labels,
                                              flow=p.flow)
                f.save(name, stamp, {"positions": pos, "count": count, "stop": stop})
                f.drop(name + ".partial")
            else:
                pos, count, stop = a["positions"], a["count"], a["stop"]
        self.seconds["growth"] = time.perf_counter() - t0
        return Growth(pos, count, stop)

    def merge(self, ranges: list[tuple[int, int]]) -> Growth:
        """The ranges' growth (each grown by ``grow``), concatenated in root order (the seeded
        hairs after them) and kept as the growth stage, as one run would have grown it; the
        range files go."""
        t0 = time.perf_counter()
        f = self._folder("merging")
        R = len(self.roots())
        parts = []
        for lo, hi in ranges:
            c = f.load(range_stage(lo, hi), self._range_stamp(lo, hi))
            if c is None:
                raise RuntimeError(f"{f.path(range_stage(lo, hi))}: missing or stale")
            parts.append(c)
        P = max(q["positions"].shape[2] for q in parts)
        F = parts[0]["positions"].shape[1]
        pos = np.full((R, F, P, 3), np.nan, np.float32)
        count = np.empty(R, np.int32)
        stop = np.zeros(R, np.int8)
        for (lo, hi), q in zip(ranges, parts):
            pos[lo:hi, :, :q["positions"].shape[2]] = q["positions"]
            count[lo:hi] = q["count"]
            stop[lo:hi] = q["stop"]
        if self.config.growth.seed_spacing > 0:
            pos, count, stop = self._seeded(self.prepared(), pos, count, stop)
        f.save("growth", self.hashes["growth"], {"positions": pos, "count": count, "stop": stop})
        for lo, hi in ranges:
            f.drop(range_stage(lo, hi))
        self.cache.reused = ["maps", "volume", "roots", "growth"]
        self.seconds["merge"] = time.perf_counter() - t0
        return Growth(pos, count, stop)

    def finish(self, g: Growth, roots: Roots, labels: np.ndarray | None = None,
               warnings: list[str] | None = None, device_name: str | None = None) -> Strands:
        """Noise removal, colours from the views, the report (with these warnings)."""
        from .reconstruct import conclude
        if labels is None and self.folder is not None:
            maps = self.folder.load("maps", self.hashes["maps"])
            labels = None if maps is None else maps["labels"]
        return conclude(self.capture, self.config, g.positions, g.count, roots,
                        device_name or self.rt.name, self.seconds, list(warnings or []),
                        self.cache, self.hashes, g.stop, labels)

    def write(self, strands: Strands) -> Path:
        """The result folder's files; under --force OUT then belongs to this capture."""
        from .reconstruct import write_result
        f = self._folder("writing")
        t0 = time.perf_counter()
        out = write_result(strands, self.capture, f.out, self.config, self.progress)
        f.commit()
        self.seconds["outputs"] = time.perf_counter() - t0
        return out

    def close(self) -> None:
        """Release OUT (its lock)."""
        if self.folder is not None:
            self.folder.release()

    def __enter__(self) -> "Pipeline":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- helpers -------------------------------------------------------------------------
    @property
    def rt(self):
        """The OpenCL runtime, opened when a step first needs it (merging does not)."""
        if self._rt is None:
            self._rt = get_runtime(self._device)
        return self._rt

    @property
    def reused(self) -> list[str]:
        """The stages loaded rather than computed, so far."""
        return self.cache.reused

    def roots(self) -> Roots:
        """The prepared roots, from OUT's stages (read once)."""
        if self._roots is None:
            a = self._folder("reading the roots").load("roots", self.hashes["roots"])
            if a is None:
                raise RuntimeError(f"{self.folder.path('roots')}: missing or stale; "
                                   f"prepare again")
            self._roots = Roots(**a)
        return self._roots

    def _seeded(self, p: Prepared, pos, count, stop, machinery: tuple | None = None) -> tuple:
        """The roots' hairs with the seeded hairs after them (growth.seed_spacing)."""
        from .seeds import seeded_hairs
        return seeded_hairs(p.volume, p.theta, p.confidence, p.labels, pos, count, stop,
                            self.config, self.rt, p.flow, self.progress, self.log, machinery)

    def _range_stamp(self, lo: int, hi: int) -> str:
        return self.hashes["growth"] + f":{lo}-{hi}"

    def _folder(self, what: str):
        if self.folder is None:
            raise ValueError(f"{what} needs a result folder (out=...)")
        return self.folder
