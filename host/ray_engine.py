"""The Ray engine: one actor per GPU of the cluster (or per CPU slot where it has none),
each holding its OpenCL context and compiled programs between tasks. A spread capture's
prepared arrays (maps, volume, roots) go into the object store once and every actor
growing a range of its hairs reads them from there.

Result folders must be on storage every node sees (as a cluster's shared file system).
"""

from __future__ import annotations

from .tasks import Task


def _actor_class(ray, gpus: bool):
    @ray.remote(num_gpus=1 if gpus else 0, num_cpus=0 if gpus else 1, max_restarts=0)
    class DeviceActor:
        """A worker pinned to one device for its whole life."""

        def __init__(self, device: str | None):
            from hairocl.device import get_runtime
            self.rt = get_runtime(device)

        def device_name(self) -> str:
            return self.rt.name

        def execute(self, task: Task, shared=None):
            from .tasks import execute
            out = execute(task, self.rt, shared)
            arrays = out.pop("arrays", None)
            return out, arrays

    return DeviceActor


class RayEngine:
    """Actors on a Ray cluster: address 'auto' joins a running one; an already initialized
    Ray (ray.init in this process) is used as it is."""

    name = "ray"

    def __init__(self, address: str | None = None, actors: int | None = None,
                 device: str | None = None):
        import ray
        self.ray = ray
        if not ray.is_initialized():
            ray.init(address=address, log_to_driver=False)
        res = ray.cluster_resources()
        gpus = int(res.get("GPU", 0))
        self.gpus = gpus > 0
        n = actors or (gpus if gpus else max(1, int(res.get("CPU", 1)) // 2))
        self.cls = _actor_class(ray, self.gpus)
        self.device = device
        self.actors = [self._new() for _ in range(n)]
        self.device_names = dict(enumerate(ray.get([a.device_name.remote() for a in self.actors])))
        self.busy: dict[int, tuple] = {}
        self.shared: dict[int, object] = {}        # job index -> ObjectRef of prepared arrays

    def _new(self):
        return self.cls.remote(self.device)

    def idle(self) -> list[int]:
        return [w for w in range(len(self.actors)) if w not in self.busy]

    def submit(self, w: int, task: Task, shared=None) -> None:
        ref = self.shared.get(task.job.index) if task.kind == "grow" else None
        summary, arrays = self.actors[w].execute.options(num_returns=2).remote(task, ref)
        self.busy[w] = (task, summary, arrays)

    def wait(self, timeout: float) -> list[tuple]:
        if not self.busy:
            return []
        by_ref = {v[1]: w for w, v in self.busy.items()}
        ready, _ = self.ray.wait(list(by_ref), num_returns=1, timeout=timeout)
        events = []
        for ref in ready:
            w = by_ref[ref]
            task, _, arrays = self.busy.pop(w)
            try:
                out = self.ray.get(ref)
                if task.kind == "prepare":
                    self.shared[task.job.index] = arrays
                events.append(("done", task, out))
            except self.ray.exceptions.RayTaskError as exc:
                cause = exc.cause if exc.cause else exc
                events.append(("fail", task, f"{type(cause).__name__}: {cause}"))
            except self.ray.exceptions.RayError as exc:
                # The actor or its worker is gone (died, killed by Ray's memory monitor, its
                # node lost): a fresh actor takes its place and the batch retries the task.
                first = str(exc).splitlines()[0] if str(exc) else ""
                events.append(("died", task, f"actor {w} died: {type(exc).__name__}: {first}"))
                self._replace(w)
        return events

    def _replace(self, w: int) -> None:
        try:
            self.ray.kill(self.actors[w])
        except Exception:           # already dead, as it usually is
            pass
        self.actors[w] = self._new()

    def forget(self, job_index: int) -> None:
        self.shared.pop(job_index, None)

    def close(self) -> None:
        for a in self.actors:
            self.ray.kill(a)
