"""Where reconstructed motion departs from the truth's: ``python -m bench.motion CAPTURE OUT``.

Per arclength bin of the reconstructed hairs: the mean distance to the nearest true point in
frame 0, our and the truth's mean displacement from frame 0, the motion error, the one gain
g that best fits our displacement as g x the true one and what is left after it, and the
motion error with the truth shifted by a frame or two (a misaligned frame would show there);
and how far directions turn over the frames (mean |t_k - t_0|, ours and the truth's).
Figures quoted in docs/DECISIONS.md (drift's floor and the motion error).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.spatial import cKDTree

EDGES_MM = (0, 20, 40, 80, 120, 1000)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-30)


def _turning(G, R, counts, hh, ll) -> tuple[np.ndarray, np.ndarray]:
    """Per reconstructed point: mean over frames of |t_k - t_0| for our outgoing segment
    direction and for the true tangent at the true point nearest it in frame 0 (its sign
    taken from frame 0); NaN at a hair's last point."""
    last = ll + 1 >= counts[hh]
    nxt = np.minimum(ll + 1, R.shape[2] - 1)
    t_ours = _unit(R[hh, :, nxt] - R[hh, :, ll])
    si, pi = np.nonzero(np.isfinite(G[:, 0, :, 0]))
    gnext = np.minimum(pi + 1, G.shape[2] - 1)
    has_next = np.isfinite(G[si, 0, gnext, 0]) & (pi + 1 < G.shape[2])
    si2, pi2 = si[has_next], pi[has_next]
    _, nn = cKDTree(G[si2, 0, pi2]).query(R[hh, 0, ll])
    t_true = _unit(G[si2[nn], :, pi2[nn] + 1] - G[si2[nn], :, pi2[nn]])
    t_true *= np.sign(np.sum(t_true[:, :1] * t_ours[:, :1], axis=-1))[:, :, None]
    turn = lambda t: np.linalg.norm(t - t[:, :1], axis=-1)[:, 1:].mean(axis=1)  # noqa: E731
    a, b = turn(t_ours), turn(t_true)
    a[last] = np.nan
    b[last] = np.nan
    return a, b


def motion_table(G: np.ndarray, R: np.ndarray, counts: np.ndarray, Ls: float) -> list[dict]:
    """One row per arclength bin (see the module's docstring); G truth [S, F, P, 3],
    R ours [H, F, Q, 3] with counts[h] points, Ls our point spacing."""
    from hairocl.evaluate import nearest_true_points
    pairs = nearest_true_points(R, counts, G)
    if pairs is None:
        return []
    hh, ll, ts, tp, d0 = pairs
    ours, truth = R[hh, :, ll], G[ts, :, tp]
    dR, dG = ours - ours[:, :1], truth - truth[:, :1]
    b = np.digitize(ll * Ls, np.array(EDGES_MM) * 1e-3) - 1
    turn_ours, turn_truth = _turning(G, R, counts, hh, ll)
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
                     "gain": g, "left_after_gain_mm": np.linalg.norm(y - g * x, axis=-1).mean() * 1e3,
                     "turn_ours": float(np.nanmean(turn_ours[m])),
                     "turn_truth": float(np.nanmean(turn_truth[m]))})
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
            "left_after_gain_mm", "turn_ours", "turn_truth")
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r.get(k), float) else str(r.get(k, ""))
                                for k in keys) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
