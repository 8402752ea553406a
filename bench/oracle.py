"""Which stage costs the F1: one capture reconstructed with a stage's output replaced by
its truth: ``python -m bench.oracle CAPTURE [--stages RUN] [--rows R,...] [--json F]
[--set KEY=VALUE ...] [--device D]``.

Rows (frame 0 scored as `hairocl evaluate` scores it, at 3 mm and 30 deg):
- ``ours``: the pipeline as it is;
- ``orientation``: every map's angle, wherever a true strand is the front-most at a pixel,
  replaced by that strand's image angle (confidence as ours; the roots' initial directions
  read again from these maps): what a perfect filter bank would give;
- ``roots``: as many roots as ours, drawn (seeded) from the roots of the true hairs that
  two cameras see somewhere, each with its true first direction: what a perfect root
  stage would give;
- ``both``: the two together;
- ``observation``: the true roots, and Eq. 1-2's o at every tip replaced by the tangent of
  the nearest true hair (that frame's, within ``REACH``; empty farther off): what growth,
  its energy and its stop rules make of a perfect observation inside the volume.
Masks are the capture's own: a capture with masks given measures growth with perfect
keying, one without, growth after our keying (scored, as the accuracy benchmark scores it,
on the true masks it keeps in groundtruth/masks/). The volume is always ours (the hull carved
from those masks), so what ``both`` still misses is the volume's and growth's.
``--stages RUN`` reads the maps and the volume from RUN/stages (a result folder made with
``run.keep_stages`` from this capture at these parameters; not checked) instead of
computing them; the roots are found again.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROWS = ("ours", "orientation", "roots", "both", "observation")
KEY = "@3mm,30deg"
REACH = 5e-3     # m: a tip farther than this from all true hair observes nothing


class TrueObserver:
    """Stands in for hairocl.observe.Observer: o is the nearest true hair point's tangent
    (sign along the previous direction), from every camera, within REACH."""

    def __init__(self, capture, reach: float = REACH):
        from scipy.spatial import cKDTree
        from hairocl.evaluate import _points
        G = np.asarray(capture.groundtruth()["positions"], np.float64)
        self.cameras, self.reach = capture.n_cameras, reach
        self.frames = []
        for k in range(G.shape[1]):
            pts, tan, _ = _points(G[:, k])
            self.frames.append((cKDTree(pts), tan))

    def observe(self, points: np.ndarray, frames: np.ndarray, previous: np.ndarray,
                trust=None):
        o = np.zeros((len(points), 3), np.float32)
        used = np.zeros(len(points), np.int32)
        for k in np.unique(frames):
            i = np.flatnonzero(frames == k)
            tree, tan = self.frames[int(k)]
            d, nn = tree.query(points[i])
            t = tan[nn] * np.where(np.sum(tan[nn] * previous[i], axis=1) < 0, -1.0, 1.0)[:, None]
            near = d <= self.reach
            o[i[near]] = t[near]
            used[i[near]] = self.cameras
        return o, used, None


def true_maps(capture, theta: np.ndarray) -> tuple[np.ndarray, float]:
    """theta [F, C, H, W] with the front-most true strand's angle wherever there is one,
    and the share of pixels replaced."""
    from bench.accuracy import true_orientation
    G = capture.groundtruth()["positions"]
    out = np.array(theta, copy=True)
    replaced = 0
    F, C = theta.shape[:2]
    for k in range(F):
        for j, cam in enumerate(capture.cameras):
            t = true_orientation(cam, np.asarray(G[:, k], np.float64))
            ok = np.isfinite(t)
            out[k, j][ok] = t[ok]
            replaced += int(ok.sum())
    return out, replaced / theta[..., 0, 0].size / theta[0, 0].size


def true_roots(capture, n: int, seed: int = 0):
    """n roots drawn from the true hairs that two cameras see somewhere (frame 0; the hairs
    the score counts): positions, true first directions; normals along the direction from
    the scalp centre."""
    from hairocl.accuracy import seen_twice
    from hairocl.evaluate import _points
    from hairocl.roots import Roots
    G = np.asarray(capture.groundtruth()["positions"][:, 0], np.float64)
    pts, _, owner = _points(G)
    masked, seen = seen_twice(capture, pts, 0)
    shown = np.zeros(len(G), bool)
    shown[owner[masked & seen]] = True
    a, b = G[:, 0], G[:, 1]
    ok = shown & np.isfinite(a).all(1) & np.isfinite(b).all(1) & (np.linalg.norm(b - a, axis=1) > 0)
    idx = np.flatnonzero(ok)
    idx = np.sort(np.random.default_rng(seed).choice(idx, min(n, len(idx)), replace=False))
    p, d = a[idx], b[idx] - a[idx]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = capture.scalp_centre if capture.scalp_centre is not None \
        else np.asarray(capture.scalp.bounding_sphere.primitive.center)
    nrm = p - centre
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return Roots(p, d, nrm, nrm.copy(), np.full(len(p), -1, np.int32), np.ones(len(p), bool))


def staged(run: Path, capture):
    """(labels, theta, confidence, volume) from a result folder's stages."""
    from hairocl.volume import Volume
    s = run / "stages"
    with np.load(s / "maps.npz") as z:
        labels, theta, conf = z["labels"], z["theta"], z["confidence"]
    with np.load(s / "volume.npz") as z:
        volume = Volume.from_arrays(dict(z), capture.cameras)
    return labels, theta, conf, volume


def measure_row(pipe, capture, labels, theta, conf, volume, roots, observer=None) -> dict:
    """Grow (with this observer in place of Eq. 1-2's, if given), finish and score frame 0."""
    from hairocl.evaluate import evaluate
    from hairocl.pipeline import Growth, Prepared
    from hairocl.strands import SegmentStep, grow
    if observer is None:
        g = pipe.grow(Prepared(labels, theta, conf, volume, roots))
    else:
        step = SegmentStep(volume, volume.occupancy.shape[0], pipe.config.growth, pipe.rt)
        g = Growth(*grow(volume, roots, theta, conf, pipe.config, pipe.rt, progress=False,
                         machinery=(observer, step), labels=labels))
    strands = pipe.finish(g, roots, labels)
    m = evaluate(strands, capture, frames=[0])
    return {"f1" + KEY: m["f1" + KEY], "precision" + KEY: m["precision" + KEY],
            "recall" + KEY: m["recall" + KEY], "length_ratio": m["length_ratio"],
            "angle_error_deg": m["angle_error_deg"], "hairs": m["hairs"],
            "stub_share": strands.report.get("stub_share")}


def oracle(capture_path: Path, rows=ROWS, stages: Path | None = None,
           overrides: list[str] | None = None, progress: bool = False, device=None) -> dict:
    """The rows' measures for one capture."""
    import hairocl
    from hairocl.config import Config
    from hairocl.pipeline import Pipeline
    from hairocl.roots import roots as find_roots
    capture = hairocl.load_capture(capture_path)
    if capture.groundtruth() is None:
        raise ValueError(f"{capture_path}: no groundtruth/strands.npz to score against")
    truth = capture               # scored on the true masks: a keying capture keeps them apart
    if (Path(capture_path) / "groundtruth" / "masks").is_dir():
        truth = hairocl.load_capture(hairocl.synth.with_true_masks(capture_path))
    config = Config().with_overrides(list(overrides or []))
    pipe = Pipeline(capture, config, device, progress=progress)
    if stages is not None:
        labels, theta, conf, volume = staged(stages, capture)
        ours = find_roots(capture, volume, labels, config, pipe.rt, maps=(theta[:1], conf[:1]))
    else:
        p = pipe.prepare()
        labels, theta, conf, volume, ours = p.labels, p.theta, p.confidence, p.volume, p.roots
    out = {"capture": capture.name, "path": str(capture_path), "roots": len(ours),
           "overrides": list(overrides or []), "rows": {}}
    true_theta = None
    for row in rows:
        th, r = theta, ours
        if row in ("orientation", "both"):
            if true_theta is None:
                true_theta, out["orientation_replaced_share"] = true_maps(capture, theta)
            th = true_theta
            if row == "orientation":
                r = find_roots(capture, volume, labels, config, pipe.rt,
                               maps=(true_theta[:1], conf[:1]))
        if row in ("roots", "both", "observation"):
            r = true_roots(truth, len(ours))
        observer = TrueObserver(capture) if row == "observation" else None
        out["rows"][row] = measure_row(pipe, truth, labels, th, conf, volume, r, observer)
        if progress:
            print(f"{capture.name} {row}: F1 {out['rows'][row]['f1' + KEY]:.3f}",
                  file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.oracle", description=__doc__.split("\n")[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--stages", type=Path, help="a result folder whose stages to read")
    ap.add_argument("--rows", default=",".join(ROWS), help=f"any of {', '.join(ROWS)}")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", type=Path, help="append the measures here as one line")
    ap.add_argument("--device", help="an OpenCL device, as hairocl's --device takes it")
    a = ap.parse_args(argv)
    rows = [r.strip() for r in a.rows.split(",") if r.strip()]
    bad = [r for r in rows if r not in ROWS]
    if bad:
        print(f"bench.oracle: unknown row {bad[0]!r} (rows: {', '.join(ROWS)})", file=sys.stderr)
        return 2
    try:
        out = oracle(a.capture, rows, a.stages, a.set, progress=True, device=a.device)
    except (ValueError, FileNotFoundError) as exc:
        print(f"bench.oracle: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
