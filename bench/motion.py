"""Where reconstructed motion departs from the truth's: ``python -m bench.motion CAPTURE OUT``.

Per arclength bin of the reconstructed hairs: the mean distance to the nearest true point in
frame 0, our and the truth's mean displacement from frame 0, the motion error, the one gain
g that best fits our displacement as g x the true one and what is left after it, and the
motion error with the truth shifted by a frame or two (a misaligned frame would show there).
Figures quoted in docs/DECISIONS.md (drift's floor and the motion error).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.spatial import cKDTree

EDGES_MM = (0, 20, 40, 80, 120, 1000)


def motion_table(G: np.ndarray, R: np.ndarray, counts: np.ndarray, Ls: float) -> list[dict]:
    """One row per arclength bin (see the module's docstring); G truth [S, F, P, 3],
    R ours [H, F, Q, 3] with counts[h] points, Ls our point spacing."""
    si, pi = np.nonzero(np.isfinite(G[:, 0, :, 0]))
    hh, ll = np.nonzero(np.arange(R.shape[2])[None] < counts[:, None])
    ours = R[hh, :, ll]
    d0, nn = cKDTree(G[si, 0, pi]).query(ours[:, 0])
    truth = G[si[nn], :, pi[nn]]
    dR, dG = ours - ours[:, :1], truth - truth[:, :1]
    b = np.digitize(ll * Ls, np.array(EDGES_MM) * 1e-3) - 1
    rows = []
    for i in range(len(EDGES_MM) - 1):
        m = b == i
        if not m.any():
            continue
        x, y = dG[m].reshape(-1, 3), dR[m].reshape(-1, 3)
        g = float(np.sum(x * y) / max(np.sum(x * x), 1e-30))
        rows.append({"bin_mm": f"{EDGES_MM[i]}-{EDGES_MM[i + 1]}", "points": int(m.sum()),
                     "d0_mm": d0[m].mean() * 1e3,
                     "ours_mm": np.linalg.norm(y, axis=-1).mean() * 1e3,
                     "truth_mm": np.linalg.norm(x, axis=-1).mean() * 1e3,
                     "error_mm": np.linalg.norm(y - x, axis=-1).mean() * 1e3,
                     "gain": g, "left_after_gain_mm": np.linalg.norm(y - g * x, axis=-1).mean() * 1e3})
    F = G.shape[1]
    for sh in (-2, -1, 1, 2):
        k = np.arange(max(0, -sh), min(F, F - sh))
        if len(k):
            err = np.linalg.norm(dR[:, k] - (truth[:, k + sh] - truth[:, :1]), axis=-1).mean()
            rows.append({"bin_mm": f"all, truth shifted {sh:+d}", "error_mm": err * 1e3})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.motion")
    ap.add_argument("capture")
    ap.add_argument("out", help="a result folder (strands.npz)")
    a = ap.parse_args(argv)
    import hairocl
    from hairocl.strands import load_strands
    cap = hairocl.load_capture(a.capture)
    gt = cap.groundtruth()
    if gt is None:
        ap.error(f"{a.capture}: no groundtruth/strands.npz")
    s = load_strands(a.out)
    Ls = float(np.nanmedian(np.linalg.norm(s.positions[:, 0, 1] - s.positions[:, 0, 0], axis=-1)))
    rows = motion_table(gt["positions"].astype(np.float64), s.positions.astype(np.float64),
                        s.point_count, Ls)
    keys = ("bin_mm", "points", "d0_mm", "ours_mm", "truth_mm", "error_mm", "gain",
            "left_after_gain_mm")
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r.get(k), float) else str(r.get(k, ""))
                                for k in keys) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
