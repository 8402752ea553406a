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
from hairocl.reconstruct import (_Stages, conclude, flow_stage, grow_stage, prepare,
                                 reconstruct, write_result)
from hairocl.resume import ResultFolder, stage_hashes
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


def chunk_name(lo: int, hi: int) -> str:
    return f"growth.{lo}-{hi}"


_LAST: dict = {}     # the prepared stages of this worker's last grow task, and their key


def _prepared(capture, config, folder: ResultFolder, hashes: dict) -> tuple:
    """A prepared capture's maps, volume, roots and flow from its result folder, kept for the
    worker's next grow task of the same capture (a worker often takes several ranges)."""
    key = (str(folder.out.resolve()), tuple(sorted(hashes.items())))
    if _LAST.get("key") == key:
        return _LAST["arrays"]
    _LAST.clear()                            # free the last capture's before loading
    a = {name: folder.load(name, hashes[name]) for name in ("maps", "volume", "roots")}
    missing = [name for name, v in a.items() if v is None]
    if missing:
        raise RuntimeError(f"{folder.path(missing[0])}: missing or stale (the capture "
                           f"or its parameters changed since it was prepared)")
    arrays = (a["maps"]["theta"], a["maps"]["confidence"], a["maps"]["labels"],
              Volume.from_arrays(a["volume"], capture.cameras), Roots(**a["roots"]),
              flow_stage(capture, config, folder, hashes, {}))
    _LAST.update(key=key, arrays=arrays)
    return arrays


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
    folder = ResultFolder(job.out, capture, lock=False)   # the batch shares OUT by design
    hashes = stage_hashes(capture, config)
    if task.kind == "prepare":
        st = _Stages(folder, hashes, lambda m: None)
        t: dict = {}
        labels, theta, conf, volume, r = prepare(capture, config, rt, st, t)
        flow = flow_stage(capture, config, folder, hashes, t)
        out = {"roots": len(r), "seconds": time.perf_counter() - t0, "stage_seconds": t,
               "device": rt.name}
        if shared is not None:                       # Ray: into the object store
            out["arrays"] = {"theta": theta, "confidence": conf, "labels": labels,
                             "roots": r.__dict__,
                             "volume": volume.to_arrays()}
            if flow is not None:
                out["arrays"]["flow"] = flow
        return out
    if task.kind == "grow":
        if shared is not None:
            theta, conf, labels = shared["theta"], shared["confidence"], shared["labels"]
            volume = Volume.from_arrays(shared["volume"], capture.cameras)
            r = Roots(**shared["roots"])
            flow = shared.get("flow")
        else:
            theta, conf, labels, volume, r, flow = _prepared(capture, config, folder, hashes)
        stamp = hashes["growth"] + f":{task.lo}-{task.hi}"
        name = chunk_name(task.lo, task.hi)
        a = folder.load(name, stamp)
        if a is None:
            pos, count, stop = grow_stage(volume, r.take(slice(task.lo, task.hi)), theta,
                                          conf, config, rt, folder, stamp,
                                          name=name + ".partial", labels=labels, flow=flow)
            folder.save(name, stamp, {"positions": pos, "count": count, "stop": stop})
            folder.drop(name + ".partial")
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
    folder = ResultFolder(job.out, capture, lock=False)   # the batch shares OUT by design
    hashes = stage_hashes(capture, config)
    a = folder.load("roots", hashes["roots"])
    if a is None:
        raise RuntimeError(f"{folder.path('roots')}: missing or stale; prepare again")
    r = Roots(**a)
    parts = []
    for lo, hi in ranges:
        c = folder.load(chunk_name(lo, hi), hashes["growth"] + f":{lo}-{hi}")
        if c is None:
            raise RuntimeError(f"{folder.path(chunk_name(lo, hi))}: missing or stale")
        parts.append(c)
    P = max(p["positions"].shape[2] for p in parts)
    F = parts[0]["positions"].shape[1]
    positions = np.full((len(r), F, P, 3), np.nan, np.float32)
    count = np.empty(len(r), np.int32)
    stop = np.zeros(len(r), np.int8)
    for (lo, hi), p in zip(ranges, parts):
        positions[lo:hi, :, :p["positions"].shape[2]] = p["positions"]
        count[lo:hi] = p["count"]
        stop[lo:hi] = p["stop"]
    folder.save("growth", hashes["growth"], {"positions": positions, "count": count,
                                             "stop": stop})
    st = _Stages(folder, hashes, lambda m: None)
    st.reused = ["maps", "volume", "roots", "growth"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        maps = folder.load("maps", hashes["maps"])
        s = conclude(capture, config, positions, count, r, ", ".join(sorted(set(devices))),
                     {"merge": time.perf_counter() - t0}, [], st, hashes, stop,
                     None if maps is None else maps["labels"])
        s.report["spread"] = {"ranges": ranges, "devices": devices}
        write_result(s, capture, job.out, config)
    for w in caught:
        print(f"{job.name}: {w.category.__name__}: {w.message}", file=sys.stderr)
    for lo, hi in ranges:
        folder.drop(chunk_name(lo, hi))
    return {"hairs": len(s), "seconds": time.perf_counter() - t0}
