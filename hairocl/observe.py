"""The observed 3D orientation o at hair tips (Eq. 1-2), on the device.

An ``Observer`` holds, for one capture, the volume's visibility bits and ld, the cameras,
and an orientation pyramid per (frame, camera); called on tips, frames and previous
directions it returns o (unit, sign agreeing with the previous direction) and how many
cameras made it (0: empty, fewer than two cameras or a degenerate set). Given backward
optical flow (hairocl.flow), ``observe`` also returns the rows of the position term E_F.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from .config import GrowthConfig
from .device import Runtime, get_runtime
from .pyramid import level_shapes
from .volume import Volume, camera_records

VIS_TYPES = {np.dtype(np.uint8): "uchar", np.dtype(np.uint16): "ushort",
             np.dtype(np.uint32): "uint", np.dtype(np.uint64): "ulong"}
GRID_T = np.dtype([("ox", np.float32), ("oy", np.float32), ("oz", np.float32),
                   ("voxel", np.float32), ("nx", np.int32), ("ny", np.int32),
                   ("nz", np.int32), ("pad", np.int32)])


def grid_record(volume: Volume) -> np.ndarray:
    """The volume's grid as the kernels' grid_t record (common.h)."""
    g = np.zeros((), GRID_T)
    g["ox"], g["oy"], g["oz"] = volume.grid.origin
    g["voxel"] = volume.grid.voxel_size
    g["nx"], g["ny"], g["nz"] = volume.grid.shape
    return g


def pyramid_cells(theta: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All images' pyramids as one float4 cell array and per-image level records.

    theta, confidence: [I, H, W] (image i = frame * cameras + camera). Returns cells
    [total, 4] float32 and info [I, L, 4] int32 (offset, width, height, 0).
    """
    I, H, W = theta.shape
    shapes = level_shapes(H, W)
    per_image = sum(h * w for h, w in shapes)
    cells = np.empty((I * per_image, 4), np.float32)
    info = np.zeros((I, len(shapes), 4), np.int32)
    for i in range(I):
        base = i * per_image
        w = confidence[i].astype(np.float64)
        lv = np.stack([w * np.cos(2 * theta[i]), w * np.sin(2 * theta[i]), w, np.zeros_like(w)], -1)
        off = base
        for l, (h, wd) in enumerate(shapes):
            if l > 0:
                sh, sw = lv.shape[:2]
                ys = np.minimum(np.arange(2 * h), sh - 1)
                xs = np.minimum(np.arange(2 * wd), sw - 1)
                t = lv[ys][:, xs]
                lv = 0.25 * (t[0::2, 0::2] + t[0::2, 1::2] + t[1::2, 0::2] + t[1::2, 1::2])
            cells[off:off + h * wd] = lv.reshape(-1, 4)
            info[i, l] = (off, wd, h, 0)
            off += h * wd
    return cells, info


class Observer:
    """Eq. 1-2 for many tips at once, on one device."""

    def __init__(self, volume: Volume, theta: np.ndarray, confidence: np.ndarray,
                 config: GrowthConfig | None = None, device: str | int | Runtime | None = None,
                 flow: np.ndarray | None = None):
        """theta, confidence: [F, C, H, W] orientation maps of every frame and camera;
        flow: [F, C, H, W, 2] backward flow (hairocl.flow), or None for no E_F rows."""
        self.rt = get_runtime(device)
        self.volume = volume
        cfg = config or GrowthConfig()
        F, C, H, W = theta.shape
        cells, info = pyramid_cells(theta.reshape(F * C, H, W), confidence.reshape(F * C, H, W))
        self.levels = info.shape[1]
        self.grid = grid_record(volume)
        rt = self.rt
        defines = {"NCAM": C, "VIS_T": VIS_TYPES[volume.vis_bits.dtype],
                   "DEGENERACY": float(cfg.degeneracy), "LEVELS": self.levels}
        if cfg.tangent_prior > 0:
            defines["TANGENT_PRIOR"] = float(cfg.tangent_prior)
            if cfg.tangent_views > 0:
                defines["TANGENT_VIEWS"] = int(cfg.tangent_views)
        if cfg.coherence_power != 1.0:
            defines["COHERENCE_POWER"] = float(cfg.coherence_power)
        if cfg.trust_decay > 0:
            defines.update(TRUST_DEPTH=float(cfg.trust_depth), TRUST_DECAY=float(cfg.trust_decay))
        self.has_flow = flow is not None
        if self.has_flow:
            if flow.shape != (F, C, H, W, 2):
                raise ValueError(f"flow has shape {flow.shape}; the maps need {(F, C, H, W, 2)}")
            defines.update(FLOW=1, FLOW_W=W, FLOW_H=H, FLOW_RIDGE=float(cfg.flow_ridge))
            self.d_flow = rt.to_device(np.ascontiguousarray(flow, np.float16), "optical flow")
        else:     # placeholders for the kernel's unused flow arguments
            self.d_flow = rt.to_device(np.zeros(2, np.float16), "no flow")
            self.d_no_rows = rt.empty(16, "no flow rows")
        self.kernel = rt.kernel("grow", "grow_observe", defines)
        self.d_cams = rt.to_device(camera_records(volume.cameras), "cameras")
        self.d_vis = rt.to_device(volume.vis_bits, "visibility bits")
        self.d_ld = rt.to_device(volume.ld_field.astype(np.float16), "ld")
        self.d_pyr = rt.to_device(cells, "orientation pyramids")
        self.d_info = rt.to_device(info, "pyramid levels")

    def __call__(self, points: np.ndarray, frames: np.ndarray, previous: np.ndarray,
                 trust: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """o [N, 3] and the number of cameras used [N] (0 where o is empty)."""
        o, used, _ = self.observe(points, frames, previous, trust)
        return o, used

    def observe(self, points: np.ndarray, frames: np.ndarray, previous: np.ndarray,
                trust: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """o [N, 3], cameras used [N] and, with flow, E_F's rows [N, 3, 4] (R | t: the
        tip's motion D = X_{k-1} - X_k should make R D = t; zero rows where none saw it).
        trust [N] bool: the tips growth.trust_decay may apply to (None: all)."""
        n = len(points)
        p4 = np.zeros((n, 4), np.float32)
        p4[:, :3] = points
        d4 = np.zeros((n, 4), np.float32)
        d4[:, :3] = previous
        d4[:, 3] = 1.0 if trust is None else np.asarray(trust, np.float32)
        out = np.empty((n, 4), np.float32)
        rt = self.rt
        d_out = rt.empty(out.nbytes, "observed orientations")
        if self.has_flow:
            rows = np.empty((n, 3, 4), np.float32)
            d_rows = rt.empty(rows.nbytes, "flow rows")
        else:
            d_rows = self.d_no_rows
        self.kernel(rt.queue, (max(1, -(-n // 8)) * 8,), (8,), rt.to_device(p4, "tips"),
                    rt.to_device(d4, "previous directions"),
                    rt.to_device(np.asarray(frames, np.int32), "frames"), np.int32(n),
                    self.d_cams, self.d_vis, self.d_ld, self.grid, self.d_pyr, self.d_info,
                    self.d_flow, d_out, d_rows)
        cl.enqueue_copy(rt.queue, out, d_out)
        if self.has_flow:
            cl.enqueue_copy(rt.queue, rows, d_rows)
        return out[:, :3], out[:, 3].astype(np.int32), rows if self.has_flow else None
