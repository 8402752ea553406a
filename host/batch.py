"""A batch: the captures of a manifest over a local pool or a Ray cluster, with retries,
a summary table, and skipping of what a previous run finished."""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .manifest import Job, Manifest, load_manifest
from .tasks import Task, merge, split


@dataclass
class Outcome:
    """How one capture of the batch ended."""

    job: Job
    status: str = "pending"          # done | skipped | failed
    attempts: int = 0
    seconds: float = 0.0
    hairs: int | None = None
    devices: list = field(default_factory=list)
    errors: list = field(default_factory=list)


def default_devices(device: str | None = None, workers: int | None = None) -> list[str]:
    """One worker per GPU (or per named device), else one on the default device; workers
    repeats the list to that many (two PoCL workers: device='portable', workers=2)."""
    from hairocl.device import list_devices
    if device is not None:
        base = [d.strip() for d in str(device).split(",") if d.strip()]
    else:
        gpus = [str(d.index) for d in list_devices() if d.kind == "GPU"]
        base = gpus or [""]
    n = workers or len(base)
    return [base[i % len(base)] or None for i in range(n)]


def finished(job: Job) -> bool:
    """Whether job.out already holds this job's complete, up-to-date result."""
    from hairocl.capture import load_capture
    from hairocl.reconstruct import is_finished
    try:
        return is_finished(load_capture(job.path), job.out, job.config())
    except Exception:            # unreadable capture or folder: the run will say why
        return False


def run_batch(manifest: str | Path | Manifest, engine: str = "local",
              devices: list[str] | None = None, ray_address: str | None = None,
              retries: int | None = None, progress: bool = True,
              on_event: Callable[[str, object, object], None] | None = None) -> list[Outcome]:
    """Run every capture of the manifest; returns one Outcome per capture, in manifest order.

    engine 'local': one worker process per entry of devices (default_devices());
    engine 'ray': actors on the cluster at ray_address ('auto', an address, or the Ray this
    process already initialized). on_event(kind, task, info) sees 'start' (info: the
    engine and worker), 'done', 'fail' and 'died' as they happen.
    """
    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    retries = m.retries if retries is None else retries
    outcomes = [Outcome(j) for j in m.jobs]
    todo = []
    for o in outcomes:
        if finished(o.job):
            o.status = "skipped"
        else:
            todo.append(o)
    if not todo:
        return outcomes
    if engine == "local":
        from .local import LocalEngine
        eng = LocalEngine(devices or default_devices())
    elif engine == "ray":
        from .ray_engine import RayEngine
        eng = RayEngine(ray_address, len(devices) if devices else None,
                        devices[0] if devices else None)
    else:
        raise ValueError(f"engine '{engine}': expected 'local' or 'ray'")
    try:
        _drive(eng, todo, retries, progress, on_event)
    finally:
        eng.close()
    return outcomes


# failures that another attempt cannot mend: the capture, the config, the manifest or OUT
# is at fault, and says so (retrying them only repeats the message and the wait)
INPUT_ERRORS = ("CaptureError", "ConfigError", "ResultError", "ManifestError", "GroomError")


def input_error(info: str) -> bool:
    """Whether a task's failure (its 'TypeName: message' line) is the input's fault."""
    return info.split(":", 1)[0].strip() in INPUT_ERRORS


def _drive(eng, todo: list[Outcome], retries: int, progress: bool, on_event) -> None:
    """The scheduling loop: hand tasks to idle workers, react to what comes back."""
    bar = None
    if progress:
        from hairocl.progress import bar as progress_bar
        bar = progress_bar(total=len(todo), desc="batch", unit="capture")
    ids = iter(range(1 << 62))
    by_job = {o.job.index: o for o in todo}
    queue: deque[Task] = deque(Task(next(ids), o.job, "prepare" if o.job.spread else "whole")
                               for o in todo)
    ranges: dict[int, list] = {}
    left: dict[int, set] = {}
    start: dict[int, float] = {o.job.index: time.perf_counter() for o in todo}
    running = 0

    def close(o: Outcome, status: str) -> None:
        o.status = status
        o.seconds = time.perf_counter() - start[o.job.index]
        if bar:
            bar.update()
            bar.set_postfix(failed=sum(x.status == "failed" for x in todo))

    while queue or running:
        for w in eng.idle():
            if not queue:
                break
            task = queue.popleft()
            eng.submit(w, task)
            running += 1
            by_job[task.job.index].attempts = max(by_job[task.job.index].attempts,
                                                  task.attempt + 1)
            if on_event:
                on_event("start", task, (eng, w))
        for status, task, info in eng.wait(0.2):
            running -= 1
            o = by_job[task.job.index]
            if on_event:
                on_event(status, task, info)
            if o.status == "failed":
                continue
            if status == "done":
                o.devices.append(info.get("device"))
                if task.kind == "whole":
                    o.hairs = info["hairs"]
                    close(o, "done")
                elif task.kind == "prepare":
                    n_workers = len(eng.idle()) + running + 1
                    ranges[o.job.index] = split(info["roots"], max(2, n_workers))
                    left[o.job.index] = set(ranges[o.job.index])
                    for lo, hi in reversed(ranges[o.job.index]):
                        queue.appendleft(Task(next(ids), o.job, "grow", lo, hi))
                else:
                    left[o.job.index].discard((task.lo, task.hi))
                    if not left[o.job.index]:
                        try:
                            o.hairs = merge(o.job, ranges[o.job.index], o.devices)["hairs"]
                            close(o, "done")
                        except Exception as exc:
                            o.errors.append(f"merge: {type(exc).__name__}: {exc}")
                            close(o, "failed")
                        if hasattr(eng, "forget"):
                            eng.forget(o.job.index)
                continue
            o.errors.append(f"{task.describe()}, attempt {task.attempt + 1}: {info}")
            if progress:
                print(f"{task.describe()}: {status}: {str(info).splitlines()[0]}", file=sys.stderr)
            if task.attempt < retries and not input_error(str(info)):
                queue.append(Task(next(ids), task.job, task.kind, task.lo, task.hi,
                                  task.attempt + 1))
            else:
                close(o, "failed")
                queue = deque(t for t in queue if t.job.index != o.job.index)
    if bar:
        bar.close()


def summary_table(outcomes: list[Outcome]) -> str:
    """A plain-text table: one row per capture."""
    rows = [("capture", "status", "attempts", "hairs", "seconds", "out")]
    for o in outcomes:
        rows.append((o.job.name, o.status, str(o.attempts) if o.status != "skipped" else "-",
                     "-" if o.hairs is None else str(o.hairs),
                     f"{o.seconds:.1f}" if o.status != "skipped" else "-", str(o.job.out)))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    for o in outcomes:
        for e in o.errors:
            lines.append(f"{o.job.name}: {e.splitlines()[0]}")
    return "\n".join(lines)
