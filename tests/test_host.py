"""The batch host: manifests, the local pool (two PoCL workers), a spread capture, a
killed worker, no retries of an input error, skipping finished work, and Ray."""

from __future__ import annotations

import os
import shutil
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.host import ManifestError, load_manifest, run_batch, summary_table
from devices import DEVICE

# E_F on (growth.alpha5): a spread capture's grow tasks must get the prepare task's
# optical flow (from OUT/stages, or Ray's object store) to match a single run
# growth.seed_spacing=0: at a few hundred roots most of the small preset's hair is no root's, and
# seeds would grow most hairs and most of the time (they are tested in test_seeds.py and
# test_reconstruct.py)
SET = {"roots.count": 400, "growth.max_length": 0.1, "run.animation": "none",
       "growth.alpha5": 0.1, "growth.seed_spacing": 0}


def _manifest(folder: Path, entries: list[dict], retries: int = 1) -> Path:
    lines = [f"retries = {retries}"]
    for e in entries:
        lines += ["[[capture]]", f'path = "{e["path"]}"', f'out = "{e["out"]}"']
        if e.get("spread"):
            lines.append("spread = true")
        lines.append("[capture.set]")
        lines += [f'"{k}" = {v!r}'.replace("'", '"') for k, v in SET.items()]
    p = folder / "batch.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Two tiny captures and each one's single-run strands (the reference)."""
    root = tmp_path_factory.mktemp("batch")
    refs = []
    for i in range(2):
        path = hairocl.synth.make_capture(root / f"cap{i}", "small", progress=False, frames=2,
                                          hairs=120, cameras=4, seed=11 + i)
        cfg = hairocl.Config().with_overrides(SET)
        refs.append(hairocl.reconstruct(hairocl.load_capture(path), cfg, DEVICE,
                                        progress=False))
    return root, refs


def _same(out: Path, ref) -> None:
    got = hairocl.load_strands(out)
    assert np.array_equal(got.root_index, ref.root_index)
    np.testing.assert_allclose(got.positions, ref.positions, atol=1e-6, rtol=0)
    assert np.array_equal(np.isnan(got.positions), np.isnan(ref.positions))


def _setup(tmp_path: Path, root: Path, spread=(False, False)) -> Path:
    for i in range(2):
        os.symlink(root / f"cap{i}", tmp_path / f"cap{i}")
    return _manifest(tmp_path, [{"path": f"cap{i}", "out": f"out/cap{i}", "spread": spread[i]}
                                for i in range(2)])


def test_manifest_errors(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[[capture]]\npath = "a"\n')
    with pytest.raises(ManifestError, match=r"m.toml: \[\[capture\]\] #1: 'out'"):
        load_manifest(m)
    m.write_text('[[capture]]\npath = "a"\nout = "o"\ncolour = 1\n')
    with pytest.raises(ManifestError, match="unknown key 'colour'"):
        load_manifest(m)
    m.write_text('retry = 5\n[[capture]]\npath = "a"\nout = "o"\n')   # a typo of retries
    with pytest.raises(ManifestError, match="m.toml: unknown key 'retry'"):
        load_manifest(m)
    m.write_text('[[capture]]\npath = "a"\nout = "o"\n[[capture]]\npath = "b"\nout = "o"\n')
    with pytest.raises(ManifestError, match="also capture #1's"):
        load_manifest(m)
    m.write_text('[[capture]]\npath = "a"\nout = "o"\n[capture.set]\n"growth.nope" = 1\n')
    with pytest.raises(ManifestError, match="has no parameter 'nope'"):
        load_manifest(m)
    m.write_text('[[capture]]\npath = "sub/a"\nout = "../o"\n')
    job = load_manifest(m).jobs[0]
    assert job.path == (tmp_path / "sub" / "a").resolve() and job.out == tmp_path.parent / "o"
    with pytest.raises(ManifestError, match="file is missing"):
        load_manifest(tmp_path / "none.toml")


def test_local_pool_matches_single_runs_and_skips_after(captures, tmp_path):
    root, refs = captures
    m = _setup(tmp_path, root, spread=(False, True))
    seen = []
    out = run_batch(m, "local", [DEVICE, DEVICE], progress=False,
                    on_event=lambda kind, task, info: seen.append((kind, task.kind)))
    assert [o.status for o in out] == ["done", "done"], summary_table(out)
    for i in range(2):
        _same(tmp_path / "out" / f"cap{i}", refs[i])
    assert ("done", "grow") in seen and ("done", "prepare") in seen   # cap1 was spread
    spread = hairocl.load_strands(tmp_path / "out" / "cap1").report["spread"]
    assert len(spread["ranges"]) >= 2
    again = run_batch(m, "local", [DEVICE, DEVICE], progress=False)
    assert [o.status for o in again] == ["skipped", "skipped"]


def test_a_killed_worker_is_replaced_and_its_capture_completes(captures, tmp_path):
    root, refs = captures
    m = _setup(tmp_path, root)
    killed = []

    def on_event(kind, task, info):
        if kind == "start" and not killed and task.job.index == 0:
            eng, w = info
            pid = eng.pid(w)
            killed.append(pid)
            threading.Timer(1.5, os.kill, (pid, signal.SIGKILL)).start()

    out = run_batch(m, "local", [DEVICE, DEVICE], progress=False, on_event=on_event)
    assert [o.status for o in out] == ["done", "done"], summary_table(out)
    assert out[0].attempts == 2 and "exit code -9" in out[0].errors[0]
    for i in range(2):
        _same(tmp_path / "out" / f"cap{i}", refs[i])


def test_an_input_error_is_not_retried_and_the_others_go_on(captures, tmp_path):
    """A broken capture fails once (another attempt cannot mend its file: issue 15); the
    retries are for workers that die (test above) and other transient faults."""
    from click.testing import CliRunner
    from hairocl.cli import main
    root, refs = captures
    shutil.copytree(root / "cap0", tmp_path / "broken")
    (tmp_path / "broken" / "cameras.json").write_text("{ not json")
    os.symlink(root / "cap1", tmp_path / "cap1")
    m = _manifest(tmp_path, [{"path": "broken", "out": "out/broken"},
                             {"path": "cap1", "out": "out/cap1"}], retries=2)
    r = CliRunner().invoke(main, ["batch", str(m), "--device", DEVICE, "--workers", "2"])
    assert r.exit_code == 1, r.output
    import re
    assert re.search(r"^broken\s+failed\s+1\s", r.output, re.M), r.output
    assert re.search(r"^cap1\s+done\s+1\s", r.output, re.M), r.output
    assert "cameras.json: not valid JSON" in r.output
    _same(tmp_path / "out" / "cap1", refs[1])


@pytest.mark.slow
def test_ray_local_cluster_matches_single_runs(captures, tmp_path):
    ray = pytest.importorskip("ray")
    root, refs = captures
    m = _setup(tmp_path, root, spread=(True, False))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = run_batch(m, "ray", [DEVICE, DEVICE], progress=False)
    finally:
        ray.shutdown()
    assert [o.status for o in out] == ["done", "done"], summary_table(out)
    for i in range(2):
        _same(tmp_path / "out" / f"cap{i}", refs[i])


def test_one_workers_ranges_load_the_prepared_stages_once(captures, tmp_path, monkeypatch):
    """A worker that takes several ranges of one capture reads maps, volume, roots and flow
    from disk once, and the merged strands still match a single run."""
    from hairocl.device import get_runtime
    from hairocl.resume import ResultFolder
    from hairocl.host import tasks
    from hairocl.host.manifest import Job
    root, refs = captures
    job = Job(0, root / "cap0", tmp_path / "out", overrides=dict(SET), spread=True)
    rt = get_runtime(DEVICE)
    info = tasks.execute(tasks.Task(0, job, "prepare"), rt)
    loads: list[str] = []
    real = ResultFolder.load
    monkeypatch.setattr(ResultFolder, "load",
                        lambda self, stage, stamp: loads.append(stage) or real(self, stage, stamp))
    ranges = tasks.split(info["roots"], 3)
    for i, (lo, hi) in enumerate(ranges):
        tasks.execute(tasks.Task(1 + i, job, "grow", lo, hi), rt)
    assert loads.count("maps") == 1 and loads.count("flow") == 1, loads
    tasks.merge(job, ranges, [DEVICE])
    _same(tmp_path / "out", refs[0])
    tasks.execute(tasks.Task(9, job, "prepare"), rt)   # other work frees the kept arrays
    assert tasks._LAST == {}


def test_input_errors_are_told_from_transient_ones():
    from hairocl.host.batch import input_error
    assert input_error("CaptureError: /c/cameras.json: not valid JSON\\nTraceback ...")
    assert input_error("ConfigError: override: roots.count = 0: must be at least 1")
    assert input_error("ResultError: /o: is in use by process 12")
    assert not input_error("MemoryError: ")
    assert not input_error("RuntimeError: clEnqueueNDRangeKernel failed")
    assert not input_error("actor 3 died: ...")


def test_a_ray_worker_lost_to_the_memory_monitor_is_replaced_and_its_task_retried():
    """Ray's memory monitor kills a worker with OutOfMemoryError, neither an actor nor a
    task error: the engine must report the task 'died' (so the batch retries it) and put a
    fresh actor in its place, while a task's own exception stays a failure."""
    ray = pytest.importorskip("ray")
    from hairocl.host.batch import input_error
    from hairocl.host.ray_engine import RayEngine

    raised = {"oom": ray.exceptions.OutOfMemoryError("2 worker(s) were killed\nmore"),
              "lost": ray.exceptions.WorkerCrashedError(),
              "own": ray.exceptions.RayTaskError("execute", "Traceback ...",
                                                 ValueError("bad frame")).as_instanceof_cause()}
    killed, made = [], []

    class FakeRay:
        exceptions = ray.exceptions

        def wait(self, refs, num_returns, timeout):
            return refs[:num_returns], refs[num_returns:]

        def get(self, ref):
            raise raised[ref]

        def kill(self, actor):
            killed.append(actor)

    eng = RayEngine.__new__(RayEngine)
    eng.ray, eng.actors, eng.shared = FakeRay(), ["a0", "a1"], {}
    eng._new = lambda: made.append(f"new{len(made)}") or made[-1]
    eng.busy = {0: ("task0", "oom", None)}
    [(status, task, info)] = eng.wait(0.1)
    assert (status, task) == ("died", "task0")
    assert info == "actor 0 died: OutOfMemoryError: 2 worker(s) were killed"
    assert not input_error(info)
    assert killed == ["a0"] and eng.actors == ["new0", "a1"] and eng.idle() == [0, 1]
    eng.busy = {1: ("task1", "lost", None)}
    [(status, _, info)] = eng.wait(0.1)
    assert status == "died" and info.startswith("actor 1 died: WorkerCrashedError")
    assert eng.actors == ["new0", "new1"]
    eng.busy = {0: ("task2", "own", None)}
    assert eng.wait(0.1) == [("fail", "task2", "ValueError: bad frame")]
    assert eng.actors == ["new0", "new1"] and len(killed) == 2
