"""One size of `python -m bench scale`, in its own process so that its peak memory is its own:
python -m bench.scale_worker CAPTURE STAGES N [DEVICE] prints one JSON line."""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def main(capture: str, stages: str, n: int, device: str | None) -> dict:
    import hairocl
    from hairocl.reconstruct import peak_memory_bytes
    from hairocl.resume import ResultFolder, stage_hashes
    from hairocl.roots import Roots
    from hairocl.strands import grow, growth_machinery
    from hairocl.volume import Volume
    cap = hairocl.load_capture(capture)
    cfg = hairocl.Config().with_overrides(["growth.max_length=0.008"])
    folder = ResultFolder(stages, cap)
    h = stage_hashes(cap, cfg)
    maps, vol, roots = (folder.load(s, h[s]) for s in ("maps", "volume", "roots"))
    if maps is None or vol is None or roots is None:
        raise SystemExit(f"{stages}: prepared stages missing (run python -m bench scale)")
    volume = Volume.from_arrays(vol, cap.cameras)
    r = Roots(**roots)
    rng = np.random.default_rng(0)
    idx = np.arange(n) % len(r)
    r = r.take(idx)
    r.positions = r.positions + rng.normal(scale=2e-4, size=r.positions.shape)
    rt = hairocl.get_runtime(device or None)
    t0 = time.perf_counter()
    mach = growth_machinery(volume, maps["theta"], maps["confidence"], cfg, rt)
    setup = time.perf_counter() - t0
    grow(volume, r.take(slice(0, min(n, 256))), maps["theta"], maps["confidence"], cfg, rt,
         progress=False, machinery=mach)                  # compile and warm up
    t0 = time.perf_counter()
    pos, count, _ = grow(volume, r, maps["theta"], maps["confidence"], cfg, rt, progress=False,
                      machinery=mach)
    dt = time.perf_counter() - t0
    max_seg = int(np.floor(cfg.growth.max_length / cfg.growth.segment_length))
    steps = int(np.minimum(count, max_seg).sum()) * pos.shape[1]   # hair x frame x segment
    return {"hairs": n, "frames": int(pos.shape[1]), "segments_max": max_seg,
            "steps": steps, "seconds": dt, "setup_seconds": setup, "us_per_step": 1e6 * dt / steps,
            "peak_memory_GB": peak_memory_bytes() / 1e9, "device": rt.name}


if __name__ == "__main__":
    a = sys.argv[1:]
    print(json.dumps(main(a[0], a[1], int(a[2]), a[3] if len(a) > 3 else None)))
