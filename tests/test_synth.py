"""Synthetic captures: masks agree with the ground truth, motion keeps lengths, seeds repeat."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.synth import EllipsoidHead

VISIBLE_ON_HAIR = 0.95   # issue 2: share of visible ground-truth points on hair pixels
LENGTH_TOL = 1e-5        # m: segment lengths constant across frames and along strands


def _visible_points(cap, gt, j, k):
    head = EllipsoidHead(centre=np.asarray(cap.scalp_centre))
    cam = cap.cameras[j]
    pts = gt["positions"][:, k].reshape(-1, 3)
    pts = pts[np.isfinite(pts[:, 0])]
    uv, z = cam.project(pts, return_depth=True)
    seen = (z > 0) & cam.in_image(uv, margin=1.0) & ~head.occluded(cam.center, pts)
    return uv[seen]


def test_visible_truth_lands_on_hair_pixels(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    gt = cap.groundtruth()
    hits = total = 0
    for j in range(cap.n_cameras):
        for k in range(cap.n_frames):
            uv = _visible_points(cap, gt, j, k)
            m = cap.mask(j, k)
            px = np.rint(uv).astype(int)
            hits += int(np.sum(m[px[:, 1], px[:, 0]] == 2))
            total += len(px)
    assert total > 1000
    assert hits / total >= VISIBLE_ON_HAIR, hits / total


def test_motion_keeps_lengths_and_stays_off_the_head(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    gt = cap.groundtruth()
    pos = gt["positions"]
    seg = np.linalg.norm(np.diff(pos, axis=2), axis=-1)
    seg = seg[np.isfinite(seg)]
    assert np.abs(seg - float(gt["segment_length"])).max() < LENGTH_TOL
    tips = np.array([p[:, c - 1] for p, c in zip(pos, gt["point_count"])])  # [S, F, 3]
    move = np.linalg.norm(tips[:, 1:] - tips[:, :1], axis=-1)
    assert move.max() > 5e-3, "frames must differ"
    assert np.allclose(pos[:, :, 0], pos[:, :1, 0]), "roots stay put"
    head = EllipsoidHead(centre=np.asarray(cap.scalp_centre))
    # roots sit on the surface (float32 storage rounds 1.6 m coordinates by ~0.1 µm)
    assert np.abs(head.implicit(pos[:, :, 0].astype(np.float64)) - 1.0).max() < 1e-5
    rest = pos[:, :, 1:][np.isfinite(pos[:, :, 1:, 0])].astype(np.float64)
    assert head.implicit(rest).min() >= 1.0 - 1e-9, "no strand point inside the head"


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path, small_capture_dir):
    a = hairocl.synth.make_capture(tmp_path / "a", "small", progress=False, workers=1)
    assert _digest(a) == _digest(small_capture_dir)  # parallel and serial rendering agree
    b = hairocl.synth.make_capture(tmp_path / "b", "small", progress=False, seed=1)
    assert _digest(a)["groundtruth/strands.npz"] != _digest(b)["groundtruth/strands.npz"]


@pytest.mark.parametrize("style,rig", [("wavy", "ring"), ("curly", "paper")])
def test_cli_synth_then_info(tmp_path, style, rig):
    from click.testing import CliRunner
    from hairocl.cli import main
    out = tmp_path / "cap"
    r = CliRunner().invoke(main, ["synth", str(out), "--hairs", "60", "--frames", "3",
                                  "--style", style, "--rig", rig, "--cameras", "4",
                                  "--size", "160x120", "--seed", "3", "--strand-phase", "0"])
    assert r.exit_code == 0, r.output
    assert (out / "contact_sheet.png").is_file()
    assert "# strand_phase = 0.0" in (out / "capture.toml").read_text()
    r = CliRunner().invoke(main, ["info", str(out)])
    assert r.exit_code == 0, r.output
    assert "4: cam00 160x120" in r.output and "frames    3" in r.output


def test_bad_synth_arguments():
    with pytest.raises(ValueError, match="style 'spiky'"):
        hairocl.synth.make_capture("/nonexistent/x", "small", style="spiky")
    with pytest.raises(ValueError, match="preset 'huge'"):
        hairocl.synth.make_capture("/nonexistent/x", "huge")


def test_given_head_mesh(tmp_path):
    """A head from a mesh (here a bumpy, non-ellipsoidal one): strands stay outside it."""
    import trimesh
    base = EllipsoidHead().mesh(subdivisions=3)
    v = np.asarray(base.vertices) - EllipsoidHead().centre
    bump = 1.0 + 0.08 * np.sin(3 * np.arctan2(v[:, 1], v[:, 0])) * (v[:, 2] > 0)
    mesh = trimesh.Trimesh(EllipsoidHead().centre + v * bump[:, None], base.faces, process=False)
    mesh_path = tmp_path / "head.obj"
    mesh.export(mesh_path)
    out = hairocl.synth.make_capture(tmp_path / "cap", "small", progress=False, hairs=80,
                                     frames=2, cameras=3, width=120, height=90,
                                     head_mesh=mesh_path)
    cap = hairocl.load_capture(out)
    gt = cap.groundtruth()
    pos = gt["positions"]
    roots = pos[:, 0, 0]
    # roots lie on the given surface; every other point is outside it
    sdf = hairocl.synth.MeshHead(mesh).implicit(roots) - 1.0  # grid: 1.5 mm spacing
    assert np.abs(sdf).max() < 2e-3
    rest = pos[:, :, 2:][np.isfinite(pos[:, :, 2:, 0])]
    assert not np.any(mesh.contains(rest[::7]))
    seg = np.linalg.norm(np.diff(pos, axis=2), axis=-1)
    assert np.abs(seg[np.isfinite(seg)] - float(gt["segment_length"])).max() < LENGTH_TOL
    assert cap.mask(0, 0).max() == 2


def test_strand_phase_sets_how_together_neighbours_move():
    """SynthSpec.strand_phase: 0 moves every strand with one travelling wave, so the nearest
    neighbour's tip moves nearly as a strand's own does; 0.3 (the presets') makes them differ."""
    from scipy.spatial import cKDTree
    from hairocl.synth.groom import animate_frame, make_groom
    head = EllipsoidHead()
    groom = make_groom(head, 400, "straight", 0.14, 2e-3, np.random.default_rng(1))
    wind = np.array([0.0, 1.0, 0.15]) / np.linalg.norm([0.0, 1.0, 0.15])
    _, nb = cKDTree(groom.roots).query(groom.roots, k=2)
    nb = nb[:, 1]
    tips = np.maximum(groom.point_count - 1, 0)
    rel = {}
    for phase in (0.0, 0.3):
        a, b = (animate_frame(groom, head, k, 30.0, wind, strand_phase=phase) for k in (0, 8))
        m = (b - a)[np.arange(len(tips)), tips]                          # tip motion [S, 3]
        rel[phase] = np.linalg.norm(m - m[nb], axis=1).mean() / np.linalg.norm(m, axis=1).mean()
    assert rel[0.0] < 0.5 * rel[0.3], rel


def test_styles_long_bangs_ponytail():
    """The styles the dev set lacked: long hair is longer, bangs comb forwards over the
    forehead, a ponytail gathers its strands at one tie behind the head."""
    from hairocl.synth import EllipsoidHead
    from hairocl.synth.groom import PONYTAIL_RADIUS, make_groom
    head = EllipsoidHead()
    made = {s: make_groom(head, 300, s, 0.14, 2e-3, np.random.default_rng(2))
            for s in ("straight", "long", "bangs", "ponytail")}
    assert np.median(made["long"].point_count) > 1.8 * np.median(made["straight"].point_count)

    def points(g):
        d = np.nan_to_num(g.tangents) * g.segment_length
        return g.roots[:, None] + np.concatenate([np.zeros_like(d[:, :1]), np.cumsum(d, 1)], 1)
    d = made["straight"].roots - head.centre
    front = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ head.face > np.cos(np.radians(45))
    forward = lambda g: np.mean((points(g)[front, 15] - g.roots[front]) @ head.face)  # noqa: E731
    assert forward(made["bangs"]) > forward(made["straight"]) + 0.01   # 1 cm further forward
    tie = head.centre - head.face * head.radii[1] * 1.02 + head.up * head.radii[2] * 0.1
    near = np.linalg.norm(points(made["ponytail"]) - tie, axis=2).min(axis=1)
    assert np.mean(near < 2 * PONYTAIL_RADIUS) > 0.9


def test_render_cut_off_leaves_no_capture(tmp_path, monkeypatch):
    """capture.toml is written last: a render stopped halfway leaves a folder that
    load_capture refuses by name, not a capture with frames missing."""
    import hairocl.synth as synth
    from hairocl.errors import CaptureError
    done = []

    def cut_off(job):
        if done:
            raise KeyboardInterrupt
        done.append(job)
        return real(job)

    real = synth._render_job
    monkeypatch.setattr(synth, "_render_job", cut_off)
    out = tmp_path / "cap"
    with pytest.raises(KeyboardInterrupt):
        synth.make_capture(out, "small", progress=False, workers=1, hairs=60, frames=2,
                           cameras=2, width=80, height=60)
    assert len(done) == 1 and not (out / "capture.toml").exists()
    with pytest.raises(CaptureError, match="capture.toml"):
        hairocl.load_capture(out)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="render workers are forked")
def test_a_killed_render_worker_ends_the_run_with_a_message_not_a_hang(tmp_path, monkeypatch):
    """The system's OOM killer takes a render worker: make_capture must raise WorkerDied
    naming the folder and --workers (a multiprocessing.Pool waited forever for its task),
    and leave no capture.toml; the CLI turns it into one line."""
    import signal
    import hairocl.synth as synth
    real = synth.render_view

    def killed(cam, *args, **kwargs):
        if cam.name == "cam01":
            os.kill(os.getpid(), signal.SIGKILL)
        return real(cam, *args, **kwargs)

    monkeypatch.setattr(synth, "render_view", killed)
    out = tmp_path / "cap"
    with pytest.raises(synth.WorkerDied, match=r"cap: a synth worker process died.*--workers 1"):
        synth.make_capture(out, "small", progress=False, workers=2, hairs=60, frames=1,
                           cameras=3, width=80, height=60)
    assert not (out / "capture.toml").exists()
    from click.testing import CliRunner
    from hairocl.cli import main
    r = CliRunner().invoke(main, ["synth", str(tmp_path / "cli"), "--hairs", "60", "--frames",
                                  "1", "--cameras", "3", "--size", "80x60", "--workers", "2"])
    assert r.exit_code == 2 and "error: " in r.output and "worker process died" in r.output
