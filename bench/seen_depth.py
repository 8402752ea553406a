"""How deep the true hair lies inside the hull, and where the hair a result misses lies:
``python -m bench.seen_depth CAPTURE RESULT [--missed]``.

For the true hair of frame 0 of a capture with ground truth (and the hull of a result
folder made from it: RESULT/stages/volume.npz), the quartiles and 90th percentile (mm) of
two depths, over the hair two cameras see and over the hair they do not:
- ld, the depth to the nearest hull surface (what `growth.depth_free` holds hairs to);
- the ray depth, min over the cameras that image a point of (its camera depth - the depth
  of the hull's front surface on its pixel): how far behind the surface those cameras see.
Which depth would tell the hair the cameras see from the space a hull carved from one
side leaves around it (docs/DECISIONS.md, "How deep the seen hair lies").

With --missed, the result's strands of frame 0 too: the seen true hair it recalls and the
seen true hair it misses at (3 mm, 30 deg), and its own points that match true hair and
that do not, each with the quartiles of ld, of lh (height above the scalp, mm) and of
|tangent . scalp normal| (0: along the scalp, 1: standing off it), and the distance from a
missed point to the nearest reconstructed point.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import sys
from pathlib import Path

import numpy as np


def ray_depth(volume, points: np.ndarray, k: int) -> np.ndarray:
    """Per point: min over the cameras imaging it of z - (hull front depth on its pixel), m;
    inf where no camera images it."""
    best = np.full(len(points), np.inf)
    s = volume.depth_scale
    for cam, dm in zip(volume.cameras, volume.depth_maps[k]):
        uv, z = cam.project(points, return_depth=True)
        inside = (z > 0) & cam.in_image(uv)
        px = np.clip(np.floor((np.nan_to_num(uv) + 0.5) / s).astype(np.int64), 0,
                     np.array(dm.shape[::-1]) - 1)
        d = z - dm[px[:, 1], px[:, 0]]
        best = np.minimum(best, np.where(inside & np.isfinite(d), d, np.inf))
    return best


@functools.lru_cache(maxsize=1)
def _truth(capture_path: Path, result: Path):
    """The result's hull, the true hair of frame 0 resampled (points, tangents) and which of
    it two cameras see; once for seen_depths and where_missed."""
    from hairocl.accuracy import seen_twice
    from hairocl.capture import load_capture
    from hairocl.volume import Volume
    cap = load_capture(capture_path)
    gt = cap.groundtruth()
    if gt is None:
        raise SystemExit(f"{capture_path}: no groundtruth/strands.npz")
    with np.load(result / "stages" / "volume.npz") as z:
        vol = Volume.from_arrays(dict(z), cap.cameras)
    pts, tan, _ = _evaluate()._points(gt["positions"][:, 0].astype(np.float64))
    _, seen = seen_twice(cap, pts, 0)       # every true point: the hair hides itself
    return vol, pts, tan, seen


def _evaluate():
    """hairocl.evaluate the module (the package's name is the function)."""
    return importlib.import_module("hairocl.evaluate")


def seen_depths(capture_path: Path, result: Path) -> dict:
    """The percentiles (mm) of ld and ray depth over seen and unseen true hair of frame 0."""
    vol, pts, _, seen = _truth(capture_path, result)
    ld, rd = vol.ld(pts, 0) * 1e3, ray_depth(vol, pts, 0) * 1e3
    pct = lambda a: [round(float(x), 1) for x in np.percentile(a[np.isfinite(a)], [25, 50, 75, 90])] \
        if np.isfinite(a).any() else None  # noqa: E731
    return {"capture": str(capture_path), "seen_share": round(float(seen.mean()), 3),
            "ld_seen_mm": pct(ld[seen]), "ld_unseen_mm": pct(ld[~seen]),
            "ray_depth_seen_mm": pct(rd[seen]), "ray_depth_unseen_mm": pct(rd[~seen])}


def where_missed(capture_path: Path, result: Path) -> dict:
    """Seen true hair recalled / missed and our points matched / unmatched, frame 0: the
    quartiles of ld, lh (mm) and |t . grad lh|; each set's size."""
    from scipy.spatial import cKDTree
    from hairocl.strands import load_strands
    ev = _evaluate()
    vol, gp, gt, seen = _truth(capture_path, result)
    s = load_strands(result)
    rp, rt, _ = ev._points(s.positions[:, 0].astype(np.float64), s.point_count)
    if len(rp) == 0:
        raise SystemExit(f"{result}: no reconstructed points in frame 0")
    i = ev.THRESHOLDS.index((3e-3, 30.0))
    rtree = cKDTree(rp)
    recalled = ev._matched(gp[seen], gt[seen], rtree, rt)[i]
    matched = ev._matched(rp, rt, cKDTree(gp), gt)[i]

    def stats(p: np.ndarray, t: np.ndarray) -> dict:
        n = vol.gradient("lh", p)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        q = lambda a, f: [round(float(x) * f, 2) for x in np.percentile(a, [25, 50, 75])]  # noqa: E731
        return {"points": int(len(p)), "ld_mm": q(vol.ld(p, 0), 1e3), "lh_mm": q(vol.lh(p), 1e3),
                "standing": q(np.abs(np.sum(n * t, axis=1)), 1)} if len(p) else {"points": 0}
    S, T = gp[seen], gt[seen]
    gap = rtree.query(S[~recalled])[0] * 1e3 if (~recalled).any() else np.zeros(1)
    return {"capture": str(capture_path), "result": str(result),
            "recall": round(float(recalled.mean()), 3), "precision": round(float(matched.mean()), 3),
            "seen_recalled": stats(S[recalled], T[recalled]),
            "seen_missed": stats(S[~recalled], T[~recalled]),
            "ours_matched": stats(rp[matched], rt[matched]),
            "ours_unmatched": stats(rp[~matched], rt[~matched]),
            "missed_gap_mm": [round(float(x), 1) for x in np.percentile(gap, [25, 50, 75])]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.seen_depth", description=__doc__.split("\n")[0])
    ap.add_argument("capture", type=Path, help="a capture with groundtruth/ (and its masks)")
    ap.add_argument("result", type=Path, help="a result folder of that capture (stages/volume.npz)")
    ap.add_argument("--missed", action="store_true",
                    help="also where the result's strands miss the seen hair (needs strands.npz)")
    a = ap.parse_args(argv)
    print(json.dumps(seen_depths(a.capture, a.result)))
    if a.missed:
        print(json.dumps(where_missed(a.capture, a.result)))


if __name__ == "__main__":
    sys.exit(main())
