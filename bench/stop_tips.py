"""Whether each stop rule ended hairs too early: ``python -m bench.stop_tips CAPTURE RESULT
[--json F]``.

For frame 0 of a capture with ground truth and a result folder made from it (with its
stages kept: OUT/stages/growth.npz holds every grown hair and the rule that ended it), per
stop reason (hairocl.strands.STOP_REASONS): how many hairs it ended, their median length,
the share whose tip lies within 3 mm of true hair, and for those, how much true hair runs on
past the nearest true point (median, and the share with more than 20 mm left). A rule that
ends hairs on true hair with much of it left stops them too early; one whose tips lie near
true tips, or off the hair, is right (docs/DECISIONS.md, "The hair-label window").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NEAR = 3e-3      # (m) a tip this close to true hair is on it (evaluate's F1 distance)
LEFT = 20e-3     # (m) true hair left past a tip beyond this counts as an early stop
SPACING = 1e-3   # (m) the true hair resampled at this spacing


def true_points(positions: np.ndarray, count: np.ndarray, spacing: float = SPACING
                ) -> tuple[np.ndarray, np.ndarray]:
    """True hair of one frame ([S, P, 3], point counts [S]) resampled every ``spacing``:
    points [n, 3] and the true hair left past each, to its tip (m)."""
    pts, left = [], []
    for h in range(len(positions)):
        p = np.asarray(positions[h, :count[h]], np.float64)
        if len(p) < 2:
            continue
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        s = np.linspace(0.0, arc[-1], max(2, int(arc[-1] / spacing) + 1))
        pts.append(np.stack([np.interp(s, arc, p[:, k]) for k in range(3)], axis=1))
        left.append(arc[-1] - s)
    if not pts:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(pts), np.concatenate(left)


def stop_tips(tips: np.ndarray, lengths: np.ndarray, stop: np.ndarray, truth: np.ndarray,
              truth_left: np.ndarray) -> dict:
    """Per stop reason: hairs, median length (mm), share of tips within NEAR of true hair,
    and for those the median true hair left (mm) and the share with more than LEFT left.
    tips [R, 3], lengths [R] (m), stop [R] codes; truth, truth_left as true_points gives."""
    from scipy.spatial import cKDTree
    from hairocl.strands import STOP_REASONS
    tree = cKDTree(truth) if len(truth) else None
    out = {}
    for code, name in enumerate(STOP_REASONS):
        sel = np.flatnonzero(stop == code)
        row = {"hairs": int(len(sel))}
        if len(sel) and tree is not None:
            d, i = tree.query(tips[sel])
            near = d < NEAR
            row["length_mm"] = round(float(np.median(lengths[sel])) * 1e3, 1)
            row["near_share"] = round(float(near.mean()), 4)
            if near.any():
                left = truth_left[i[near]]
                row["left_mm"] = round(float(np.median(left)) * 1e3, 1)
                row["early_share"] = round(float(np.mean(left > LEFT)), 4)
        out[name] = row
    return out


def measure(capture, result: Path) -> dict:
    """stop_tips for frame 0 of a result folder's grown hairs (its stages/growth.npz)."""
    gt = capture.groundtruth()
    if gt is None:
        raise ValueError(f"{capture.path}: no groundtruth/strands.npz to compare with")
    path = Path(result) / "stages" / "growth.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file is missing (run with run.keep_stages = true)")
    with np.load(path) as z:
        pos, count, stop = z["positions"], z["count"], z["stop"]
    keep = count >= 2          # hairs of one point are the dropped stubs
    idx = np.flatnonzero(keep)
    tips = pos[idx, 0, count[idx] - 1].astype(np.float64)
    truth, left = true_points(gt["positions"][:, 0], gt["point_count"])
    return stop_tips(tips, (count[idx] - 1) * segment_length(Path(result)), stop[idx],
                     truth, left)


def segment_length(result: Path) -> float:
    """The run's growth.segment_length (m), from its report.json (the default without one)."""
    from hairocl.strands import run_segment_length
    rp = result / "report.json"
    return run_segment_length(json.loads(rp.read_text()).get("config", {}) if rp.is_file() else {})


def main(argv=None) -> int:
    import hairocl
    ap = argparse.ArgumentParser(prog="python -m bench.stop_tips", description=__doc__.split("\n")[0])
    ap.add_argument("capture")
    ap.add_argument("result", help="the result folder (with its stages)")
    ap.add_argument("--json", help="append the measures here as one line")
    a = ap.parse_args(argv)
    rows = measure(hairocl.load_capture(a.capture), Path(a.result))
    print(f"{'stop reason':16s} {'hairs':>6s} {'len mm':>7s} {'on true':>8s} {'left mm':>8s} {'>20 mm':>7s}")
    for name, r in rows.items():
        if r["hairs"]:
            print(f"{name:16s} {r['hairs']:6d} {r.get('length_mm', 0):7.0f} "
                  f"{r.get('near_share', 0):8.2f} {r.get('left_mm', float('nan')):8.0f} "
                  f"{r.get('early_share', float('nan')):7.2f}")
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps({"capture": str(a.capture), "result": str(a.result),
                                "stop_tips": rows}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
