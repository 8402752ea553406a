"""The result folder (DESIGN.md, Result on disk): USD, HAIR, PLY, previews, export,
resumable and atomic runs, and the refusals that protect what is already written."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.errors import ResultError
from hairocl.export import hair_colours

from reference_hair import read_hair, read_ply_polylines
from devices import DEVICE

# noise.remove: the export tests re-threshold what removal took away
# growth.seed_spacing=0: at a few hundred roots most of the small preset's hair is no root's, and
# seeds would grow most hairs and most of the time (they are tested in test_seeds.py and
# test_reconstruct.py)
SETTINGS = ["roots.count=600", "growth.max_length=0.3", "run.checkpoint_seconds=0.05",
            "noise.remove=true", "growth.seed_spacing=0"]


def _config(extra=()):
    return hairocl.Config().with_overrides(SETTINGS + list(extra))


@pytest.fixture(scope="module")
def result(small_capture_dir, tmp_path_factory):
    """One unbroken run into a result folder (read-only by convention)."""
    out = tmp_path_factory.mktemp("result") / "out"
    cap = hairocl.load_capture(small_capture_dir)
    s = hairocl.reconstruct(cap, _config(), DEVICE, progress=False, out=out)
    return cap, s, out


def _valid(s, h):
    return s.positions[h, :, :s.point_count[h]]


def test_result_folder_and_report(result):
    cap, s, out = result
    for name in ("strands.npz", "strands.usdc", "strands.ply", "report.json", "config.toml"):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "hair").iterdir()) == \
        [f"{f:06d}.hair" for f in cap.frames]
    rep = json.loads((out / "report.json").read_text())
    assert {"segment", "orientation", "volume", "roots", "growth", "noise"} <= set(rep["seconds"])
    assert rep["device"] and rep["peak_memory_bytes"] > 50e6
    assert rep["output_seconds"]["formats"] > 0  # writing the outputs is timed too
    assert rep["hairs_kept"] == len(s) > 50 and rep["hairs_removed_noise"] >= 0
    assert isinstance(rep["warnings"], list) and rep["stages_reused"] == []
    assert not list(out.rglob(".*.tmp")), "temporary files left behind"


def test_usd_holds_every_frame(result):
    from pxr import Usd, UsdGeom
    cap, s, out = result
    stage = Usd.Stage.Open(str(out / "strands.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == cap.fps
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (cap.frames[0], cap.frames[-1])
    assert stage.GetDefaultPrim().GetPath() == "/Hair"
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Hair/Strands"))
    assert curves.GetTypeAttr().Get() == UsdGeom.Tokens.linear
    counts = np.array(curves.GetCurveVertexCountsAttr().Get())
    assert np.array_equal(counts, s.point_count)
    assert curves.GetCurveVertexCountsAttr().GetNumTimeSamples() == 0     # fixed topology
    widths = np.array(curves.GetWidthsAttr().Get())
    assert len(widths) == counts.sum() and np.allclose(widths, 80e-6)
    attr = curves.GetPointsAttr()
    assert attr.GetTimeSamples() == [float(f) for f in cap.frames]
    with np.load(out / "strands.npz") as z:
        pos, cnt = z["positions"], z["point_count"]
    for k, f in enumerate(cap.frames):
        got = np.array(attr.Get(Usd.TimeCode(f)))
        want = np.concatenate([pos[h, k, :cnt[h]] for h in range(len(cnt))])
        assert np.array_equal(got, want)
    pv = UsdGeom.PrimvarsAPI(curves)
    col = np.array(pv.GetPrimvar("displayColor").Get())
    assert col.shape == (len(cnt), 3)
    # displayColor: each hair as the cameras saw it (issue 15); the previews' identity
    # colour is a primvar of its own
    with np.load(out / "strands.npz") as z:
        assert np.allclose(col, z["colours"])
    assert np.allclose(np.array(pv.GetPrimvar("hairocl:identityColor").Get()),
                       hair_colours(s.root_index))
    scalp = UsdGeom.Mesh(stage.GetPrimAtPath("/Hair/Scalp"))       # a surface for hair tools
    assert len(scalp.GetPointsAttr().Get()) == len(cap.scalp.vertices)
    assert len(scalp.GetFaceVertexCountsAttr().Get()) == len(cap.scalp.faces)
    # velocities per time sample (issue 15: motion blur), units per second
    vel = curves.GetVelocitiesAttr()
    assert vel.GetTimeSamples() == [float(f) for f in cap.frames]
    p0, p1 = (np.array(attr.Get(Usd.TimeCode(f))) for f in cap.frames[:2])
    v0 = np.array(vel.Get(Usd.TimeCode(cap.frames[0])))
    assert np.allclose(v0, (p1 - p0) * cap.fps / (cap.frames[1] - cap.frames[0]), atol=1e-4)


def test_hair_files_read_back(result):
    cap, s, out = result
    for k, f in enumerate(cap.frames):
        h = read_hair(out / "hair" / f"{f:06d}.hair")
        assert h["strands"] == len(s) and "metres" in h["info"]
        # opaque by default: readers that honour the header (opacity = 1 - transparency)
        # must not load the strands invisible (issue 15)
        assert h["default_transparency"] == 0.0 and not h["flags"] & 8
        assert np.array_equal(h["segments"], s.point_count - 1)
        want = np.concatenate([_valid(s, i)[k] for i in range(len(s))])
        assert np.array_equal(h["points"], want)
        per_hair = np.split(h["colour"], np.cumsum(s.point_count)[:-1])
        assert all(np.all(c == c[0]) for c in per_hair)
        assert np.allclose(np.array([c[0] for c in per_hair]), s.colours)


def test_ply_is_frame_zero_polylines(result):
    _, s, out = result
    v, e, rgb = read_ply_polylines(out / "strands.ply", colours=True)
    # the same colours as the USD's displayColor (x 255, one per hair)
    assert np.array_equal(rgb, np.repeat(np.round(s.colours * 255).astype(np.uint8),
                                         s.point_count, axis=0))
    assert np.array_equal(v, np.concatenate([_valid(s, i)[0] for i in range(len(s))]))
    assert len(e) == int((s.point_count - 1).sum()) and np.all(e[:, 1] == e[:, 0] + 1)
    starts = np.cumsum(s.point_count)[:-1]
    assert not np.isin(e[:, 1], starts).any(), "an edge joins two hairs"


def test_previews(result):
    import cv2
    cap, s, out = result
    F = cap.n_frames
    for f in sorted({0, F // 2, F - 1}):
        assert (out / "previews" / f"overlay_{cap.frames[f]:06d}.png").is_file()
        assert (out / "previews" / f"newview_{cap.frames[f]:06d}.png").is_file()
    v = cv2.VideoCapture(str(out / "previews" / "strands.mp4"))
    n = 0
    while v.read()[0]:
        n += 1
    assert n == F
    # a hair's colour is its root's, whichever hairs are drawn with it
    sub = s.root_index[::3]
    assert np.array_equal(hair_colours(sub), hair_colours(s.root_index)[::3])


def test_export_rethresholds_without_recomputing(result, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    cap, s, out = result
    thr = json.loads((out / "report.json").read_text())["noise_threshold"]
    r = CliRunner().invoke(main, ["export", str(out), "--max-noise", repr(thr), "--to",
                                  str(tmp_path / "same")])
    assert r.exit_code == 0, r.output
    same = hairocl.load_strands(tmp_path / "same")
    assert np.array_equal(same.positions, s.positions, equal_nan=True)
    assert np.array_equal(same.root_index, s.root_index)
    r = CliRunner().invoke(main, ["export", str(out), "--max-noise", "1e30", "--to",
                                  str(tmp_path / "all"), "--frames", "1-2", "--format", "hair",
                                  "--format", "data"])
    assert r.exit_code == 0, r.output
    every = hairocl.load_strands(tmp_path / "all")
    assert len(every) > len(s) and every.positions.shape[1] == 2
    assert sorted(p.name for p in (tmp_path / "all" / "hair").iterdir()) == \
        ["000001.hair", "000002.hair"]
    assert not (tmp_path / "all" / "strands.usdc").exists()
    r = CliRunner().invoke(main, ["export", str(out), "--frames", "7-9", "--to", str(tmp_path)])
    assert r.exit_code == 2 and "frames 0..3" in r.output


@pytest.mark.parametrize("args,says", [
    (["--max-noise", "-1"], "--max-noise -1.0: expected a number >= 0"),
    (["--max-noise", "nan"], "--max-noise nan: expected a number >= 0"),
    (["--frames", "1-0"], "the range 1-0 is reversed"),
])
def test_export_refuses_bad_arguments(result, tmp_path, args, says):
    """Issue 15: a negative or NaN threshold wrote 0-hair files; a reversed range said
    only 'expected e.g. 0-29'."""
    from click.testing import CliRunner
    from hairocl.cli import main
    cap, s, out = result
    r = CliRunner().invoke(main, ["export", str(out), "--to", str(tmp_path / "x"), *args])
    assert r.exit_code == 2 and says in r.output, r.output
    assert not (tmp_path / "x").exists()


def test_evaluate_json_into_a_folder_is_one_clear_error(result, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    cap, s, out = result
    r = CliRunner().invoke(main, ["evaluate", str(out), str(cap.path), "--frames", "0",
                                  "--json", str(tmp_path)])
    assert r.exit_code == 2 and "--json" in r.output and "Traceback" not in r.output, r.output


def test_second_run_skips_and_a_change_redoes(result, tmp_path):
    cap, s, out = result
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    t0 = time.perf_counter()
    again = hairocl.reconstruct(cap, _config(), DEVICE, progress=False, out=mine)
    assert again.report["stages_reused"] == ["maps", "volume", "roots", "growth"]
    assert np.array_equal(again.positions, s.positions, equal_nan=True)
    assert time.perf_counter() - t0 < 0.5 * sum(s.report["seconds"].values())
    changed = hairocl.reconstruct(cap, _config(["growth.max_length=0.2"]), DEVICE,
                                  progress=False, out=mine)
    assert changed.report["stages_reused"] == ["maps", "volume"]
    assert changed.point_count.max() <= 251
    assert hairocl.load_strands(mine).point_count.max() == changed.point_count.max()


def test_kill_during_growth_then_resume(result, tmp_path):
    """SIGKILL mid-growth; the rerun resumes from the checkpoint and gives the same strands."""
    cap, s, out = result
    mine = tmp_path / "out"
    (mine / "stages").mkdir(parents=True)
    for name in ("run.json", "maps.npz", "volume.npz", "roots.npz"):
        shutil.copy(out / "stages" / name, mine / "stages" / name)
    cmd = [sys.executable, "-m", "hairocl.cli", "reconstruct", str(cap.path), str(mine),
           "--device", DEVICE] + [a for o in SETTINGS for a in ("--set", o)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = mine / "stages" / "growth.partial.npz"
    deadline = time.monotonic() + 120
    while not partial.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert partial.exists(), "growth never checkpointed"
    assert not (mine / "strands.npz").exists(), "the run finished before it was killed"
    for f in mine.rglob("*"):            # whatever has a final name is whole
        if f.suffix == ".npz" and not f.name.startswith("."):
            with np.load(f) as z:
                [z[k] for k in z.files]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "growth: resuming at segment" in r.stderr
    got = hairocl.load_strands(mine)
    assert np.array_equal(got.positions, s.positions, equal_nan=True)
    assert np.array_equal(got.noise, s.noise)
    assert not partial.exists() and not list(mine.rglob(".*.tmp"))


def test_another_captures_results_are_refused(result, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    _, s, out = result
    other = hairocl.synth.make_capture(tmp_path / "other", "small", progress=False, frames=2,
                                       hairs=60, cameras=3, seed=5)
    before = (out / "strands.npz").read_bytes()
    with pytest.raises(ResultError, match="another capture"):
        hairocl.reconstruct(hairocl.load_capture(other), _config(), DEVICE,
                            progress=False, out=out)
    r = CliRunner().invoke(main, ["reconstruct", str(other), str(out)])
    assert r.exit_code == 2 and str(out) in r.output and "--force" in r.output
    assert (out / "strands.npz").read_bytes() == before


def test_unwritable_out_names_the_path(small_capture_dir, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = CliRunner().invoke(main, ["reconstruct", str(small_capture_dir), str(blocker / "out")])
    assert r.exit_code == 2 and str(blocker) in r.output
    r = CliRunner().invoke(main, ["reconstruct", str(small_capture_dir), str(blocker)])
    assert r.exit_code == 2 and "is not a folder" in r.output


def test_full_disk_keeps_what_was_written(result, tmp_path, monkeypatch):
    from click.testing import CliRunner
    import hairocl.export
    from hairocl.cli import main
    cap, s, out = result
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    old_usd = (mine / "strands.usdc").read_bytes()

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(hairocl.export, "write_usd", full)
    args = ["reconstruct", str(cap.path), str(mine), "--device", DEVICE,
            "--set", "run.animation=gif"] + [a for o in SETTINGS for a in ("--set", o)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    assert f"{mine / 'strands.usdc'}: No space left on device" in r.output
    assert (mine / "strands.usdc").read_bytes() == old_usd
    assert np.array_equal(hairocl.load_strands(mine).positions, s.positions, equal_nan=True)
    assert json.loads((mine / "report.json").read_text())["hairs_kept"] == len(s)


# issue 15: never delete what hairocl did not write; one run per OUT; --force replaces only
# on success; OUT never inside the capture

def test_sweep_spares_the_users_files(result, tmp_path):
    from hairocl.resume import ResultFolder
    cap, s, out = result
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    users = [mine / ".notes.tmp", mine / "sub" / ".render.exr", mine / "notes.txt",
             mine / "stages" / ".my.strands.npz.tmp"]
    for f in users:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("mine")
    ours = [mine / ".strands.npz.hairocl-tmp-x1y2.tmp", mine / "hair" / ".0.hair.hairocl-tmp-q.tmp",
            mine / "stages" / ".volume.npz.hairocl-tmp-z.tmp"]
    for f in ours:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"half")
    folder = ResultFolder(mine, cap)
    folder.release()
    assert all(f.read_text() == "mine" for f in users)
    assert not any(f.exists() for f in ours)
    # a whole run on the folder (every stage reused) keeps them too
    hairocl.reconstruct(cap, _config(), DEVICE, progress=False, out=mine)
    assert all(f.read_text() == "mine" for f in users)


def test_out_inside_the_capture_is_refused(capture_copy):
    cap = hairocl.load_capture(capture_copy)
    for out, says in ((capture_copy / "results", "inside the capture"),
                      (capture_copy, "is the capture folder")):
        with pytest.raises(ResultError, match=says):
            hairocl.reconstruct(cap, _config(), DEVICE, progress=False, out=out)
    assert not (capture_copy / "results").exists() and not (capture_copy / "stages").exists()


def test_one_run_per_out(result, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    from hairocl.resume import ResultFolder
    cap, s, out = result
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    held = ResultFolder(mine, cap)
    with pytest.raises(ResultError, match=f"is in use by process {os.getpid()}"):
        ResultFolder(mine, cap)
    r = CliRunner().invoke(main, ["reconstruct", str(cap.path), str(mine)] +
                           [a for o in SETTINGS for a in ("--set", o)])
    assert r.exit_code == 2 and f"in use by process {os.getpid()}" in r.output
    held.release()
    ResultFolder(mine, cap).release()          # free again


def test_failed_force_keeps_the_old_results(result, tmp_path, monkeypatch):
    """--force checks the new capture first and replaces OUT only when the run succeeds."""
    import importlib
    from click.testing import CliRunner
    from hairocl.cli import main
    rec = importlib.import_module("hairocl.reconstruct")
    cap, s, out = result
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    other = hairocl.synth.make_capture(tmp_path / "other", "small", progress=False, frames=2,
                                       hairs=60, cameras=3, seed=5)
    run_json = (mine / "stages" / "run.json").read_text()
    stages = sorted(p.name for p in (mine / "stages").glob("*.npz"))

    def boom(*a, **k):
        raise RuntimeError("the run failed")

    monkeypatch.setattr(rec, "prepare", boom)
    with pytest.raises(RuntimeError):
        hairocl.reconstruct(hairocl.load_capture(other), _config(), DEVICE,
                            progress=False, out=mine, force=True)
    assert (mine / "stages" / "run.json").read_text() == run_json
    assert sorted(p.name for p in (mine / "stages").glob("*.npz")) == stages
    assert np.array_equal(hairocl.load_strands(mine).positions, s.positions, equal_nan=True)
    # evaluate against the other capture says that OUT is not its result
    r = CliRunner().invoke(main, ["evaluate", str(mine), str(other), "--frames", "0"])
    assert "holds results made from" in r.output
    monkeypatch.undo()
    hairocl.reconstruct(hairocl.load_capture(other), _config(), DEVICE, progress=False,
                        out=mine, force=True)
    assert str(Path(other).resolve()) in (mine / "stages" / "run.json").read_text()
    from hairocl.resume import stage_hashes
    mine_stamps = set(stage_hashes(hairocl.load_capture(other), _config()).values())
    for p in (mine / "stages").glob("*.npz"):
        with np.load(p) as z:
            assert str(z["_stamp"]).split(":")[0] in mine_stamps, p.name


def test_hair_colours_are_what_the_cameras_see(capture_copy):
    """A capture whose every image is one sRGB colour: every hair's displayColor is that
    colour, decoded to linear; a hair no camera sees takes the median of the others."""
    import cv2
    from hairocl.colour import srgb_to_linear, view_colours
    for png in (capture_copy / "images").rglob("*.png"):
        img = cv2.imread(str(png))
        cv2.imwrite(str(png), np.full_like(img, (50, 100, 200)))      # BGR on disk
    cap = hairocl.load_capture(capture_copy)
    gt = cap.groundtruth()
    pos = gt["positions"][:40].astype(np.float32)
    count = np.isfinite(pos[:, 0, :, 0]).sum(axis=1)
    far = pos.copy()
    far[-1] += 100.0                                   # out of every view
    got = view_colours(cap, far, count)
    want = srgb_to_linear(np.array([200, 100, 50]) / 255.0)
    assert np.allclose(got, want, atol=1e-6)
    # with labels, only hair pixels count: no hair label anywhere leaves the grey default
    labels = np.zeros((cap.n_cameras, cap.n_frames, cap.cameras[0].height,
                       cap.cameras[0].width), np.uint8)
    from hairocl.colour import GREY
    assert np.allclose(view_colours(cap, pos, count, labels), GREY)
