"""Is image motion observable on hair? ``python -m bench.flow CAPTURE [--camera J] [--frames 5,12,20]``.

For each frame k given, OpenCV's DIS optical flow from frame k to k+1 of one camera is read
at the projections of the true points that camera sees in frame k (in its hair mask, not
hidden by the scalp or other hair), and compared with their true image motion: the whole
vector, and the component across the strand's projected direction (hair texture is locally
one-dimensional, so only that component is observable: the aperture problem). Zero flow
scores the true motion itself, so "error under motion" means the flow carries information.
This is the measurement behind docs/DECISIONS.md's lead for a position term between frames.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _gray(img: np.ndarray) -> np.ndarray:
    """8-bit luminance, as OpenCV's DIS flow takes it."""
    from hairocl.io import to_gray_float
    return np.clip(to_gray_float(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def flow_check(cap, camera: int, frames: list[int]) -> dict:
    """Mean true image motion and DIS flow error (px per frame), whole and across strands."""
    import cv2
    from hairocl.accuracy import seen_by_masks, seen_by_views
    G = cap.groundtruth()["positions"].astype(np.float64)
    cam = cap.cameras[camera]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    rows = {"motion_px": [], "flow_error_px": [], "across_motion_px": [], "across_error_px": []}
    for k in frames:
        flow = dis.calc(_gray(cap.image(camera, k)), _gray(cap.image(camera, k + 1)), None)
        si, pi = np.nonzero(np.isfinite(G[:, k, :-1, 0]) & np.isfinite(G[:, k, 1:, 0]))
        P0, P1, T = G[si, k, pi], G[si, k + 1, pi], G[si, k, pi + 1]
        vis = seen_by_views(cap, P0, k, seen_by_masks(cap, P0, k))[:, camera]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.flow")
    ap.add_argument("capture")
    ap.add_argument("--camera", type=int, default=0)
    ap.add_argument("--frames", default="5,12,20", help="frames k (flow from k to k+1)")
    a = ap.parse_args(argv)
    import hairocl
    cap = hairocl.load_capture(a.capture)
    if cap.groundtruth() is None:
        ap.error(f"{a.capture}: no groundtruth/strands.npz")
    frames = [int(f) for f in a.frames.split(",")]
    if any(not 0 <= f < cap.n_frames - 1 for f in frames):
        ap.error(f"--frames {a.frames}: need 0 <= k < {cap.n_frames - 1}")
    for k, v in flow_check(cap, a.camera, frames).items():
        print(f"{k:18s} {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
