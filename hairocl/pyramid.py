"""The orientation pyramid the growth stage reads: disk averages as one trilinear lookup.

Per image, level 0 is (w cos 2θ, w sin 2θ, w) with w the confidence; each level above is
the 2x2 mean of the one below. The average over a disk of radius ρ px about (u, v) reads
level L = log2 ρ, interpolated between levels: a bilinear read of 2^L-pixel box means is
a box*tent of variance 4^L/4 per axis, the same spread as the disk's ρ²/4. (Matching
areas instead, 2^L = ρ√π, over-smoothed: 6° off a brute-force disk at ρ = 15 px.)
The doubled angle makes θ and θ + π the same line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from .device import Runtime, get_runtime


def level_shapes(h: int, w: int, max_levels: int = 16) -> list[tuple[int, int]]:
    """(height, width) of every level down to a single cell."""
    shapes = [(h, w)]
    while (h > 1 or w > 1) and len(shapes) < max_levels:
        h, w = -(-h // 2), -(-w // 2)
        shapes.append((h, w))
    return shapes


@dataclass
class OrientationPyramid:
    """One image's pyramid on the device."""

    rt: Runtime
    buffer: cl.Buffer      # float4 cells of all levels
    info: np.ndarray       # [levels, 4] int32: offset, width, height, 0
    info_buffer: cl.Buffer

    @property
    def levels(self) -> int:
        return len(self.info)

    def read(self) -> list[np.ndarray]:
        """The levels as host arrays [h, w, 4]."""
        total = int(self.info[-1, 0] + self.info[-1, 1] * self.info[-1, 2])
        flat = np.empty((total, 4), np.float32)
        cl.enqueue_copy(self.rt.queue, flat, self.buffer)
        return [flat[o:o + w * h].reshape(h, w, 4) for o, w, h, _ in self.info]

    def lookup(self, u: np.ndarray, v: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """Disk averages [n, 4] (mean w cos 2θ, mean w sin 2θ, mean w, 0) at pixel centres."""
        q = np.zeros((np.size(u), 4), np.float32)
        q[:, 0], q[:, 1], q[:, 2] = np.ravel(u), np.ravel(v), np.ravel(rho)
        out = np.empty_like(q)
        k = self.rt.kernel("pyramid", "pyramid_lookup")
        d_q = self.rt.to_device(q, "queries")
        d_out = self.rt.empty(out.nbytes, "lookups")
        k(self.rt.queue, (len(q),), None, self.buffer, self.info_buffer, np.int32(self.levels),
          d_q, np.int32(len(q)), d_out)
        cl.enqueue_copy(self.rt.queue, out, d_out)
        return out


def build_pyramid(theta: np.ndarray, confidence: np.ndarray,
                  device: str | int | Runtime | None = None) -> OrientationPyramid:
    """The pyramid of one image's maps ([H, W] theta and confidence)."""
    rt = get_runtime(device)
    h, w = theta.shape
    shapes = level_shapes(h, w)
    offsets = np.cumsum([0] + [a * b for a, b in shapes])
    info = np.array([[offsets[i], sw, sh, 0] for i, (sh, sw) in enumerate(shapes)], np.int32)
    total = int(offsets[-1])
    buf = rt.empty(total * 16, "orientation pyramid")
    d_th = rt.to_device(np.ascontiguousarray(theta, np.float32), "theta")
    d_cf = rt.to_device(np.ascontiguousarray(confidence, np.float32), "confidence")
    rt.kernel("pyramid", "pyramid_seed")(rt.queue, (h * w,), None, d_th, d_cf,
                                          np.int32(h * w), buf)
    reduce = rt.kernel("pyramid", "pyramid_reduce")
    for i in range(1, len(shapes)):
        (sh, sw), (dh, dw) = shapes[i - 1], shapes[i]
        reduce(rt.queue, (dw, dh), None, buf, np.int32(offsets[i - 1]), np.int32(sw),
               np.int32(sh), np.int32(offsets[i]), np.int32(dw), np.int32(dh))
    rt.queue.finish()
    return OrientationPyramid(rt, buf, info, rt.to_device(info, "pyramid levels"))
