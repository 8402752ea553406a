"""What a reconstruction will need in memory, estimated before any stage allocates it.

A voxel size, margin, image size, frame count or root count that the machine cannot hold
is refused up front with the estimate and the parameters behind it, not a NumPy
MemoryError minutes in. The estimates are upper bounds of each stage's largest arrays
(a stage holds little else), so a refused run would not have fitted.
"""

from __future__ import annotations

import os

import numpy as np

from .capture import Capture
from .config import Config, ConfigError

# bytes per voxel the volume stage keeps besides the per-frame occupancy: the scalp's
# distance field and its nearest point and normal, the distance transform's indices
FIELD_BYTES_PER_VOXEL = 4 + 12 + 12 + 12 + 1
# bytes per voxel and frame: occupancy, ld (float16) and the surface's nearest indices
FRAME_BYTES_PER_VOXEL = 1 + 2 + 12
# bytes per hair point and frame while growing and finishing, at most three float32 xyz
# copies at once: the segment chunks and their stacked copy while growing; then the grown
# positions, the kept hairs' slice and the result's copy (NaN past each count). The noise
# measure reads float64 a slice of hairs at a time (hairocl.strands.NOISE_CHUNK); it read
# a float64 copy of every point and its second differences before, 60 bytes in all
GROWTH_BYTES_PER_POINT = 3 * (4 + 4 + 4)
# and one copy more with seeds on seen hair (growth.seed_spacing): the roots' growth and the
# stage that adds the seeded hairs after it (hairocl.seeds.seeded_hairs)
SEED_BYTES_PER_POINT = 4 + 4 + 4


def physical_memory() -> int:
    """This machine's memory in bytes (HAIROCL_MEMORY_BYTES overrides it, for tests)."""
    env = os.environ.get("HAIROCL_MEMORY_BYTES")
    if env:
        return int(float(env))
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):   # pragma: no cover - no sysconf
        return 1 << 62


def needs(capture: Capture, config: Config) -> dict[str, tuple[int, str]]:
    """Per stage, (bytes it needs at most, the parameters that set it)."""
    C, F = capture.n_cameras, capture.n_frames
    H = max(c.height for c in capture.cameras)
    W = max(c.width for c in capture.cameras)
    v = config.volume
    lo, hi = np.asarray(capture.scalp.bounds, float)
    box = np.ceil((hi - lo + 2 * v.margin) / v.voxel_size)
    voxels = float(np.prod(box))
    bits = max(1, int(np.ceil(C / 8)))
    g = config.growth
    points = float(config.roots.count) * F * (np.floor(g.max_length / g.segment_length) + 1)
    images = float(C) * F * H * W
    return {
        "maps": (int(images * (1 + 4 + 4)), f"{C} cameras x {F} frames of {W}x{H} pixels"),
        "volume": (int(voxels * (F * (FRAME_BYTES_PER_VOXEL + bits) + FIELD_BYTES_PER_VOXEL)
                       + images),
                   f"volume.voxel_size = {v.voxel_size:g} m and volume.margin = {v.margin:g} m "
                   f"({voxels:.3g} voxels) over {F} frames"),
        "growth": (int(points * (GROWTH_BYTES_PER_POINT
                                 + (SEED_BYTES_PER_POINT if g.seed_spacing > 0 else 0))),
                   f"roots.count = {config.roots.count}, growth.max_length = {g.max_length:g} m "
                   f"at growth.segment_length = {g.segment_length:g} m over {F} frames"),
    }


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} PiB"


def check_fits(capture: Capture, config: Config) -> None:
    """Raise ConfigError when a stage would need more memory than the machine has."""
    have = physical_memory()
    for stage, (need, why) in needs(capture, config).items():
        if need > have:
            raise ConfigError(f"{capture.path}: the {stage} stage needs up to {_size(need)} "
                              f"({why}); this machine has {_size(have)}")
