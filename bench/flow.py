"""Is image motion observable on hair? ``python -m bench.flow CAPTURE [--camera J] [--frames 5,12,20]``.

For each frame k given, OpenCV's DIS optical flow from frame k to k+1 of one camera is read
at the projections of the true points that camera sees in frame k (in its hair mask, not
hidden by the scalp or other hair), and compared with their true image motion: the whole
vector, and the component across the strand's projected direction (hair texture is locally
one-dimensional, so only that component is observable: the aperture problem). Zero flow
scores the true motion itself, so "error under motion" means the flow carries information.
This is the measurement behind docs/DECISIONS.md's lead for a position term between frames.

``--rows OUT`` (a result folder of a run with growth.alpha5 > 0, its stages kept) asks the
same of growth's E_F rows themselves: at true points of frames k, how far the true motion
back a frame, D = T_{k-1} - T_k, is from what the rows ask (|R D - t|), against what they
ask of a point that stood still (|t|) and the true motion's own size in their metric
(|R D|), split by whether a camera sees the point (millimetres).

``--write-ideal OUT [--set OVERRIDES]`` writes the ground truth's own backward image motion
(each pixel: the motion of the nearest true point a camera sees there, holes filled from
the nearest such pixel) as OUT/stages/flow.npz, stamped so that ``hairocl reconstruct
CAPTURE OUT --set growth.alpha5=…`` (with the same overrides) uses it instead of computing
DIS flow: E_F with flow as good as it gets, the control for E_F's measurements.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _gray(img: np.ndarray) -> np.ndarray:
    """8-bit luminance, as OpenCV's DIS flow takes it."""
    from hairocl.io import to_gray_float
    return np.clip(to_gray_float(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _true_points(cap, G: np.ndarray, k: int, other: int, next_point: bool = False,
                 sample: int = 0, rng=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The true points of frame k that frame `other` also has (and, with next_point, that
    have a next point along the strand): strand and point indices [N], optionally a random
    sample of them, and which cameras see each in frame k (bool [N, C])."""
    from hairocl.accuracy import seen_by_views
    ok = np.isfinite(G[:, k, :, 0]) & np.isfinite(G[:, other, :, 0])
    if next_point:
        ok[:, :-1] &= np.isfinite(G[:, k, 1:, 0])
        ok[:, -1] = False
    si, pi = np.nonzero(ok)
    if sample and len(si) > sample:
        pick = rng.choice(len(si), sample, replace=False)
        si, pi = si[pick], pi[pick]
    return si, pi, seen_by_views(cap, G[si, k, pi], k)


def flow_check(cap, camera: int, frames: list[int]) -> dict:
    """Mean true image motion and DIS flow error (px per frame), whole and across strands."""
    import cv2
    G = cap.groundtruth()["positions"].astype(np.float64)
    cam = cap.cameras[camera]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    rows = {"motion_px": [], "flow_error_px": [], "across_motion_px": [], "across_error_px": []}
    for k in frames:
        flow = dis.calc(_gray(cap.image(camera, k)), _gray(cap.image(camera, k + 1)), None)
        si, pi, vis = _true_points(cap, G, k, k + 1, next_point=True)
        P0, P1, T = G[si, k, pi], G[si, k + 1, pi], G[si, k, pi + 1]
        vis = vis[:, camera]
        uv0, uv1, uvt = cam.project(P0[vis]), cam.project(P1[vis]), cam.project(T[vis])
        h, w = flow.shape[:2]
        x = np.clip(np.round(uv0[:, 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(uv0[:, 1]).astype(int), 0, h - 1)
        true, est = uv1 - uv0, flow[y, x]
        t2 = uvt - uv0
        t2 /= np.maximum(np.linalg.norm(t2, axis=1, keepdims=True), 1e-9)
        nrm = np.stack([-t2[:, 1], t2[:, 0]], axis=1)
        rows["motion_px"].append(np.linalg.norm(true, axis=1).mean())
        rows["flow_error_px"].append(np.linalg.norm(est - true, axis=1).mean())
        rows["across_motion_px"].append(np.abs(np.sum(true * nrm, axis=1)).mean())
        rows["across_error_px"].append(np.abs(np.sum((est - true) * nrm, axis=1)).mean())
    return {k: float(np.mean(v)) for k, v in rows.items()}


def rows_check(cap, out, frames: list[int], sample: int = 20000) -> list[dict]:
    """E_F's rows at true points (see the module note): one record per frame and visibility."""
    from pathlib import Path

    from hairocl.config import Config
    from hairocl.observe import Observer
    from hairocl.volume import Volume
    st = Path(out) / "stages"
    missing = [n for n in ("volume", "maps", "flow") if not (st / f"{n}.npz").is_file()]
    if missing:
        raise SystemExit(f"{st / (missing[0] + '.npz')}: file is missing (run with "
                         f"growth.alpha5 > 0 and run.keep_stages on)")
    cfg = Config.load(Path(out) / "config.toml").growth
    with np.load(st / "volume.npz") as z:
        vol = Volume.from_arrays(dict(z), cap.cameras)
    with np.load(st / "maps.npz") as m, np.load(st / "flow.npz") as f:
        obs = Observer(vol, m["theta"], m["confidence"], cfg, None, flow=f["flow"])
    G = cap.groundtruth()["positions"].astype(np.float64)
    rng = np.random.default_rng(0)
    recs = []
    for k in frames:
        si, pi, seen = _true_points(cap, G, k, k - 1, sample=sample, rng=rng)
        X, Xm = G[si, k, pi], G[si, k - 1, pi]
        _, used, rows = obs.observe(X, np.full(len(X), k), np.tile([0, 0, 1.0], (len(X), 1)))
        seen = seen.any(axis=1)
        R, t = rows[:, :, :3].astype(np.float64), rows[:, :, 3].astype(np.float64)
        RD = np.einsum("nij,nj->ni", R, Xm - X)
        for name, sel in (("seen", (used > 0) & seen), ("hidden", (used > 0) & ~seen)):
            if sel.any():
                recs.append({"frame": k, "points": name, "n": int(sel.sum()),
                             "true_motion_mm": 1e3 * float(np.linalg.norm(RD[sel], axis=1).mean()),
                             "true_motion_misfit_mm":
                                 1e3 * float(np.linalg.norm(RD[sel] - t[sel], axis=1).mean()),
                             "standing_still_misfit_mm":
                                 1e3 * float(np.linalg.norm(t[sel], axis=1).mean())})
    return recs


def write_ideal(cap, out, overrides: list[str]) -> str:
    """The truth's backward image motion as OUT/stages/flow.npz; returns its path."""
    from scipy.ndimage import distance_transform_edt

    import hairocl
    from hairocl.flow import flow_stamp
    from hairocl.resume import ResultFolder, stage_hashes
    cfg = hairocl.Config().with_overrides(overrides)
    G = cap.groundtruth()["positions"].astype(np.float64)
    H = max(c.height for c in cap.cameras)
    W = max(c.width for c in cap.cameras)
    flow = np.zeros((cap.n_frames, cap.n_cameras, H, W, 2), np.float16)
    for k in range(1, cap.n_frames):
        si, pi, vis = _true_points(cap, G, k, k - 1)
        X, Xm = G[si, k, pi], G[si, k - 1, pi]
        for j, c in enumerate(cap.cameras):
            uv, z = c.project(X[vis[:, j]], return_depth=True)
            motion = c.project(Xm[vis[:, j]]) - uv
            px = np.clip(np.rint(uv).astype(int), 0, [c.width - 1, c.height - 1])
            order = np.argsort(-z)                       # the nearest is written last
            img = np.full((H, W, 2), np.nan)
            img[px[order, 1], px[order, 0]] = motion[order]
            empty = np.isnan(img[..., 0])
            if (~empty).any():
                _, (iy, ix) = distance_transform_edt(empty, return_indices=True)
                img = img[iy, ix]
            flow[k, j] = np.nan_to_num(img)
    stamp = flow_stamp(stage_hashes(cap, cfg)["maps"], cfg.growth)
    return str(ResultFolder(out, cap).save("flow", stamp, {"flow": flow}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.flow")
    ap.add_argument("capture")
    ap.add_argument("--camera", type=int, default=0)
    ap.add_argument("--frames", default="5,12,20", help="frames k (flow from k to k+1)")
    ap.add_argument("--rows", metavar="OUT", help="check growth's E_F rows in this result "
                    "folder instead (flow from k back to k - 1)")
    ap.add_argument("--write-ideal", metavar="OUT", help="write the truth's image motion as "
                    "OUT's flow stage instead")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="with --write-ideal: the overrides the run will use")
    a = ap.parse_args(argv)
    import hairocl
    cap = hairocl.load_capture(a.capture)
    if cap.groundtruth() is None:
        ap.error(f"{a.capture}: no groundtruth/strands.npz")
    if a.write_ideal:
        print(write_ideal(cap, a.write_ideal, a.set))
        return 0
    frames = [int(f) for f in a.frames.split(",")]
    if a.rows:
        if any(not 1 <= f < cap.n_frames for f in frames):
            ap.error(f"--frames {a.frames}: need 1 <= k < {cap.n_frames}")
        print("| frame | points | n | true motion mm | misfit of true motion | "
              "misfit of standing still |")
        print("|---:|---|---:|---:|---:|---:|")
        for r in rows_check(cap, a.rows, frames):
            print(f"| {r['frame']} | {r['points']} | {r['n']} | {r['true_motion_mm']:.3f} | "
                  f"{r['true_motion_misfit_mm']:.3f} | {r['standing_still_misfit_mm']:.3f} |")
        return 0
    if any(not 0 <= f < cap.n_frames - 1 for f in frames):
        ap.error(f"--frames {a.frames}: need 0 <= k < {cap.n_frames - 1}")
    for k, v in flow_check(cap, a.camera, frames).items():
        print(f"{k:18s} {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
