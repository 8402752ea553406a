"""Camera rigs: the paper's one-sided hexagonal frame, and a ring all around."""

from __future__ import annotations

import math

import numpy as np

from ..cameras import Camera, look_at

RIGS = ("paper", "ring")
PAPER_DISTORTION = (-0.03, 0.01, 0.0, 0.0, 0.0)


def _hexagon_radius(azimuth_deg: float, diameter: float) -> float:
    """Distance from the centre to a regular hexagon's edge (vertices at 0°, 60°, …)."""
    a = math.radians((azimuth_deg % 60.0) - 30.0)
    return (diameter / 2) * math.cos(math.radians(30.0)) / math.cos(a)


def paper_rig(target: np.ndarray, side: np.ndarray, up: np.ndarray, n: int = 12,
              width: int = 640, height: int = 480, diameter: float = 2.0,
              heights: tuple = (-0.32, 0.0, 0.32), focal: float | None = None) -> list[Camera]:
    """n cameras on one side of a hexagonal frame (the paper's 12 VGA Dragonflies);
    focal in pixels (default: the paper rig's lenses, 1100 px at 640 wide)."""
    rows = 3 if n >= 9 else 2
    hs = heights if rows == 3 else (heights[0] * 0.6, heights[-1] * 0.6)
    cols = math.ceil(n / rows)
    side_az = math.degrees(math.atan2(side[1], side[0]))
    spread = 120.0
    azs = [side_az - spread / 2 + spread * (c + 0.5) / cols for c in range(cols)]
    focal = focal or 1100.0 * width / 640.0
    cams = []
    for r in range(rows):
        for c in range(cols):
            if len(cams) == n:
                break
            az = azs[c] + (spread / cols / 4.0) * (1 if r % 2 else -1) * (rows > 1)
            rad = _hexagon_radius(az, diameter)
            eye = target + rad * np.array([math.cos(math.radians(az)), math.sin(math.radians(az)), 0.0]) \
                + up * hs[r]
            cams.append(look_at(f"cam{len(cams):02d}", eye, target, up, width, height, focal,
                                PAPER_DISTORTION))
    return cams


def ring_rig(target: np.ndarray, up: np.ndarray, n: int = 8, width: int = 640,
             height: int = 480, radius: float = 1.0, focal: float | None = None) -> list[Camera]:
    """n cameras all around at alternating heights, aimed at the target."""
    focal = focal or 1100.0 * width / 640.0
    cams = []
    for i in range(n):
        az = 2 * math.pi * i / n
        eye = target + radius * np.array([math.cos(az), math.sin(az), 0.0]) \
            + up * (0.25 if i % 2 else -0.1)
        cams.append(look_at(f"cam{i:02d}", eye, target, up, width, height, focal,
                            PAPER_DISTORTION))
    return cams
