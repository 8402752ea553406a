"""The local engine: one worker process per OpenCL device, each pinned to its device and
keeping its context and compiled programs from one task to the next.

Each worker talks to the host over its own pipe, so a worker that is killed takes only
its own pipe with it; the host sees its process end, reports the task as failed, and
starts a fresh worker on the same device.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from multiprocessing.connection import wait

from .tasks import Task


def _worker(device: str, conn) -> None:
    """A worker's life: open its device once, then run tasks until told to stop."""
    from hairocl.device import get_runtime
    from .tasks import execute
    try:
        rt = get_runtime(device)
        conn.send(("ready", os.getpid(), rt.name))
    except Exception as exc:  # a device that will not open: say so and stop
        conn.send(("broken", os.getpid(), f"{type(exc).__name__}: {exc}"))
        return
    while True:
        task = conn.recv()
        if task is None:
            return
        try:
            conn.send(("done", task.id, execute(task, rt)))
        except BaseException as exc:  # report every failure; the host decides on retries
            tb = traceback.format_exc(limit=3)
            conn.send(("fail", task.id, f"{type(exc).__name__}: {exc}\n{tb}"))


class LocalEngine:
    """Workers on this machine: devices[i] is worker i's OpenCL device."""

    name = "local"

    def __init__(self, devices: list[str]):
        self.ctx = mp.get_context("spawn")     # a fresh interpreter: no inherited CL state
        self.devices = list(devices)
        self.procs: list = [None] * len(devices)
        self.conns: list = [None] * len(devices)
        self.busy: dict[int, Task] = {}
        self.device_names: dict[int, str] = {}
        for w in range(len(devices)):
            self._spawn(w)

    def _spawn(self, w: int) -> None:
        host_end, worker_end = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker, args=(self.devices[w], worker_end), daemon=True,
                             name=f"hairocl-worker-{w}")
        p.start()
        worker_end.close()
        self.procs[w], self.conns[w] = p, host_end
        msg = host_end.recv()
        if msg[0] == "broken":
            raise RuntimeError(f"worker {w} on device '{self.devices[w]}': {msg[2]}")
        self.device_names[w] = msg[2]

    def pid(self, w: int) -> int:
        return self.procs[w].pid

    def idle(self) -> list[int]:
        return [w for w in range(len(self.devices)) if w not in self.busy]

    def submit(self, w: int, task: Task, shared=None) -> None:
        self.busy[w] = task
        self.conns[w].send(task)

    def wait(self, timeout: float) -> list[tuple]:
        """Finished tasks as (status, task, payload): status 'done', 'fail' or 'died'."""
        watch = {}
        for w in self.busy:
            watch[self.conns[w]] = w
            watch[self.procs[w].sentinel] = w
        events = []
        for ready in wait(list(watch), timeout):
            w = watch[ready]
            if w not in self.busy:
                continue
            task = self.busy[w]
            msg = None
            try:
                if self.conns[w].poll():
                    msg = self.conns[w].recv()
            except (EOFError, OSError):
                msg = None
            if msg is None and self.procs[w].is_alive():
                continue
            if msg is None:                                  # the process ended
                self.procs[w].join(1)
                code = self.procs[w].exitcode
                events.append(("died", task, f"worker {w} (pid {self.procs[w].pid}) ended "
                                             f"with exit code {code}"))
                del self.busy[w]
                self._spawn(w)
            else:
                del self.busy[w]
                events.append((msg[0], task, msg[2]))
        return events

    def worker_of(self, task_id: int) -> int | None:
        for w, t in self.busy.items():
            if t.id == task_id:
                return w
        return None

    def close(self) -> None:
        for w, c in enumerate(self.conns):
            try:
                c.send(None)
            except (OSError, BrokenPipeError):
                pass
        for p in self.procs:
            p.join(5)
            if p.is_alive():
                p.terminate()
