"""Growing hairs segment by segment (Algorithm 1), the noise measure (Eq. 10), and the result.

Every active hair adds one segment per round, in all frames at once: observe o_k at the
tips (Eq. 1-2), solve the segment's directions jointly (Eq. 3-9), move the tips, test the
stop rule. Finished hairs leave the batch; the rest go on.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config import Config, GrowthConfig, NoiseConfig
from .flow import uses_flow
from .growth import SegmentStep
from .io import atomic_write_text, save_npz
from .observe import Observer
from .roots import Roots
from .segment import hair_reach
from .volume import Volume, reach_pixels


FORMATS = ("data", "usd", "hair", "ply")   # what Strands.save writes by default


@dataclass
class Strands:
    """Reconstructed hairs: positions [hairs, frames, max_points, 3] (NaN past each end).

    frame_numbers, fps and up come from the capture, so that every export can say when each
    frame is and which way is up without the capture at hand.
    """

    positions: np.ndarray
    point_count: np.ndarray
    noise: np.ndarray
    root_index: np.ndarray
    report: dict = field(default_factory=dict)
    frame_numbers: np.ndarray | None = None
    fps: float = 30.0
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    root_colours: np.ndarray | None = None   # [roots, 3] linear RGB as the cameras see each

    @property
    def colours(self) -> np.ndarray | None:
        """[hairs, 3] each kept hair's colour as the cameras see it (None when unknown)."""
        return None if self.root_colours is None else self.root_colours[self.root_index]

    def __len__(self) -> int:
        return len(self.point_count)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[1])

    def frames_numbered(self) -> np.ndarray:
        """The capture's number of each frame (0, 1, ... when unknown)."""
        if self.frame_numbers is None:
            return np.arange(self.n_frames)
        return np.asarray(self.frame_numbers)

    def select(self, keep: np.ndarray) -> "Strands":
        """The hairs where keep is true (same frames, metadata and report)."""
        idx = np.nonzero(np.asarray(keep))[0]
        P = int(self.point_count[idx].max()) if len(idx) else 1
        return Strands(self.positions[idx, :, :P], self.point_count[idx], self.noise[idx],
                       self.root_index[idx], dict(self.report), self.frame_numbers, self.fps,
                       self.up, self.root_colours)

    def take_frames(self, frames: list[int]) -> "Strands":
        """The same hairs over some frames only."""
        f = np.asarray(frames)
        return Strands(self.positions[:, f], self.point_count, self.noise, self.root_index,
                       dict(self.report), self.frames_numbered()[f], self.fps, self.up,
                       self.root_colours)

    def save(self, out: str | Path, formats: tuple = FORMATS, frames: list[int] | None = None,
             report: bool = True, scalp=None) -> Path:
        """Write the result folder (DESIGN.md): strands.npz, strands.usdc, hair/, strands.ply,
        report.json; each file atomically. frames limits USD and HAIR to some frames; scalp
        (a trimesh, the capture's) goes into the USD beside the curves."""
        from .export import write_hair, write_ply, write_usd
        out = Path(out)
        frames = list(range(self.n_frames)) if frames is None else list(frames)
        nums = self.frames_numbered()
        if "data" in formats:
            extra = {k: np.asarray(v, np.float32) for k, v in
                     (("colours", self.colours), ("root_colours", self.root_colours))
                     if v is not None}
            save_npz(out / "strands.npz", positions=self.positions.astype(np.float32),
                     point_count=self.point_count.astype(np.int32),
                     noise=self.noise.astype(np.float32),
                     root_index=self.root_index.astype(np.int32),
                     frame_numbers=nums.astype(np.int32), fps=np.float64(self.fps),
                     up=np.asarray(self.up, np.float64), **extra)
        if "usd" in formats:
            write_usd(out / "strands.usdc", self.positions, self.point_count, self.root_index,
                      self.noise, frames, nums, self.fps, self.up, scalp=scalp,
                      colours=self.colours)
        if "hair" in formats:
            write_hair(out / "hair", self.positions, self.point_count, self.root_index, frames,
                       nums, colours=self.colours)
        if "ply" in formats:
            write_ply(out / "strands.ply", self.positions, self.point_count, self.root_index,
                      frames[0] if frames else 0, colours=self.colours)
        if report:
            atomic_write_text(out / "report.json",
                              json.dumps(self.report, indent=1, default=_json_default) + "\n")
        return out


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"{type(v).__name__} is not JSON serializable")


def load_strands(out: str | Path) -> Strands:
    """The strands a reconstruction saved (strands.npz and report.json in out)."""
    out = Path(out)
    path = out / "strands.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file is missing (run hairocl reconstruct first)")
    try:
        with np.load(path) as z:
            s = Strands(z["positions"], z["point_count"], z["noise"], z["root_index"])
            if "frame_numbers" in z.files:
                s.frame_numbers = z["frame_numbers"]
                s.fps = float(z["fps"])
                s.up = z["up"]
            if "root_colours" in z.files:
                s.root_colours = z["root_colours"]
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a hairocl strands file ({exc})") from None
    rp = out / "report.json"
    if rp.is_file():
        s.report = json.loads(rp.read_text())
    return s


def run_segment_length(run: dict) -> float:
    """growth.segment_length (m) of a run's config as report.json holds it (the default
    where it is not given)."""
    return float(run.get("growth", {}).get("segment_length", GrowthConfig().segment_length))


def load_all_strands(out: str | Path) -> Strands:
    """Every grown hair of a run (before noise removal), from OUT/stages/growth.npz, with
    E_N per hair: what `hairocl export --max-noise` filters anew."""
    out = Path(out)
    kept = load_strands(out)
    path = out / "stages" / "growth.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file is missing; --max-noise needs the run's stage "
                                f"files (run.keep_stages = true), or rerun hairocl reconstruct")
    with np.load(path) as z:
        positions, count = z["positions"], z["count"]
        stop = z["stop"] if "stop" in z.files else None
    run = kept.report.get("config", {})
    ls = run_segment_length(run)
    if stop is not None:
        count, _, _ = end_counts(count, stop, run_noise(run.get("noise", {})), ls)
    noise = noise_measure(positions, count, ls).astype(np.float32)
    ok = count >= 2
    s = Strands(past_count_nan(positions, count), count.astype(np.int32), noise,
                np.arange(len(count), dtype=np.int32), dict(kept.report), kept.frame_numbers,
                kept.fps, kept.up, kept.root_colours)
    s = s.select(ok)
    s.report.pop("outputs_hash", None)
    return s


NOISE_CHUNK = 256   # hairs per float64 slice of the noise measure: its copies stay small


def noise_measure(positions: np.ndarray, point_count: np.ndarray | None, ls: float,
                  chunk: int = NOISE_CHUNK) -> np.ndarray:
    """E_N per hair (Eq. 10): sum over points of |P_k - 2 P_k+1 + P_k+2| / (Ls (l + 1)).
    Points at or past a hair's ``point_count`` are left out whatever they hold (None: the
    NaN padding alone ends a hair). In float64, a slice of ``chunk`` hairs at a time: a
    float64 copy of a whole result and its second differences would need 4x the
    positions' float32 memory."""
    H, F = positions.shape[:2]
    if F < 3:
        return np.zeros(H)
    l = np.arange(positions.shape[2])
    out, chunk = np.empty(H), max(1, int(chunk))
    for lo in range(0, H, chunk):
        p = np.asarray(positions[lo:lo + chunk], np.float64)
        acc = p[:, :-2] - 2 * p[:, 1:-1] + p[:, 2:]                         # [h, F-2, P, 3]
        mag = np.nan_to_num(np.linalg.norm(acc, axis=-1), nan=0.0).sum(axis=1)   # [h, P]
        if point_count is not None:
            mag[l[None, :] >= np.asarray(point_count[lo:lo + chunk])[:, None]] = 0.0
        out[lo:lo + chunk] = (mag / (ls * (l + 1))).sum(axis=1)
    return out


def noise_threshold(noise: np.ndarray, cfg: NoiseConfig, lengths: np.ndarray | None = None
                    ) -> float:
    """The configured threshold, or median + mad_k x MAD of the capture's hairs (those at
    least cfg.min_length long, when lengths are given and any is)."""
    if cfg.threshold >= 0 or len(noise) == 0:
        return float(cfg.threshold) if cfg.threshold >= 0 else float("inf")
    if lengths is not None and np.any(lengths >= cfg.min_length):
        noise = noise[lengths >= cfg.min_length]
    med = float(np.median(noise))
    return med + cfg.mad_k * float(np.median(np.abs(noise - med)))


def hair_labelled(cameras, labels: np.ndarray, points: np.ndarray, frame: int) -> np.ndarray:
    """bool [n, C]: each camera's label at each point's pixel is hair (2); False off the
    image or behind the camera. labels: uint8 [C, F, H, W]."""
    H, W = labels.shape[2:]
    hair = np.zeros((len(points), len(cameras)), bool)
    for j, cam in enumerate(cameras):
        uv = cam.project(points)
        with np.errstate(invalid="ignore"):
            u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < W) & (v < H)
        hair[inside, j] = labels[j, frame, v[inside].astype(int), u[inside].astype(int)] == 2
    return hair


def not_hair(volume: Volume, labels: np.ndarray, points: np.ndarray, min_share: float
             ) -> np.ndarray:
    """bool [n, F]: the tip is not hair in that frame, by the labels of the cameras that see
    it (fewer than min_share of them say hair; unseen tips are never 'not hair').

    points: [n, F, 3]; labels: uint8 [C, F, H, W] (2 = hair).
    """
    n, F = points.shape[:2]
    out = np.zeros((n, F), bool)
    C = labels.shape[0]
    for k in range(F):
        p = points[:, k]
        vis = volume.visible(p, k)[:, :C]
        hair = hair_labelled(volume.cameras[:C], labels, p, k)
        seen = vis.sum(axis=1)
        share = (hair & vis).sum(axis=1) / np.maximum(seen, 1)
        out[:, k] = (seen > 0) & (share < min_share)
    return out


def _stop(ld_new: np.ndarray, cfg: GrowthConfig, off_hair: np.ndarray | None = None
          ) -> np.ndarray:
    """Which hairs stop: the paper's any-frame-out rule, or the band rule (ALGORITHM.md);
    a tip is out when ld < -growth.out_tolerance."""
    out = ld_new < -cfg.out_tolerance
    if off_hair is not None:
        out = out | off_hair
    if cfg.stop == "paper":
        return out.any(axis=1)
    if cfg.stop != "band":
        raise ValueError(f"growth.stop = '{cfg.stop}': expected 'band' or 'paper'")
    return (out.mean(axis=1) > cfg.stop_fraction) | (ld_new < -cfg.stop_depth).any(axis=1)


STOP_REASONS = ("max_length", "left_volume", "hair_label", "unobserved", "never_observed")
"""Why a hair stopped growing (report.json's stop_reasons; grow's stop codes index this):
it reached growth.max_length; its tip left the hair volume (the stop rule on ld); its tip
left what the cameras label hair (growth.hair_stop) for growth.hair_stop_window, and was
cut back to where it left; no two cameras saw it over the last
growth.unobserved_length, or growth.unobserved_deep_length deep in the hull
(growth.unobserved_stop; cut back by growth.unobserved_cut); or that happened before any camera pair
ever saw it: nothing of it was measured, only extrapolated from its root, and it is
dropped (a stub of exactly the window's length on the side the rig does not see)."""


def growth_machinery(volume: Volume, theta: np.ndarray, confidence: np.ndarray,
                     config: Config | None = None, device=None,
                     flow: np.ndarray | None = None) -> tuple:
    """The observer (map pyramids on the device) and the segment step (fields on the device):
    built once per capture, whatever the number of hairs. flow: [F, C, H, W, 2] backward
    optical flow (hairocl.flow), needed when growth.alpha5 > 0 (the position term E_F)."""
    cfg = (config or Config()).growth
    F = volume.occupancy.shape[0]
    on = uses_flow(cfg, F)
    if on and flow is None:
        raise ValueError("growth.alpha5 > 0 (the position term E_F) needs the capture's optical "
                         "flow: pass flow=hairocl.flow.backward_flow(capture, config.growth)")
    return (Observer(volume, theta, confidence, cfg, device, flow=flow if on else None),
            SegmentStep(volume, F, cfg, device))


# device bytes one hair holds during a segment, per frame: the observer's tip, previous
# direction, result and flow rows, the step's tips, previous, observed, flow rows, initial
# and new directions, ld (float4s and a float), with room to spare
HAIR_FRAME_BYTES = 16 * 16


def batch_size(rt, frames: int) -> int:
    """Hairs per launch (growth.batch_size = 0): what a quarter of the device's memory holds."""
    return max(1, rt.fit_count(HAIR_FRAME_BYTES * max(1, frames), fraction=0.25))


LIFT_MIN = 0.25   # the least share of growth.b2's ramp a thin layer keeps


def lift_ramps(depth: np.ndarray, cfg: GrowthConfig) -> np.ndarray | None:
    """Each hair's E_B^H ramp start [R] (m) from the hull's depth over its root [R] (m), or
    None for growth.b2 everywhere: where the hull over a root is thinner than
    growth.lift_depth, the lift off the scalp shrinks with it (slicked, tied or short hair
    lies flat; a lift made for a deep layer carries it out of the hull within a centimetre)."""
    if cfg.lift_depth <= 0:
        return None
    scale = np.clip(depth / cfg.lift_depth, LIFT_MIN, 1.0)
    return (cfg.b1 + (cfg.b2 - cfg.b1) * scale).astype(np.float32)


def lift_along(lift: np.ndarray | None, R: int, s: float, cfg: GrowthConfig
               ) -> np.ndarray | None:
    """The E_B^H ramp starts [R] at arc length s (m) from the root: each hair's (lift, or
    growth.b2) scaled by min(1, s / growth.lift_run) above growth.b1; lift itself where
    growth.lift_run is 0 or s has passed it."""
    if cfg.lift_run <= 0 or s >= cfg.lift_run:
        return lift
    full = np.full(R, cfg.b2, np.float32) if lift is None else lift
    return (cfg.b1 + (full - cfg.b1) * (s / cfg.lift_run)).astype(np.float32)


def _segment(obs: Observer, step: SegmentStep, P: np.ndarray, pd: np.ndarray, l: int,
             ls: float, trust: np.ndarray | None = None, lift: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One batch's next segment: directions [n, F, 3], ld at the new tips [n, F] and whether
    each frame had an observed orientation [n, F]. trust [n]: the hairs growth.trust_decay
    applies to (None: the observer's default); lift [n]: their E_B^H ramp starts."""
    n, F = P.shape[:2]
    o, used, rows = obs.observe(P.reshape(-1, 3), np.tile(np.arange(F), n), pd.reshape(-1, 3),
                                None if trust is None else np.repeat(trust, F))
    o, has_o = o.reshape(n, F, 3), (used > 0).reshape(n, F)
    if rows is not None:
        rows = rows.reshape(n, F, 3, 4)
    d, _, _, ld_new = step(P, pd, o, has_o, np.full(n, (l - 1) * ls), np.full(n, l),
                           with_ld=True, flow=rows, lift=lift)
    return d, ld_new, has_o


def grow(volume: Volume, roots: Roots, theta: np.ndarray, confidence: np.ndarray,
         config: Config | None = None, device=None, progress: bool = True,
         resume: dict | None = None, checkpoint=None, checkpoint_seconds: float = -1.0,
         machinery: tuple | None = None, labels: np.ndarray | None = None,
         flow: np.ndarray | None = None) -> tuple:
    """Grow every root's hair; returns positions [R, F, P, 3], point counts [R] and stop
    codes [R].

    theta, confidence: [F, C, H, W] orientation maps of every frame and camera.
    checkpoint(state) is called every checkpoint_seconds (0: every segment) with the loop's
    state; passing that state back as resume continues where it stopped, bit for bit.
    machinery: (Observer, SegmentStep) of growth_machinery, to reuse their device uploads.
    labels: [C, F, H, W] segmentation, for the hair-label stop test (growth.hair_stop; its
    hair grown by growth.hair_stop_reach first).
    flow: [F, C, H, W, 2] backward optical flow, for E_F (growth.alpha5 > 0).
    Also returns each hair's stop code [R] int8, an index into STOP_REASONS.
    """
    import time
    cfg = (config or Config()).growth
    F = volume.occupancy.shape[0]
    R = len(roots)
    ls = cfg.segment_length
    max_seg = max(1, int(np.floor(cfg.max_length / ls)))
    obs, step = machinery or growth_machinery(volume, theta, confidence, config, device, flow)
    batch = cfg.batch_size if cfg.batch_size > 0 else batch_size(step.rt, F)
    root_depth = volume.ld(roots.positions, 0)   # the hull's depth over each root, frame 0
    trusting = None     # the hairs growth.trust_decay applies to: a root deep in the hull
    if cfg.trust_decay > 0 and cfg.trust_root_depth > 0:
        trusting = root_depth > cfg.trust_root_depth
    lift = lift_ramps(root_depth, cfg)
    if resume is not None:
        tips, prev = resume["tips"].copy(), resume["prev"].copy()
        count, active = resume["count"].copy(), resume["active"].copy()
        chunks = list(np.moveaxis(resume["positions"], 2, 0))
        first = int(resume["segment"]) + 1
        stop_code = resume["stop"].copy() if "stop" in resume else np.zeros(R, np.int8)
        seen = resume["seen"].copy() if "seen" in resume else np.ones(R, bool)
        off_since = resume["off_since"].copy() if "off_since" in resume \
            else np.full(R, -1, np.int64)
    else:
        tips = np.repeat(roots.positions[:, None, :], F, axis=1)
        prev = np.repeat(roots.directions[:, None, :], F, axis=1)
        chunks = [tips.astype(np.float32)]       # point l of every hair, [R, F, 3]
        count = np.ones(R, np.int32)
        active = np.arange(R)
        first = 1
        stop_code = np.zeros(R, np.int8)
        seen = np.zeros(R, bool)                   # has any camera pair seen the hair yet
        off_since = np.full(R, -1, np.int64)       # first segment of a run of failed votes
    if labels is not None and cfg.hair_stop > 0:
        labels = hair_reach(labels, reach_pixels(volume, cfg.hair_stop_reach))
    off_window = int(round(cfg.hair_stop_window / ls))
    window = max(1, int(round(cfg.unobserved_length / ls)))
    deep_window = max(1, int(round(cfg.unobserved_deep_length / ls))) \
        if cfg.unobserved_deep_length > 0 else window
    ring = max(window, deep_window)
    if resume is not None and "missing" in resume:
        missing = resume["missing"].copy()
    else:
        missing = np.zeros((R, ring), np.float32)   # share of frames unobserved, last segments
    if resume is not None and "observed_at" in resume:
        observed_at = resume["observed_at"].copy()
    else:           # the last segment each hair was observed at (growth.unobserved_cut)
        observed_at = count.astype(np.int64) - 1
    bar = None
    if progress:
        from .progress import bar as progress_bar
        bar = progress_bar(total=max_seg, initial=first - 1, desc="growth", unit="segment")
    last_save = time.monotonic()
    for l in range(first, max_seg + 1):
        if len(active) == 0:
            break
        P, pd = tips[active], prev[active]
        n = len(active)
        lift_l = lift_along(lift, R, l * ls, cfg)
        d, ld_new, has_o = np.empty((n, F, 3), np.float32), np.empty((n, F), np.float32), \
            np.empty((n, F), bool)
        for lo in range(0, n, batch):
            b = slice(lo, min(n, lo + batch))
            d[b], ld_new[b], has_o[b] = _segment(obs, step, P[b], pd[b], l, ls,
                                                 None if trusting is None else trusting[active[b]],
                                                 None if lift_l is None else lift_l[active[b]])
        new = P + ls * d
        off = None
        if labels is not None and cfg.hair_stop > 0 and l % max(1, cfg.hair_stop_every) == 0:
            off = not_hair(volume, labels, new, cfg.hair_stop)
        left = _stop(ld_new, cfg)
        stop = left
        if off is not None:
            stop = left | label_vote(_stop(ld_new, cfg, off) & ~left, off_since, active, l,
                                     off_window, count)
        observed = has_o.mean(axis=1)             # share of frames with an orientation
        missing[active, l % ring] = 1.0 - observed
        seen[active] |= has_o.any(axis=1)
        unseen = np.zeros_like(stop)
        if cfg.unobserved_stop <= 1.0:
            unseen = _unobserved(missing[active], l, ld_new, window, deep_window, cfg)
        code = np.where(left, 1, np.where(stop, 2, np.where(unseen, 3, 0)))
        stop |= unseen
        never = unseen & ~seen[active]
        code[never] = 4
        stop_code[active[stop]] = code[stop]
        if cfg.unobserved_cut > 0:        # back to the last point the cameras held
            observed_at[active[observed >= cfg.unobserved_cut]] = l
            cut = active[code == 3]
            count[cut] = np.minimum(count[cut], observed_at[cut] + 1)
        count[active[never]] = 1                   # finish() drops hairs of one point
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
        if checkpoint is not None and checkpoint_seconds >= 0 and len(active) and \
                time.monotonic() - last_save >= checkpoint_seconds:
            checkpoint({"segment": np.int64(l), "tips": tips, "prev": prev, "count": count,
                        "active": active, "positions": np.stack(chunks, axis=2),
                        "missing": missing, "stop": stop_code, "seen": seen,
                        "observed_at": observed_at, "off_since": off_since})
            last_save = time.monotonic()
    if bar:
        bar.close()
    positions = np.stack(chunks, axis=2)             # [R, F, P, 3]
    return positions, count, stop_code


def label_vote(failed: np.ndarray, off_since: np.ndarray, active: np.ndarray, l: int,
               window: int, count: np.ndarray) -> np.ndarray:
    """bool [n]: the hair-label stop at segment l, for the active hairs whose tips failed
    the vote (failed). A hair stops once its tips have failed at every test for ``window``
    segments (growth.hair_stop_window); it is then cut back to where that run began.
    off_since [R] (-1: the last test passed) and count [R] are updated in place."""
    run = off_since[active]
    run = np.where(failed, np.where(run < 0, l, run), -1)
    off_since[active] = run
    stop = failed & (l - run >= window)
    if window > 0:
        cut = active[stop]
        count[cut] = np.minimum(count[cut], off_since[cut])
    return stop


def _unobserved(missing: np.ndarray, l: int, ld: np.ndarray, window: int, deep_window: int,
                cfg: GrowthConfig) -> np.ndarray:
    """bool [n]: the unobserved stop at segment l. A tip deeper than
    growth.unobserved_deep_depth in every frame looks back over deep_window segments, others
    over window: hair in front hides what runs inside the layer, and that hair comes back
    into view further on; near the surface, a hair the cameras lose has left the hair."""
    if deep_window == window:
        k = np.full(len(missing), window)
    else:
        k = np.where(ld.min(axis=1) > cfg.unobserved_deep_depth, deep_window, window)
    return (unobserved_share(missing, l, k) >= cfg.unobserved_stop) & (l >= k)


def unobserved_share(missing: np.ndarray, l: int, k: np.ndarray) -> np.ndarray:
    """[n]: the mean of each hair's last k[i] entries of its ring of unobserved shares
    (missing [n, ring], segment l's entry at l % ring)."""
    ring = missing.shape[1]
    k = np.minimum(np.asarray(k), ring)
    if np.all(k == ring):
        return missing.mean(axis=1)
    # a hair looking back over the whole ring sums it in any order, the others only their
    # newest max(k) entries: a 200 mm deep window's ring is 250 segments, and a cumulative
    # sum over all of it for every hair took 90-150 ms a segment at 10,000 hairs. The sums
    # are exact in float64 (shares of frames, float32, a few hundred of them), so the order
    # changes nothing
    out = np.empty(len(k))
    full = k == ring
    if full.any():
        out[full] = missing[full].sum(axis=1, dtype=np.float64) / ring
    part = np.flatnonzero(~full)
    if len(part):
        kp = k[part]
        newest_first = missing[part[:, None], (l - np.arange(int(kp.max()))) % ring]
        sums = np.cumsum(newest_first, axis=1, dtype=np.float64)
        out[part] = sums[np.arange(len(kp)), kp - 1] / kp
    return out


def trim_tips(count: np.ndarray, stop: np.ndarray, cfg: NoiseConfig, ls: float) -> np.ndarray:
    """Point counts with noise.tip_trim taken off every hair a stop rule ended (stop codes
    index STOP_REASONS; a hair at growth.max_length keeps its tip): past the stop's trigger
    the tip is no longer on hair, it had only not yet been caught."""
    cut = int(round(cfg.tip_trim / ls))
    if cut <= 0:
        return count
    ended = np.asarray(stop) != STOP_REASONS.index("max_length")
    return np.where(ended, np.maximum(1, count - cut), count).astype(count.dtype)


def _short_ended(count: np.ndarray, stop: np.ndarray, reason: str, limit: float, ls: float
                 ) -> np.ndarray:
    """bool [R]: hairs the stop rule `reason` (STOP_REASONS) ended shorter than limit (m)."""
    short = (np.asarray(count) - 1) * ls < limit
    return short & (np.asarray(stop) == STOP_REASONS.index(reason))


def label_stubs(count: np.ndarray, stop: np.ndarray, cfg: NoiseConfig, ls: float) -> np.ndarray:
    """bool [R]: hairs the hair-label test ended shorter than noise.label_stub. The root
    was kept because its fronto-parallel camera labels it hair; when most cameras that see
    the hair's first millimetres do not, the root is on skin or background mislabelled."""
    return _short_ended(count, stop, "hair_label", cfg.label_stub, ls)


def unobserved_stubs(count: np.ndarray, stop: np.ndarray, cfg: NoiseConfig, ls: float
                     ) -> np.ndarray:
    """bool [R]: hairs the unobserved stop ended shorter than noise.unobserved_stub (after
    growth.unobserved_cut took off what no camera held): the cameras followed them for
    under a centimetre from the root, and then lost them."""
    return _short_ended(count, stop, "unobserved", cfg.unobserved_stub, ls)


def end_counts(count: np.ndarray, stop: np.ndarray, cfg: NoiseConfig, ls: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The point counts Eq. 10 sees, and which hairs were stubs the hair-label test and the
    unobserved stop ended: tips trimmed (noise.tip_trim), those stubs cut to one point,
    which finish() drops. One rule for `reconstruct` and for `export --max-noise`, so that
    both keep the same hairs."""
    count = trim_tips(count, stop, cfg, ls)
    off_hair = label_stubs(count, stop, cfg, ls)
    unseen = unobserved_stubs(count, stop, cfg, ls)
    return np.where(off_hair | unseen, 1, count).astype(count.dtype), off_hair, unseen


def run_noise(values: dict) -> NoiseConfig:
    """The end rules a finished run used, from its report's [noise] section. A run from
    before noise.label_stub (or noise.unobserved_stub) existed kept its stubs: a missing
    value is 0, not today's default."""
    return NoiseConfig(tip_trim=float(values.get("tip_trim", 0.0)),
                       label_stub=float(values.get("label_stub", 0.0)),
                       unobserved_stub=float(values.get("unobserved_stub", 0.0)))


def past_count_nan(positions: np.ndarray, count: np.ndarray) -> np.ndarray:
    """float32 [H, F, P, 3] with each hair's points past its count NaN, as the result's
    contract has unused points (tips trim_tips took off are unused points)."""
    out = positions.astype(np.float32)                         # one copy, NaN set in place
    past = np.arange(out.shape[2])[None, :] >= np.asarray(count)[:, None]
    np.copyto(out, np.float32(np.nan), where=past[:, None, :, None])   # no index arrays
    return out


def finish(positions: np.ndarray, count: np.ndarray, config: Config | None = None) -> Strands:
    """Noise measure and removal (Eq. 10); hairs of a single point are dropped too (counts
    as trim_tips leaves them, where tips are trimmed: the points past them become NaN)."""
    cfg = config or Config()
    noise = noise_measure(positions, count, cfg.growth.segment_length)
    auto = noise_threshold(noise, replace(cfg.noise, threshold=-1.0),
                           (count - 1) * cfg.growth.segment_length)
    # a threshold given outright applies whatever noise.remove says; else the rule's, if asked
    applied = (cfg.noise.threshold if cfg.noise.threshold >= 0
               else auto if cfg.noise.remove else float("inf"))
    noisy = (noise > applied) & (count >= 2)
    idx = np.nonzero((count >= 2) & ~noisy)[0]
    P = int(count[idx].max()) if len(idx) else 1
    return Strands(past_count_nan(positions[idx, :, :P], count[idx]), count[idx], noise[idx].astype(np.float32),
                   idx.astype(np.int32), {"noise_threshold": _finite(applied),
                                          "noise_threshold_auto": _finite(auto),
                                          "hairs_grown": int(len(count)),
                                          "hairs_kept": int(len(idx)),
                                          "hairs_removed_noise": int(noisy.sum()),
                                          "hairs_too_short": int(np.sum(count < 2))})


def _finite(v: float) -> float | None:
    """A threshold for report.json: None (null) where none applies (JSON has no inf)."""
    return float(v) if np.isfinite(v) else None
