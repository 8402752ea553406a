"""What a worker does: a whole capture, or (to spread one capture) its preparation and
one range of its hairs; and how the host merges the ranges in a fixed order.

Every task reads and writes the capture's result folder, so a task that dies part way
is simply run again and picks up from the stage files and checkpoints it left.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np

from hairocl.capture import load_capture
from hairocl.pipeline import Pipeline, Prepared
from hairocl.reconstruct import reconstruct
from hairocl.roots import Roots
from hairocl.volume import Volume

from .manifest import Job


@dataclass
class Task:
    """One unit of work for a device: kind is 'whole', 'prepare' or 'grow' (hairs lo..hi-1)."""

    id: int
    job: Job
    kind: str = "whole"
    lo: int = 0
    hi: int = 0
    attempt: int = 0

    def describe(self) -> str:
        what = {"whole": "", "prepare": " (maps, volume, roots)",
                "grow": f" (hairs {self.lo}..{self.hi - 1})"}[self.kind]
        return f"{self.job.name}{what}"




_LAST: dict = {}     # the prepared stages of this worker's last grow task, and their key


def _prepared(pl: Pipeline) -> Prepared:
    """A prepared capture from its result folder, kept for the worker's next grow task of
    the same capture (a worker often takes several ranges)."""
    key = (str(pl.folder.out.resolve()), tuple(sorted(pl.hashes.items())))
    if _LAST.get("key") == key:
        return _LAST["prepared"]
    _LAST.clear()                            # free the last capture's before loading
    p = pl.prepared()
    _LAST.update(key=key, prepared=p)
    return p


def execute(task: Task, rt, shared: dict | None = None) -> dict:
    """Run one task on runtime rt; shared (Ray) holds a prepared capture's arrays."""
    job = task.job
    config = job.config()
    capture = load_capture(job.path)
    t0 = time.perf_counter()
    if task.kind != "grow":
        _LAST.clear()      # never hold one capture's arrays while working on another
    if task.kind == "whole":
        s = reconstruct(capture, config, rt, progress=False, out=job.out)
        return {"hairs": len(s), "seconds": time.perf_counter() - t0,
                "reused": s.report["stages_reused"], "device": rt.name}
    config.run.keep_stages = True          # spread ranges read the prepared stages
    with Pipeline(capture, config, rt, job.out, lock=False) as pl:   # workers share OUT
        if task.kind == "prepare":
            p = pl.prepare()
            out = {"roots": len(p.roots), "seconds": time.perf_counter() - t0,
                   "stage_seconds": dict(pl.seconds), "device": rt.name}
            if shared is not None:                       # Ray: into the object store
                out["arrays"] = {"theta": p.theta, "confidence": p.confidence,
                                 "labels": p.labels, "roots": p.roots.__dict__,
                                 "volume": p.volume.to_arrays()}
                if p.flow is not None:
                    out["arrays"]["flow"] = p.flow
            return out
        if task.kind == "grow":
            if shared is not None:
                p = Prepared(shared["labels"], shared["theta"], shared["confidence"],
                             Volume.from_arrays(shared["volume"], capture.cameras),
                             Roots(**shared["roots"]), shared.get("flow"))
            else:
                p = _prepared(pl)
            pl.grow(p, task.lo, task.hi)
            return {"hairs": task.hi - task.lo, "seconds": time.perf_counter() - t0,
                    "device": rt.name}
    raise ValueError(f"unknown task kind '{task.kind}'")


def split(n: int, parts: int) -> list[tuple[int, int]]:
    """n hairs in `parts` contiguous ranges of nearly equal size, in order."""
    parts = max(1, min(parts, n)) if n else 1
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def merge(job: Job, ranges: list[tuple[int, int]], devices: list[str]) -> dict:
    """Concatenate a spread capture's hair ranges in root order, then finish as one run would."""
    t0 = time.perf_counter()
    config = job.config()
    config.run.keep_stages = True
    capture = load_capture(job.path)
    with Pipeline(capture, config, None, job.out, lock=False) as pl:
        g = pl.merge(ranges)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            s = pl.finish(g, pl.roots(), device_name=", ".join(sorted(set(devices))))
            s.report["spread"] = {"ranges": ranges, "devices": devices}
            pl.write(s)
    for w in caught:
        print(f"{job.name}: {w.category.__name__}: {w.message}", file=sys.stderr)
    return {"hairs": len(s), "seconds": time.perf_counter() - t0}
