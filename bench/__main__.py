"""Benchmark harness: ``python -m bench STAGE [--size small|paper] [--json FILE]``.

Each record: {"stage", "metric", "unit", "ours", "peer", "peer_name", "ratio", "device",
"params"}; ratio = ours / peer for throughputs (higher is better for us). Timings take a
warm-up, then the median of several repeats, synchronized inside the timed region.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench.presets import preset_capture

STAGES = ("orientation", "volume", "growth", "reconstruct", "scale")
ALL = ("orientation", "volume", "growth")   # what `all` runs; reconstruct and scale take minutes


def timed(fn, repeats: int = 3, warmup: int = 1) -> tuple[float, float]:
    """Median and spread (max - min) of wall time over repeats, after warm-up calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), max(ts) - min(ts)


def bench_orientation(size: str, device) -> list[dict]:
    import cv2
    from hairocl.config import OrientationConfig
    from hairocl.orientation import OrientationBank
    cfg = OrientationConfig()
    shape = (480, 640) if size == "paper" else (180, 240)
    n = 2 if size == "paper" else 4
    rng = np.random.default_rng(0)
    imgs = rng.random((n,) + shape).astype(np.float32)
    bank = OrientationBank(cfg, device)
    t_ours, spread = timed(lambda: bank(imgs), repeats=3)
    px = n * shape[0] * shape[1]
    kernels = [[b.kernels(cfg.angles).astype(np.float32) for b in group]
               for group in bank.banks]          # per scale: one bank, or a quadrature pair

    def peer():  # the same bank with cv2.filter2D: K angles x scales, argmax, better scale
        for im in imgs:       # (orientation.scales = "sum": the scales' curves added first)
            best_peak = best_arg = None
            curves = [np.sqrt(sum(np.stack([cv2.filter2D(im, -1, k,
                                                         borderType=cv2.BORDER_REPLICATE) ** 2
                                            for k in ks]) for ks in group)) for group in kernels]
            if cfg.scales == "sum":
                curves = [sum(curves)]
            for F in curves:
                arg, peak = F.argmax(0), F.max(0) - F.min(0)
                if best_peak is None:
                    best_peak, best_arg = peak, arg
                else:
                    win = peak > best_peak
                    best_arg = np.where(win, arg, best_arg)
                    best_peak = np.where(win, peak, best_peak)
    t_peer, _ = timed(peer, repeats=1, warmup=0)
    nb = 2 * cfg.harmonics
    # per pixel, scale and parity: half the taps (mirror pairs) x (1 add + NB FMAs), then
    # the curve twice (argmax, variance) at NB FMAs per angle and parity plus ~8 flops of
    # analysis (and the pair's energy, 3 more); summed scales share the largest's taps and
    # one analysis
    summed = cfg.scales == "sum"
    big = max(len(g[0].taps) for g in bank.banks)
    scale_taps = [big if summed else len(g[0].taps) for g in bank.banks]
    taps = sum(scale_taps)
    curves = [2 * nb * len(g) + 3 * (len(g) - 1) + int(summed) for g in bank.banks]
    flops = sum(len(g) * t // 2 * (1 + 2 * nb) for g, t in zip(bank.banks, scale_taps)) \
        + sum(cfg.angles * (2 * c + 8) for c in ([sum(curves)] if summed else curves))
    dev = bank.rt.name
    peak = _peak_flops(bank.rt)
    params = {"angles": cfg.angles, "wavelengths": cfg.wavelengths, "elongation": cfg.elongation,
              "filter": cfg.filter, "scales": cfg.scales,
              "harmonics": cfg.harmonics, "images": n, "shape": list(shape), "taps": taps}
    recs = [
        {"stage": "orientation", "metric": "throughput", "unit": "Mpixel/s",
         "ours": px / t_ours / 1e6, "peer": px / t_peer / 1e6, "peer_name": "cv2.filter2D bank",
         "ratio": t_peer / t_ours, "device": dev, "params": params | {"spread_s": spread}},
        {"stage": "orientation", "metric": "flops per pixel", "unit": "flop", "ours": flops,
         "peer": None, "peer_name": "", "ratio": None, "device": dev, "params": params},
        {"stage": "orientation", "metric": "time at device peak (floor)", "unit": "s/Mpixel",
         "ours": t_ours / px * 1e6, "peer": flops * 1e6 / peak, "peer_name": "floor at peak",
         "ratio": (flops * 1e6 / peak) / (t_ours / px * 1e6), "device": dev,
         "params": params | {"peak_flops": peak}},
    ]
    return recs + _orientation_accuracy(size, bank, dev, params)


def _record(metric, unit, ours, target, dev, params, stage="orientation"):
    return {"stage": stage, "metric": metric, "unit": unit, "ours": ours, "peer": target,
            "peer_name": "target", "ratio": None, "device": dev, "params": params}


def _orientation_accuracy(size, bank, dev, params) -> list[dict]:
    """Line gratings, and a synthetic capture: angle error and segmentation IoU."""
    import tempfile
    import hairocl
    from hairocl.accuracy import line_angle_errors, orientation_error, segmentation_iou
    from hairocl.segment import key_image
    err, conf = line_angle_errors(bank.rt, bank.config)
    top = conf >= np.median(conf, axis=1, keepdims=True)
    recs = [_record("line angle error, median (confident half)", "deg",
                    float(np.median(err[top])), 1.0, dev, params),
            _record("line angle error, p95 (confident half)", "deg",
                    float(np.percentile(err[top], 95)), 3.0, dev, params),
            _record("line angle error, p95 (all pixels)", "deg",
                    float(np.percentile(err, 95)), None, dev, params)]
    with tempfile.TemporaryDirectory() as tmp:
        preset = "paper" if size == "paper" else "small"
        path = hairocl.synth.make_capture(Path(tmp) / "cap", preset, progress=False,
                                          frames=1)
        cap = hairocl.load_capture(path)
        errs, ious = [], []
        for j in range(cap.n_cameras):
            img, truth = cap.image(j, 0), cap.mask(j, 0)
            keyed = key_image(img)
            ious.append(segmentation_iou(keyed, truth))
            m = bank(img[None], keyed[None])
            errs.append(orientation_error(cap, m.theta[0], m.confidence[0], keyed, j, 0))
        e = np.concatenate(errs)
        hair, sil = np.mean(ious, axis=0)
        cp = params | {"capture": f"synth {preset}, frame 0, {cap.n_cameras} views, keyed masks"}
        recs += [_record("capture angle error, median (top half confidence)", "deg",
                         float(np.median(e)), 8.0, dev, cp),
                 _record("hair IoU (keying vs truth)", "1", float(hair), 0.95, dev, cp,
                         stage="segment"),
                 _record("silhouette IoU (keying vs truth)", "1", float(sil), 0.98, dev, cp,
                         stage="segment")]
    return recs


def numpy_carve(cams, dist, grid, min_views: int, slack: float) -> np.ndarray:
    """The peer: the same carve rule, vectorized over voxels with NumPy (float32)."""
    F, C, H, W = dist.shape
    idx = np.stack(np.meshgrid(*(np.arange(n, dtype=np.float32) for n in grid.shape),
                               indexing="ij"), -1).reshape(-1, 3)
    p = grid.origin.astype(np.float32) + (idx + 0.5) * np.float32(grid.voxel_size)
    foot = np.float32(grid.voxel_size * np.sqrt(3) / 2)
    out = np.empty((F, len(p)), bool)
    proj = []
    for c in cams:  # projections do not change between frames: the peer may reuse them
        pc = p @ c.R.T.astype(np.float32) + c.t.astype(np.float32)
        z = pc[:, 2]
        xn, yn = pc[:, 0] / z, pc[:, 1] / z
        xd, yd = c.distort(xn, yn)
        u = c.K[0, 0] * xd + c.K[0, 1] * yd + c.K[0, 2]
        v = c.K[1, 1] * yd + c.K[1, 2]
        seen = (z > 1e-9) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
        pix = (np.clip(np.floor(v + 0.5), 0, H - 1).astype(np.int64) * W
               + np.clip(np.floor(u + 0.5), 0, W - 1).astype(np.int64))
        proj.append((seen, pix, foot * c.K[0, 0] / np.where(z > 0, z, 1) + slack))
    for f in range(F):
        keep = np.ones(len(p), bool)
        views = np.zeros(len(p), np.int32)
        for j, (seen, pix, r) in enumerate(proj):
            d = dist[f, j].reshape(-1)[pix]
            keep &= ~(seen & (d > r))
            views += seen
        out[f] = keep & (views >= min_views)
    return out.reshape((F,) + tuple(grid.shape))


def bench_volume(size: str, device) -> list[dict]:
    import tempfile
    import hairocl
    from hairocl.config import Config
    from scipy.ndimage import distance_transform_edt
    from hairocl.volume import (Carver, surface, auto_depth_scale, box_grid, carve,
                                depth_map, hull_mesh, silhouette_distance)
    cfg = Config().volume
    recs = []
    with tempfile.TemporaryDirectory() as tmp:
        preset = "paper" if size == "paper" else "small"
        path = hairocl.synth.make_capture(Path(tmp) / "cap", preset, progress=False, frames=2)
        cap = hairocl.load_capture(path)
        labels = np.stack([[cap.mask(j, k) for k in range(cap.n_frames)]
                           for j in range(cap.n_cameras)])
        dist = np.ascontiguousarray(silhouette_distance(labels).transpose(1, 0, 2, 3))
        grid = box_grid(cap, cfg)
        carver = Carver(cap.cameras, grid, cfg.min_views, device, cfg.silhouette_slack)
        t_ours, spread = timed(lambda: carver(dist), repeats=3)
        t_peer, _ = timed(lambda: numpy_carve(cap.cameras, dist, grid, cfg.min_views,
                                              cfg.silhouette_slack), repeats=1, warmup=0)
        tests = dist.shape[0] * dist.shape[1] * int(np.prod(grid.shape))
        dev = carver.rt.name
        params = {"capture": f"synth {preset}", "frames": cap.n_frames,
                  "cameras": cap.n_cameras, "grid": list(grid.shape),
                  "voxel_mm": grid.voxel_size * 1e3}
        recs.append({"stage": "volume", "metric": "carve throughput", "unit": "Gtest/s",
                     "ours": tests / t_ours / 1e9, "peer": tests / t_peer / 1e9,
                     "peer_name": "NumPy carve (vectorized)", "ratio": t_peer / t_ours,
                     "device": dev, "params": params | {"spread_s": spread}})
        vol = carve(cap, labels, Config(), device)
        occ = vol.occupancy[0]
        surf = surface(occ)
        t_edt, _ = timed(lambda: distance_transform_edt(~surf, sampling=vol.voxel_size,
                                                        return_indices=True), repeats=2)
        t_plain, _ = timed(lambda: distance_transform_edt(~surf, sampling=vol.voxel_size),
                           repeats=2)
        recs.append({"stage": "volume", "metric": "distance field + nearest surface voxel",
                     "unit": "Mvoxel/s", "ours": occ.size / t_edt / 1e6,
                     "peer": occ.size / t_plain / 1e6,
                     "peer_name": "scipy EDT, distances only", "ratio": t_plain / t_edt,
                     "device": "host (scipy EDT with indices)",
                     "params": params | {"cropped_grid": list(occ.shape)}})
        mesh = hull_mesh(occ, vol.grid)
        scale = auto_depth_scale(cap.cameras, vol.grid)
        t_dm, _ = timed(lambda: [depth_map(mesh, c, scale) for c in cap.cameras], repeats=2)
        recs.append({"stage": "volume", "metric": "depth maps", "unit": "maps/s",
                     "ours": cap.n_cameras / t_dm, "peer": None, "peer_name": "",
                     "ratio": None, "device": "host (embree)",
                     "params": params | {"depth_scale": scale, "faces": len(mesh.faces)}})
        per_frame = (vol.nbytes() - vol.lh_field.nbytes) / cap.n_frames
        recs.append({"stage": "volume", "metric": "host memory per frame", "unit": "MiB",
                     "ours": per_frame / 2**20, "peer": 4096 / 30, "peer_name": "4 GiB / 30 frames",
                     "ratio": None, "device": "host", "params": params})
    return recs


def bench_growth(size: str, device) -> list[dict]:
    """Segment steps (hair x frame x segment) per second: the LM kernel against SciPy's
    least_squares(method='lm', default tolerances) on the same residuals
    (tests/reference_growth.py), on random problems with smooth random fields."""
    from tests.reference_growth import energy, random_fields as _fields, \
        random_problem as _problem, solve_reference
    from hairocl.config import GrowthConfig
    from hairocl.growth import SegmentStep, initial_directions
    rng = np.random.default_rng(0)
    F = 30 if size == "paper" else 8
    H = 5000 if size == "paper" else 1000
    vol = _fields(rng, F)
    cfg = GrowthConfig()
    step = SegmentStep(vol, F, cfg, device)
    P, prev, o, has_o, grown, segment = _problem(rng, H, F)
    t_ours, spread = timed(lambda: step(P, prev, o, has_o, grown, segment), repeats=3)
    d, E, iters = step(P, prev, o, has_o, grown, segment)
    init = initial_directions(o, has_o, prev)
    sample = 5
    t0 = time.perf_counter()
    e_ref = []
    for i in range(sample):
        args = (P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol, cfg)
        e_ref.append(energy(solve_reference(init[i], *args, tol=1e-8), *args))
    t_peer = (time.perf_counter() - t0) / sample
    e_ours = [energy(d[i].astype(np.float64), P[i], prev[i], o[i], has_o[i], grown[i],
                     segment[i], vol, cfg) for i in range(sample)]
    params = {"frames": F, "hairs": H, "peer_sample": sample, "iterations_median": float(np.median(iters)),
              "energy_ours_over_ref": float(np.mean(np.array(e_ours) / np.array(e_ref)))}
    return [{"stage": "growth", "metric": "segment steps", "unit": "hair-frame/s",
             "ours": H * F / t_ours, "peer": F / t_peer, "peer_name": "scipy least_squares lm",
             "ratio": (H * F / t_ours) / (F / t_peer), "device": step.rt.name,
             "params": params | {"spread_s": spread}}]


def bench_reconstruct(size: str, device, work: Path) -> list[dict]:
    """The whole pipeline on the preset's capture: seconds per stage, end to end, peak host
    memory, and the accuracy of DESIGN.md (frame 0 measured at paper size, which takes a
    minute per frame), beside the growth kernel against SciPy in the same run."""
    import hairocl
    from hairocl.evaluate import evaluate
    cap = hairocl.load_capture(preset_capture(size, work))
    recs = bench_growth(size, device)
    t0 = time.perf_counter()
    s = hairocl.reconstruct(cap, device=device, progress=True)
    total = time.perf_counter() - t0
    rep = s.report
    dev = rep["device"]
    params = {"capture": cap.name, "frames": cap.n_frames, "cameras": cap.n_cameras,
              "roots": rep["roots"], "hairs": rep["hairs_kept"],
              "peak_memory_GB": rep["peak_memory_bytes"] / 1e9}
    recs.append({"stage": "reconstruct", "metric": "end to end", "unit": "s", "ours": total,
                 "peer": 600.0 if size == "paper" else None,
                 "peer_name": "target (10 min)" if size == "paper" else "",
                 "ratio": None, "device": dev, "params": params})
    for k, v in rep["seconds"].items():
        recs.append({"stage": "reconstruct", "metric": f"stage {k}", "unit": "s", "ours": v,
                     "peer": None, "peer_name": "", "ratio": None, "device": dev, "params": {}})
    frames = [0] if size == "paper" else None
    t0 = time.perf_counter()
    m = evaluate(s, cap, frames)
    for k in ("precision@3mm,30deg", "recall@3mm,30deg", "f1@3mm,30deg", "f1@2mm,20deg",
              "f1@4mm,40deg", "angle_error_deg", "length_ratio", "drift_mm", "drift_still_mm",
              "drift_truth_mm", "motion_error_mm", "motion_truth_mm", "jitter_mm",
              "jitter_truth_mm"):
        if k in m:
            target = {"f1@3mm,30deg": 0.8, "drift_mm": 0.5}.get(k)
            recs.append({"stage": "accuracy", "metric": k, "unit": "", "ours": m[k],
                         "peer": target, "peer_name": "target" if target else "",
                         "ratio": None, "device": dev,
                         "params": {"frames_measured": frames or "all",
                                    "seconds": time.perf_counter() - t0}})
    return recs


def bench_scale(size: str, device, work: Path) -> list[dict]:
    """Growth time per hair x frame x segment from 1,000 to 100,000 hairs over 30 frames, and
    each size's peak memory: one capture prepared once (small views, 30 frames), its roots
    repeated with sub-millimetre jitter to each count, each count grown in a fresh process."""
    import subprocess
    import hairocl
    from hairocl.pipeline import Pipeline
    cap = hairocl.load_capture(preset_capture("small", work, frames=30))
    cfg = hairocl.Config().with_overrides(["growth.max_length=0.008"])   # 10 segments
    out = work / "scale-stages"
    with Pipeline(cap, cfg, device, out, force=True, progress=True) as pl:
        pl.prepare()
        pl.folder.commit()          # the workers below open the same stages
    counts = [1000, 3000, 10000, 30000, 100000] if size == "paper" else [1000, 3000, 10000]
    recs = []
    for n in counts:
        cmd = [sys.executable, "-m", "bench.scale_worker", str(cap.path), str(out), str(n),
               str(device or "")]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).parents[1])
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-3000:])
        res = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"scale {n}: {res}", file=sys.stderr)
        recs.append({"stage": "scale", "metric": f"growth, {n} hairs x 30 frames",
                     "unit": "us/hair-frame-segment", "ours": res["us_per_step"], "peer": None,
                     "peer_name": "", "ratio": None, "device": res["device"],
                     "params": res})
    return recs


def _peak_flops(rt) -> float:
    """A nominal peak: compute units x clock x 32 flop/cycle (AVX2 FMA, two ports) on CPUs,
    x 256 on GPUs (a CUDA SM: 128 FP32 lanes x 2); a floor, not a promise."""
    d = rt.device
    per_cycle = 32 if rt.is_cpu else 256
    return float(d.max_compute_units) * d.max_clock_frequency * 1e6 * per_cycle


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["accuracy"]:          # its own options: python -m bench accuracy --help
        from bench.accuracy import main as accuracy_main
        return accuracy_main(argv[1:])
    ap = argparse.ArgumentParser(prog="python -m bench")
    ap.add_argument("stage", choices=STAGES + ("all", "accuracy"))
    ap.add_argument("--size", choices=("small", "paper"), default="small")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--device")
    ap.add_argument("--work", type=Path, default=Path("/tmp/hairocl-bench"),
                    help="where reconstruct and scale keep their synthetic captures")
    a = ap.parse_args(argv)
    stages = ALL if a.stage == "all" else (a.stage,)
    recs = []
    for s in stages:
        if s in ("reconstruct", "scale"):
            a.work.mkdir(parents=True, exist_ok=True)
            recs += {"reconstruct": bench_reconstruct, "scale": bench_scale}[s](
                a.size, a.device, a.work)
        else:
            recs += {"orientation": bench_orientation, "volume": bench_volume,
                     "growth": bench_growth}[s](a.size, a.device)
    print(f"{'stage':12} {'metric':50} {'unit':10} {'ours':>12} {'peer':>12} {'ratio':>8}  peer")
    for r in recs:
        f = lambda v: "" if v is None else f"{v:12.4g}"  # noqa: E731
        print(f"{r['stage']:12} {r['metric']:50} {r['unit']:10} {f(r['ours']):>12} "
              f"{f(r['peer']):>12} {f(r['ratio']):>8}  {r['peer_name']}")
    print(f"device: {recs[0]['device'] if recs else '-'}")
    if a.json:
        a.json.write_text(json.dumps(recs, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
