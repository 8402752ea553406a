"""GPU against PoCL on a small capture, then GPU timings at paper scale and at 100,000 hairs.

python bench/gpu_check.py OUTDIR  (bench/gpu.sh runs it after setting up OpenCL) writes
OUTDIR/gpu.json: the card, the agreement figures, and the timings.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _devices():
    from hairocl.device import list_devices
    rows = list_devices()
    gpu = next((r for r in rows if r.kind == "GPU"), None)
    cpu = next((r for r in rows if "Portable" in r.platform), None)
    return gpu, cpu


def check(gpu, cpu, work: Path) -> dict:
    """Maps, volume and strands of the small preset on both devices."""
    import hairocl
    from hairocl.pipeline import Pipeline
    cap = hairocl.load_capture(hairocl.synth.make_capture(work / "small", "small", progress=False))
    cfg = hairocl.Config()
    res = {}
    arrays = {}
    for name, dev in (("gpu", gpu), ("pocl", cpu)):
        rt = hairocl.get_runtime(str(dev.index))
        p = Pipeline(cap, cfg, rt).prepare()
        arrays[name] = (p.labels, p.theta, p.confidence, p.volume, p.roots)
        t0 = time.perf_counter()
        s = hairocl.reconstruct(cap, cfg, rt, progress=False)
        res[f"{name}_seconds"] = time.perf_counter() - t0
        arrays[name] += (s, hairocl.evaluate(s, cap))
    (_, tg, cg, vg, rg, sg, eg), (_, tc, cc, vc, rc, sc, ec) = arrays["gpu"], arrays["pocl"]
    conf = cc > np.percentile(cc[cc > 0], 50)
    from hairocl.orientation import angle_error_deg
    ang = angle_error_deg(tg[conf], tc[conf])
    res["orientation_angle_diff_deg_p50_p99"] = [float(np.median(ang)), float(np.percentile(ang, 99))]
    res["confidence_rel_diff_p99"] = float(np.percentile(np.abs(cg - cc)[conf] / cc[conf], 99))
    res["occupancy_agreement"] = float(np.mean(vg.occupancy == vc.occupancy))
    res["roots"] = [len(rg), len(rc)]
    res["hairs"] = [len(sg), len(sc)]
    common = np.intersect1d(sg.root_index, sc.root_index)
    ig = np.searchsorted(sg.root_index, common)
    ic = np.searchsorted(sc.root_index, common)
    n = np.minimum(sg.point_count[ig], sc.point_count[ic])
    d = []
    for a, b, k in zip(ig, ic, n):
        d.append(np.linalg.norm(sg.positions[a, :, :k] - sc.positions[b, :, :k], axis=-1).max())
    d = np.array(d) * 1e3
    res["strand_max_diff_mm_p50_p90"] = [float(np.median(d)), float(np.percentile(d, 90))]
    for k in ("f1@3mm,30deg", "precision@3mm,30deg", "length_ratio"):
        res[f"{k} gpu/pocl"] = [eg[k], ec[k]]
    res["ok"] = bool(res["orientation_angle_diff_deg_p50_p99"][1] < 1.0
                     and res["occupancy_agreement"] > 0.999
                     and abs(eg["f1@3mm,30deg"] - ec["f1@3mm,30deg"]) < 0.03)
    return res


def timings(gpu, work: Path) -> dict:
    """Paper scale end to end, then 100,000 hairs x 30 frames of growth, on the GPU."""
    import hairocl
    from hairocl.pipeline import Pipeline
    from hairocl.strands import grow
    rt = hairocl.get_runtime(str(gpu.index))
    t0 = time.perf_counter()
    cap = hairocl.load_capture(hairocl.synth.make_capture(work / "paper", "paper", progress=False))
    res = {"synth_paper_seconds": time.perf_counter() - t0}
    cfg = hairocl.Config()
    t0 = time.perf_counter()
    s = hairocl.reconstruct(cap, cfg, rt, progress=False)
    res["paper_end_to_end_seconds"] = time.perf_counter() - t0
    res["paper_stage_seconds"] = s.report["seconds"]
    res["paper_hairs"] = len(s)
    p = Pipeline(cap, cfg, rt).prepare()
    theta, conf, volume, r = p.theta, p.confidence, p.volume, p.roots
    rng = np.random.default_rng(0)
    big = r.take(np.arange(100_000) % len(r))
    big.positions = big.positions + rng.normal(scale=2e-4, size=big.positions.shape)
    t0 = time.perf_counter()
    pos, count, _ = grow(volume, big, theta, conf, cfg, rt, progress=False)
    dt = time.perf_counter() - t0
    steps = int(count.sum()) * pos.shape[1]
    res["growth_100k_seconds"] = dt
    res["growth_100k_us_per_hair_frame_segment"] = 1e6 * dt / steps
    return res


def main(out: str) -> int:
    import hairocl
    dest = Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    work = Path("/tmp/hairocl-gpu")
    work.mkdir(exist_ok=True)
    gpu, cpu = _devices()
    rep = {"gpu": gpu.name if gpu else None, "pocl": cpu.name if cpu else None,
           "hairocl": hairocl.__version__}
    if gpu is None:
        print("no OpenCL GPU found", file=sys.stderr)
        (dest / "gpu.json").write_text(json.dumps(rep, indent=1))
        return 4
    if cpu is not None:
        rep["check"] = check(gpu, cpu, work)
        print(json.dumps(rep["check"], indent=1))
    (dest / "gpu.json").write_text(json.dumps(rep, indent=1, default=float))
    rep["timings"] = timings(gpu, work)
    print(json.dumps(rep["timings"], indent=1, default=float))
    (dest / "gpu.json").write_text(json.dumps(rep, indent=1, default=float))
    return 0 if rep.get("check", {}).get("ok", True) else 5


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "bench/gpu-out"))
