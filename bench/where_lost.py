"""Where along its hairs a result loses precision, and which way its stray points are off:
``python -m bench.where_lost CAPTURE RESULT [--json F]``.

For frame 0 of a capture with ground truth and a result folder made from it, with the
points `hairocl evaluate` scores (strands resampled at 1 mm, matched at 3 mm and 30 deg):
- precision by band of arc length from the root and of distance to the tip (share of the
  result's points in the band, and the share of those that match true hair);
- the unmatched points split in two: those with true hair within 3 mm but none at a
  matching angle (the direction is wrong), and those with none within 3 mm (the place is);
- for the misplaced ones within 20 mm of true hair: how the offset to the nearest true
  point lines up with the rig's mean line of sight (|cos|, 1: straight along it, which a
  hull carved from one side leaves loosest) and the share whose true hair lies farther
  from the cameras than the point (the result sits in front of the hair).
It says which part of a hair, and which stage, costs the precision (docs/DECISIONS.md,
"Where precision is lost").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT_BANDS_MM = (0, 10, 30, 60, 100, 150, 300, 10_000)
TIP_BANDS_MM = (0, 10, 30, 60, 10_000)
MATCH = (3e-3, 30.0)   # (m, deg): the threshold evaluate's F1 at (3 mm, 30 deg) uses
FAR_MM = 20.0     # misplaced points farther than this from any true hair are not described


def arc_lengths(owner: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length from the root and to the tip (m) of resampled points whose hair index is
    owner (ascending within a hair, one point every spacing, as evaluate's _points gives)."""
    owner = np.asarray(owner)
    if len(owner) == 0:
        return np.zeros(0), np.zeros(0)
    start = np.r_[True, owner[1:] != owner[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(len(owner)), 0))
    index = np.arange(len(owner)) - first
    counts = np.bincount(owner)
    return index * spacing, (counts[owner] - 1 - index) * spacing


def band_rows(values_mm: np.ndarray, matched: np.ndarray, edges: tuple) -> list[dict]:
    """Per band [lo, hi) of values_mm holding points: their share of all and precision."""
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        k = (values_mm >= lo) & (values_mm < hi)
        if k.any():
            rows.append({"mm": [lo, hi], "share": round(float(k.mean()), 4),
                         "precision": round(float(matched[k].mean()), 4)})
    return rows


def offsets(points: np.ndarray, nearest: np.ndarray, centres: np.ndarray) -> dict:
    """How the offsets points -> nearest (true) points line up with the rig's mean line of
    sight: median |cos|, the share over 0.7, and the share of nearest points farther from
    the cameras' mean centre than their point (the point lies in front of the hair)."""
    if len(points) == 0:
        return {"points": 0, "view_cos_median": None, "view_cos_over_0.7": None,
                "in_front_share": None}
    v = nearest - points
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    sight = points - np.mean(centres, axis=0)
    sight /= np.maximum(np.linalg.norm(sight, axis=1, keepdims=True), 1e-12)
    c = np.sum(v * sight, axis=1)
    return {"points": int(len(points)), "view_cos_median": round(float(np.median(np.abs(c))), 3),
            "view_cos_over_0.7": round(float(np.mean(np.abs(c) > 0.7)), 3),
            "in_front_share": round(float(np.mean(c > 0)), 3)}


def where_lost(rec_pts: np.ndarray, rec_tan: np.ndarray, owner: np.ndarray,
               true_pts: np.ndarray, true_tan: np.ndarray, centres: np.ndarray,
               spacing: float) -> dict:
    """The measures above for resampled result points (with hair index owner) against
    resampled true points, at MATCH."""
    from scipy.spatial import cKDTree
    from hairocl.evaluate import _matched
    tree = cKDTree(true_pts)
    matched = _matched(rec_pts, rec_tan, tree, true_tan, thresholds=(MATCH,))[0]
    dist, nn = tree.query(rec_pts, workers=-1) if len(rec_pts) else (np.zeros(0), np.zeros(0, int))
    near = dist <= MATCH[0]
    s_root, s_tip = arc_lengths(owner, spacing)
    stray = ~near & (dist <= FAR_MM * 1e-3)
    n = max(len(rec_pts), 1)
    return {"points": int(len(rec_pts)), "precision": round(float(matched.mean()) if len(rec_pts) else 0.0, 4),
            "from_root": band_rows(s_root * 1e3, matched, ROOT_BANDS_MM),
            "from_tip": band_rows(s_tip * 1e3, matched, TIP_BANDS_MM),
            "wrong_direction_share": round(float(np.sum(near & ~matched)) / n, 4),
            "misplaced_share": round(float(np.sum(~near)) / n, 4),
            "misplaced_median_mm": (round(float(np.median(dist[~near])) * 1e3, 2)
                                    if (~near).any() else None),
            "misplaced_offsets": offsets(rec_pts[stray], true_pts[nn[stray]], centres)}


def measure_strands(strands, capture) -> dict:
    """where_lost for frame 0 of strands against a capture's ground truth."""
    from hairocl.evaluate import SPACING, _points
    gt = capture.groundtruth()
    if gt is None:
        raise ValueError(f"{capture.path}: no groundtruth/strands.npz to measure against")
    gp, gtan, _ = _points(np.asarray(gt["positions"][:, 0], np.float64))
    rp, rtan, owner = _points(strands.positions[:, 0].astype(np.float64), strands.point_count)
    centres = np.array([cam.center for cam in capture.cameras])
    return where_lost(rp, rtan, owner, gp, gtan, centres, SPACING)


def summary(measures: dict) -> dict:
    """The few keys of where_lost that `python -m bench accuracy` writes on every line."""
    first = next((r for r in measures["from_root"] if r["mm"][0] == 0), None)
    return {"precision_first_10mm": first["precision"] if first else None,
            "wrong_direction_share": measures["wrong_direction_share"],
            "misplaced_share": measures["misplaced_share"],
            "misplaced_in_front_share": measures["misplaced_offsets"]["in_front_share"]}


def measure(capture_path: Path, result_path: Path) -> dict:
    """where_lost for frame 0 of a result folder against its capture's ground truth."""
    import hairocl
    cap = hairocl.load_capture(capture_path)
    out = measure_strands(hairocl.load_strands(result_path), cap)
    return {"capture": cap.name, "result": str(result_path), **out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.where_lost", description=__doc__.split("\n")[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("result", type=Path)
    ap.add_argument("--json", type=Path, help="also write the measures here")
    a = ap.parse_args(argv)
    try:
        out = measure(a.capture, a.result)
    except (ValueError, FileNotFoundError) as exc:
        print(f"bench.where_lost: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(out, indent=1)
    print(text)
    if a.json:
        a.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
