"""Named looks for synthetic renders: hair and skin colours, lighting, camera faults.

``classic`` is the look every preset had before looks existed (1.5 px shaded wisps, even
light, no camera faults); the accuracy tests' floors and the paper preset's figures are
measured on it. The others render strands at their true width as sub-pixel coverage with
a two-lobe hair shading model, self-shadowing, sensor noise, defocus and uneven light, so
that the reconstruction is not tuned on its own mirror image (issue 14). Colours are
given as they look on screen (sRGB, what a colour picker shows); photographic looks shade
in linear light and are written through the sRGB curve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Look:
    """Everything about a render that is not geometry."""

    name: str
    hair: tuple = (0.30, 0.17, 0.08)     # linear RGB, the groom's mean colour
    hair_spread: float = 0.3             # per-strand brightness spread (x U(1 - s, 1 + s))
    skin: tuple = (0.86, 0.60, 0.48)
    screen: tuple = (0.16, 0.55, 0.20)
    photographic: bool = True            # False: the classic wisps and shading
    width_um: float = 70.0               # fibre diameter (photographic)
    fibres: int = 6                      # fibres drawn per ground-truth strand: a strand of the
    clump_mm: float = 0.5                # truth stands for a lock of this many hairs, within this
                                         # of it (a head has ~100,000 hairs; a groom, 5-50,000)
    light: tuple = (-0.5, -0.4, 0.75)    # towards the key light
    key: float = 1.0                     # key light intensity
    ambient: float = 0.25                # fill light, from everywhere
    gradient: float = 0.25               # uneven light: intensity varies this much across the view
    spec_r: float = 0.15                 # primary (white) lobe: strength, width (deg), shift (deg)
    spec_r_width: float = 6.0
    spec_r_shift: float = -5.0
    spec_trt: float = 0.12              # secondary (hair-coloured) lobe
    spec_trt_width: float = 12.0
    spec_trt_shift: float = 7.5
    shadow: float = 0.6                  # self-shadowing: optical depth per strand crossed
    noise: float = 0.012                 # sensor noise: read noise (sigma, in [0, 1])
    shot: float = 0.02                   # photon noise: sigma = shot x sqrt(value)
    defocus_px: float = 0.6              # Gaussian blur sigma
    vignette: float = 0.15               # corners darker by this share

    def linear(self, name: str) -> np.ndarray:
        """One of the look's colours (hair, skin, screen) in linear light."""
        return srgb_to_linear(np.asarray(getattr(self, name), float))

    @property
    def light_dir(self) -> np.ndarray:
        v = np.asarray(self.light, float)
        return v / np.linalg.norm(v)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


LOOKS: dict[str, Look] = {look.name: look for look in (
    Look("classic", photographic=False, noise=0.01, shot=0.0, defocus_px=0.0, vignette=0.0,
         gradient=0.0),
    Look("studio"),                                            # brown hair, light skin
    Look("black", hair=(0.06, 0.05, 0.045), skin=(0.70, 0.50, 0.38), spec_r=0.25,
         noise=0.018, defocus_px=0.8),
    Look("blond", hair=(0.75, 0.60, 0.38), skin=(0.90, 0.72, 0.62), spec_r=0.12,
         spec_trt=0.15, light=(0.3, -0.6, 0.7), gradient=0.35),
    Look("brown-tan", hair=(0.36, 0.24, 0.15), skin=(0.62, 0.44, 0.32), key=0.9,
         noise=0.02, shot=0.03, light=(-0.2, -0.8, 0.5), gradient=0.4),   # hair close to skin
    Look("auburn-dark", hair=(0.45, 0.20, 0.10), skin=(0.40, 0.26, 0.18), defocus_px=1.0,
         light=(-0.7, 0.1, 0.6)),
)}


def look_named(name: str) -> Look:
    if name not in LOOKS:
        raise ValueError(f"look '{name}' is not one of {', '.join(LOOKS)}")
    return LOOKS[name]


def hair_colours(look: Look, n: int, rng: np.random.Generator) -> np.ndarray:
    """Per-strand base colours around the look's hair colour (classic: its old palette)."""
    if not look.photographic:
        palette = np.array([[0.18, 0.10, 0.05], [0.30, 0.17, 0.08], [0.45, 0.28, 0.13],
                            [0.12, 0.07, 0.04], [0.55, 0.36, 0.17], [0.38, 0.15, 0.07]])
        c = palette[rng.integers(0, len(palette), size=n)] * rng.uniform(0.7, 1.3, size=(n, 1))
        return np.clip(c, 0, 1)
    s = look.hair_spread
    c = look.linear("hair")[None, :] * rng.uniform(1 - s, 1 + s, size=(n, 1))
    return np.clip(c, 0, 1)

