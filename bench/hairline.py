"""Where a capture's hair grows on its head mesh, against the scalp region the roots keep:
``python -m bench.hairline CAPTURE [--width DEG] [--json F]``.

For a capture with ground truth (its true masks are used when it has them beside it), by
bands of polar angle from up about the head centre the roots use (`hairocl.roots.
root_centre`): how many true roots lie in the band, and how many candidate roots the
whole mesh would give there (every Saff-Kuijlaars ray hit whose most fronto-parallel
camera labels it hair, the scalp region ignored), with their median distance to the
nearest true root and the share within 5 mm. A band whose candidates lie within a few mm
of true roots is hair the region should take in; one whose candidates lie tens of mm away
is skin under hanging hair, which a hair mask cannot tell from scalp (docs/DECISIONS.md,
"Where the hairline lies").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NEAR = 5e-3   # m: a candidate this close to a true root is on the true scalp


def polar_deg(points: np.ndarray, centre: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Polar angle (deg) of each point from up, about centre."""
    d = np.asarray(points, np.float64) - centre
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    return np.degrees(np.arccos(np.clip(d @ u, -1.0, 1.0)))


def band_table(candidate_polar: np.ndarray, candidate_gap: np.ndarray,
               true_polar: np.ndarray, width: float = 10.0) -> list[dict]:
    """Rows per polar band [lo, lo + width) holding a candidate or a true root: counts, the
    candidates' median distance to a true root (mm) and their share within NEAR."""
    rows = []
    for lo in np.arange(0.0, 180.0, width):
        hi = lo + width
        last = hi >= 180.0
        c = (candidate_polar >= lo) & ((candidate_polar <= hi) if last else (candidate_polar < hi))
        t = (true_polar >= lo) & ((true_polar <= hi) if last else (true_polar < hi))
        if not (c.any() or t.any()):
            continue
        gap = candidate_gap[c]
        rows.append({"polar_deg": [float(lo), float(hi)], "true_roots": int(t.sum()),
                     "candidates": int(c.sum()),
                     "gap_mm": round(float(np.median(gap)) * 1e3, 1) if len(gap) else None,
                     "near_share": round(float(np.mean(gap < NEAR)), 3) if len(gap) else None})
    return rows


def hairline(capture_path: Path, width: float = 10.0) -> dict:
    """The band table of one capture, with its true roots' polar percentiles."""
    from scipy.spatial import cKDTree
    import hairocl
    from hairocl.roots import root_centre, roots
    from hairocl.segment import segment
    cap = hairocl.load_capture(capture_path)
    if cap.mask_paths is None:           # keyed: the labels come from the true masks
        cap = hairocl.load_capture(hairocl.synth.with_true_masks(capture_path))
    gt = cap.groundtruth()
    if gt is None:
        raise SystemExit(f"{capture_path}: no groundtruth/strands.npz")
    tr = gt["positions"][:, 0, 0].astype(np.float64)
    tr = tr[np.isfinite(tr).all(axis=1)]
    everywhere = hairocl.Config().with_overrides(["roots.scalp_polar_max=180",
                                                  "roots.scalp_polar_back=180"])
    cand = roots(cap, None, segment(cap), everywhere).positions
    up = np.asarray(cap.up, np.float64) / np.linalg.norm(cap.up)
    centre = root_centre(cap, up)
    gap = cKDTree(tr).query(cand)[0] if len(cand) else np.zeros(0)
    tp = polar_deg(tr, centre, up)
    return {"capture": str(capture_path), "scalp_kind": cap.scalp_kind,
            "true_root_polar_deg": [round(float(x), 1) for x in np.percentile(tp, [50, 90, 99])],
            "bands": band_table(polar_deg(cand, centre, up), gap, tp, width)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.hairline", description=__doc__.split("\n")[0])
    ap.add_argument("capture", type=Path, help="a capture with groundtruth/")
    ap.add_argument("--width", type=float, default=10.0, help="band width, degrees")
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    res = hairline(a.capture, a.width)
    print(f"{res['capture']} ({res['scalp_kind']}): true roots' polar angle, median / 90% / 99%: "
          f"{res['true_root_polar_deg']}")
    for r in res["bands"]:
        lo, hi = r["polar_deg"]
        print(f"  {lo:5.0f}-{hi:3.0f} deg: true roots {r['true_roots']:6d}  candidates "
              f"{r['candidates']:5d}  gap {r['gap_mm']} mm  within 5 mm {r['near_share']}")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    sys.exit(main())
