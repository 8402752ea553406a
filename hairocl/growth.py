"""Temporally consistent growth (paper §3.3, Eq. 3-9): the batched segment step on the device.

``SegmentStep`` compiles the step for one frame count and configuration (every constant
of the energy is a build define) and solves, for many hairs at once, the directions d_k of
their next segment in every frame. The growth loop over segments builds on it.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from .config import GrowthConfig
from .device import Runtime, get_runtime
from .flow import uses_flow
from .observe import grid_record
from .volume import Volume

NROW = 17  # residual rows per frame (kernels/grow.cl)
WG = 8     # work-group size of the per-hair kernels; the global size is padded to it


def _launch(n: int) -> tuple[tuple[int], tuple[int]]:
    """Global and local sizes for n work-items (PoCL picks poor groups for odd sizes)."""
    return (max(1, -(-n // WG)) * WG,), (WG,)


def initial_directions(o: np.ndarray, has_o: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Eq. 9 per hair: o_k where it exists, else the previous frame's start, else d_k^{l-1}.

    o, previous: [H, F, 3]; has_o: [H, F] bool.
    """
    out = np.empty_like(previous)
    for k in range(o.shape[1]):
        fallback = out[:, k - 1] if k > 0 else previous[:, k]
        out[:, k] = np.where(has_o[:, k, None], o[:, k], fallback)
    return out


def _f4(a: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[:-1] + (4,), np.float32)
    out[..., :a.shape[-1]] = a
    return np.ascontiguousarray(out)


class SegmentStep:
    """The joint LM solve of one new segment per hair over all frames (kernel grow_step)."""

    def __init__(self, volume: Volume, frames: int, config: GrowthConfig | None = None,
                 device: str | int | Runtime | None = None, frame_ids=None):
        self.rt = get_runtime(device)
        self.cfg = cfg = config or GrowthConfig()
        if cfg.distance not in ("chord", "paper"):
            raise ValueError(f"growth.distance = '{cfg.distance}': expected 'chord' or 'paper'")
        if not cfg.a2 > cfg.a1 or not cfg.b2 > cfg.b1:
            raise ValueError("growth ramps need a2 > a1 and b2 > b1")
        if 0 < cfg.depth_free < cfg.a2:
            raise ValueError(f"growth.depth_free = {cfg.depth_free} m: expected 0 (off) or at "
                             f"least growth.a2 = {cfg.a2} m (the two ramps share a residual)")
        self.frames = int(frames)
        self.flow_term = uses_flow(cfg, self.frames)
        defines = {"NCAM": max(1, len(volume.cameras)), "VIS_T": "uchar", "DEGENERACY": 0.0,
                   "LEVELS": 1, "NF": self.frames, "DIST_PAPER": int(cfg.distance == "paper"),
                   "ALPHA1": float(cfg.alpha1), "ALPHA2": float(cfg.alpha2),
                   "ALPHA3": float(cfg.alpha3), "ALPHA4": float(cfg.alpha4),
                   "ALPHA4H": float(cfg.alpha4 * cfg.scalp_weight),
                   "LS": float(cfg.segment_length), "R0": float(cfg.r0),
                   "RA1": float(cfg.a1), "RA2": float(cfg.a2), "RB1": float(cfg.b1),
                   "RB2": float(cfg.b2), "WMIN": float(cfg.w_min), "WSCALE": float(cfg.w_scale),
                   "MAXIT": int(cfg.max_iterations), "TOL": float(cfg.tolerance),
                   "LAMBDA0": float(cfg.damping), "ALPHA5": float(cfg.alpha5),
                   "FLOW_TERM": int(self.flow_term), "DEPTH_TERM": int(cfg.depth_free > 0),
                   "RD1": float(cfg.depth_free), "RDR": float(cfg.depth_ramp)}
        self.k_step = self.rt.kernel("grow", "grow_step", defines)
        self.k_lin = self.rt.kernel("grow", "grow_linearize", defines)
        self.grid = grid_record(volume)
        self.d_ld = self.rt.to_device(volume.ld_field.astype(np.float16), "ld")
        self.d_no_flow = self.rt.to_device(np.zeros((1, 4), np.float32), "no flow rows")
        self.d_lh = self.rt.to_device(volume.lh_field.astype(np.float32), "lh")
        ids = np.arange(self.frames) if frame_ids is None else np.asarray(frame_ids)
        self.d_ids = self.rt.to_device(ids.astype(np.int32), "frame ids")

    def _inputs(self, P, previous, o, has_o, grown, segment, flow, lift=None):
        H = len(P)
        tips = _f4(P)
        if lift is not None:            # each hair's E_B^H ramp start rides in the tips' w
            tips[..., 3] = np.asarray(lift, np.float32)[:, None]
        obs = _f4(o)
        obs[..., 3] = np.asarray(has_o, np.float32)
        rt = self.rt
        if not self.flow_term:
            d_rows = self.d_no_flow
        else:                  # flow None: no camera saw any tip, zero rows, no term
            rows = (np.zeros((max(1, H) * self.frames * 3, 4), np.float32) if flow is None
                    else np.asarray(flow, np.float32).reshape(H * self.frames * 3, 4))
            d_rows = rt.to_device(np.ascontiguousarray(rows), "flow rows")
        return (rt.to_device(tips, "tips"), rt.to_device(_f4(previous), "previous"),
                rt.to_device(obs, "observed"), d_rows, H,
                rt.to_device(np.asarray(grown, np.float32), "grown"),
                rt.to_device(np.asarray(segment, np.int32), "segment"))

    def __call__(self, P, previous, o, has_o, grown, segment, init=None, with_ld=False,
                 flow=None, lift=None):
        """New directions [H, F, 3], final energies [H], iterations [H] (and, with_ld,
        ld at the new tips P + Ls d [H, F], for the stop rule).

        P (tips), previous (d^{l-1}), o: [H, F, 3]; has_o [H, F]; grown (length so far, m)
        and segment (l) per hair; init defaults to Eq. 9; flow: E_F's rows [H, F, 3, 4]
        from the Observer (used when growth.alpha5 > 0; None: no camera saw any); lift:
        each hair's E_B^H ramp start b2 [H] (m; None: growth.b2 for all, see lift_ramps).
        """
        if init is None:
            init = initial_directions(o, np.asarray(has_o, bool), previous)
        dP, dprev, dobs, dflow, H, dgrown, dseg = self._inputs(P, previous, o, has_o, grown,
                                                               segment, flow, lift)
        rt = self.rt
        dirs = np.empty((H, self.frames, 4), np.float32)
        energy = np.empty(H, np.float32)
        iters = np.empty(H, np.int32)
        ld_new = np.empty((H, self.frames), np.float32)
        d_dirs, d_e, d_it = rt.empty(dirs.nbytes), rt.empty(energy.nbytes), rt.empty(iters.nbytes)
        d_ldn = rt.empty(ld_new.nbytes)
        self.k_step(rt.queue, *_launch(H), dP, dprev, dobs, dflow,
                    rt.to_device(_f4(init), "initial directions"), dgrown, dseg, np.int32(H),
                    self.d_ld, self.d_lh, self.grid, self.d_ids, d_dirs, d_e, d_it, d_ldn)
        for host, dev in ((dirs, d_dirs), (energy, d_e), (iters, d_it), (ld_new, d_ldn)):
            cl.enqueue_copy(rt.queue, host, dev)
        if with_ld:
            return dirs[..., :3], energy, iters, ld_new
        return dirs[..., :3], energy, iters

    def linearize(self, P, previous, o, has_o, grown, segment, dirs, flow=None, lift=None):
        """Residuals [H, F, NROW], Jacobians [H, F, NROW, 4] and tangent bases [H, F, 2, 3]."""
        dP, dprev, dobs, dflow, H, dgrown, dseg = self._inputs(P, previous, o, has_o, grown,
                                                               segment, flow, lift)
        rt = self.rt
        rows = np.empty((H, self.frames, NROW, 5), np.float32)
        basis = np.empty((H, self.frames, 2, 4), np.float32)
        d_rows, d_basis = rt.empty(rows.nbytes), rt.empty(basis.nbytes)
        self.k_lin(rt.queue, *_launch(H), dP, dprev, dobs, dflow,
                   rt.to_device(_f4(dirs), "directions"), dgrown, dseg, np.int32(H),
                   self.d_ld, self.d_lh, self.grid, self.d_ids, d_rows, d_basis)
        cl.enqueue_copy(rt.queue, rows, d_rows)
        cl.enqueue_copy(rt.queue, basis, d_basis)
        return rows[..., 0], rows[..., 1:], basis[..., :3]
