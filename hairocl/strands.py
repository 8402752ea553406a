"""Growing hairs segment by segment (Algorithm 1), the noise measure (Eq. 10), and the result.

Every active hair adds one segment per round, in all frames at once: observe o_k at the
tips (Eq. 1-2), solve the segment's directions jointly (Eq. 3-9), move the tips, test the
stop rule. Finished hairs leave the batch; the rest go on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Config, GrowthConfig, NoiseConfig
from .growth import SegmentStep
from .io import atomic_write_text, save_npz
from .observe import Observer
from .roots import Roots
from .volume import Volume


@dataclass
class Strands:
    """Reconstructed hairs: positions [hairs, frames, max_points, 3] (NaN past each end)."""

    positions: np.ndarray
    point_count: np.ndarray
    noise: np.ndarray
    root_index: np.ndarray
    report: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.point_count)

    def save(self, out: str | Path) -> Path:
        """strands.npz (the contract's arrays) and report.json, written atomically."""
        out = Path(out)
        save_npz(out / "strands.npz", positions=self.positions.astype(np.float32),
                 point_count=self.point_count.astype(np.int32),
                 noise=self.noise.astype(np.float32), root_index=self.root_index.astype(np.int32))
        atomic_write_text(out / "report.json", json.dumps(self.report, indent=1, default=float))
        return out


def load_strands(out: str | Path) -> Strands:
    """The strands a reconstruction saved."""
    out = Path(out)
    with np.load(out / "strands.npz") as z:
        s = Strands(z["positions"], z["point_count"], z["noise"], z["root_index"])
    rp = out / "report.json"
    if rp.is_file():
        s.report = json.loads(rp.read_text())
    return s


def noise_measure(positions: np.ndarray, point_count: np.ndarray, ls: float) -> np.ndarray:
    """E_N per hair (Eq. 10): sum over points of |P_k - 2 P_k+1 + P_k+2| / (Ls (l + 1))."""
    F = positions.shape[1]
    if F < 3:
        return np.zeros(len(positions))
    acc = positions[:, :-2] - 2 * positions[:, 1:-1] + positions[:, 2:]   # [H, F-2, P, 3]
    mag = np.nan_to_num(np.linalg.norm(acc, axis=-1), nan=0.0).sum(axis=1)   # [H, P]
    l = np.arange(positions.shape[2])
    return (mag / (ls * (l + 1))).sum(axis=1)


def noise_threshold(noise: np.ndarray, cfg: NoiseConfig) -> float:
    """The configured threshold, or median + mad_k x MAD of the capture's hairs."""
    if cfg.threshold >= 0 or len(noise) == 0:
        return float(cfg.threshold) if cfg.threshold >= 0 else float("inf")
    med = float(np.median(noise))
    return med + cfg.mad_k * float(np.median(np.abs(noise - med)))


def _stop(ld_new: np.ndarray, cfg: GrowthConfig) -> np.ndarray:
    """Which hairs stop: the paper's any-frame-out rule, or the band rule (ALGORITHM.md)."""
    out = ld_new < 0
    if cfg.stop == "paper":
        return out.any(axis=1)
    if cfg.stop != "band":
        raise ValueError(f"growth.stop = '{cfg.stop}': expected 'band' or 'paper'")
    return (out.mean(axis=1) > cfg.stop_fraction) | (ld_new < -cfg.stop_depth).any(axis=1)


def grow(volume: Volume, roots: Roots, theta: np.ndarray, confidence: np.ndarray,
         config: Config | None = None, device=None, progress: bool = True) -> tuple:
    """Grow every root's hair; returns positions [R, F, P, 3] and point counts [R].

    theta, confidence: [F, C, H, W] orientation maps of every frame and camera.
    """
    cfg = (config or Config()).growth
    F = volume.occupancy.shape[0]
    R = len(roots)
    ls = cfg.segment_length
    max_seg = max(1, int(np.floor(cfg.max_length / ls)))
    obs = Observer(volume, theta, confidence, cfg, device)
    step = SegmentStep(volume, F, cfg, device)
    tips = np.repeat(roots.positions[:, None, :], F, axis=1)
    prev = np.repeat(roots.directions[:, None, :], F, axis=1)
    chunks = [tips.astype(np.float32)]           # point l of every hair, [R, F, 3]
    count = np.ones(R, np.int32)
    active = np.arange(R)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_seg, desc="growth", unit="segment")
    for l in range(1, max_seg + 1):
        if len(active) == 0:
            break
        P, pd = tips[active], prev[active]
        n = len(active)
        o, used = obs(P.reshape(-1, 3), np.tile(np.arange(F), n), pd.reshape(-1, 3))
        o, has_o = o.reshape(n, F, 3), (used > 0).reshape(n, F)
        d, _, _, ld_new = step(P, pd, o, has_o, np.full(n, (l - 1) * ls), np.full(n, l),
                               with_ld=True)
        new = P + ls * d
        stop = _stop(ld_new, cfg)
        keep = ~stop
        grow_idx = active[keep]
        layer = np.full((R, F, 3), np.nan, np.float32)
        layer[grow_idx] = new[keep]
        chunks.append(layer)
        tips[grow_idx] = new[keep]
        prev[grow_idx] = d[keep]
        count[grow_idx] += 1
        active = grow_idx
        if bar:
            bar.update()
            bar.set_postfix(active=len(active))
    if bar:
        bar.close()
    positions = np.stack(chunks, axis=2)             # [R, F, P, 3]
    return positions, count


def finish(positions: np.ndarray, count: np.ndarray, config: Config | None = None) -> Strands:
    """Noise measure and removal (Eq. 10); hairs of a single point are dropped too."""
    cfg = config or Config()
    noise = noise_measure(positions.astype(np.float64), count, cfg.growth.segment_length)
    thr = noise_threshold(noise, cfg.noise)
    keep = (noise <= thr) & (count >= 2)
    idx = np.nonzero(keep)[0]
    P = int(count[idx].max()) if len(idx) else 1
    return Strands(positions[idx, :, :P].astype(np.float32), count[idx], noise[idx].astype(np.float32),
                   idx.astype(np.int32), {"noise_threshold": thr, "hairs_grown": int(len(count)),
                                          "hairs_kept": int(len(idx)),
                                          "hairs_removed_noise": int(np.sum((noise > thr) & (count >= 2))),
                                          "hairs_too_short": int(np.sum(count < 2))})
