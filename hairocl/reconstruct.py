"""One capture end to end: maps -> volume -> roots -> growth -> noise removal -> Strands."""

from __future__ import annotations

import time

import numpy as np

from .capture import Capture
from .config import Config
from .device import get_runtime
from .orientation import OrientationBank
from .roots import roots as find_roots
from .segment import segment
from .strands import Strands, finish, grow
from .volume import carve


def orientation_stack(capture: Capture, labels: np.ndarray, config: Config, device=None,
                      progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """theta and confidence [F, C, H, W] of every image, one frame's views per launch."""
    bank = OrientationBank(config.orientation, device)
    F, C = capture.n_frames, capture.n_cameras
    H, W = labels.shape[2:]
    theta = np.empty((F, C, H, W), np.float32)
    conf = np.empty((F, C, H, W), np.float32)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=F * C, desc="maps", unit="img")
    for k in range(F):
        m = bank([capture.image(j, k) for j in range(C)], labels[:, k])
        theta[k], conf[k] = m.theta, m.confidence
        if bar:
            bar.update(C)
    if bar:
        bar.close()
    return theta, conf


def reconstruct(capture: Capture, config: Config | None = None, device=None,
                progress: bool = True) -> Strands:
    """Strands of a capture, with a report of parameters, device, seconds per stage, counts."""
    config = config or Config()
    rt = get_runtime(device)
    t = {}
    t0 = time.perf_counter()
    labels = segment(capture, config, progress=progress)
    t["segment"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    theta, conf = orientation_stack(capture, labels, config, rt, progress)
    t["orientation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    volume = carve(capture, labels, config, rt, progress)
    t["volume"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = find_roots(capture, volume, labels, config, rt, maps=(theta[:1], conf[:1]))
    t["roots"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    positions, count = grow(volume, r, theta, conf, config, rt, progress)
    t["growth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    strands = finish(positions, count, config)
    t["noise"] = time.perf_counter() - t0
    strands.report.update({"capture": str(capture.path), "device": rt.name,
                           "frames": capture.n_frames, "cameras": capture.n_cameras,
                           "roots": len(r), "roots_observed": int(r.observed.sum()),
                           "seconds": t, "config": config.to_dict()})
    return strands
