"""Every parameter of ALGORITHM.md, by stage, with the paper's defaults and units.

Lengths are metres, angles degrees unless a name says otherwise, pixel sizes pixels.
Each field's metadata carries its unit and a note; where the paper is silent or
self-contradictory the note says what was chosen. Loaded from TOML (``[growth]``,
``[orientation]``, …), overridden with ``section.key=value`` strings (the CLI's
``--set``), and written back resolved into every result folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _p(default: Any, unit: str, doc: str, *, lo: float | None = None, gt: float | None = None,
       hi: float | None = None, choices: tuple | None = None, check=None):
    """A parameter field with its unit, a note on where its value comes from, and what it
    may be: ``lo`` <= value (``gt`` < value) <= ``hi`` (for a list, each item, and the list
    not empty), one of ``choices``, or ``check(value)`` raising ValueError. Numbers must
    also be finite. ``Config.set`` reads these declarations (``check_value``)."""
    meta = {"unit": unit, "doc": doc, "lo": lo, "gt": gt, "hi": hi, "choices": choices,
            "check": check}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: json.loads(json.dumps(default)), metadata=meta)
    return field(default=default, metadata=meta)


def _range_fault(v: float, meta) -> str | None:
    """What is wrong with the number v against a field's declared range, or None."""
    if not math.isfinite(v):
        return "must be a finite number"
    lo, gt, hi = meta.get("lo"), meta.get("gt"), meta.get("hi")
    if gt is not None and not v > gt:
        return f"must be above {gt:g}"
    if lo is not None and v < lo:
        return f"must be at least {lo:g}"
    if hi is not None and v > hi:
        return f"must be at most {hi:g}"
    return None


def check_value(name: str, value: Any, meta) -> None:
    """Raise ValueError saying what is wrong with ``value`` for the parameter ``name``."""
    fault = None
    if isinstance(value, bool):
        pass
    elif isinstance(value, (int, float)):
        fault = _range_fault(float(value), meta)
    elif isinstance(value, list):
        if not value:
            fault = "must not be empty"
        for v in value:
            fault = fault or _range_fault(float(v), meta)
    choices = meta.get("choices")
    if fault is None and choices is not None and value not in choices:
        fault = f"expected one of {', '.join(map(str, choices))}"
    if fault is None and meta.get("check") is not None:
        try:
            meta["check"](value)
        except ValueError as exc:
            fault = str(exc)
    if fault:
        raise ValueError(f"{name} = {value!r}: {fault}")


def _index_list(what: str):
    """A check of a comma list of indices and inclusive ranges ('0-29', '0,5,10'); empty is
    the default set."""
    def check(spec: str) -> None:
        for part in filter(None, (p.strip() for p in spec.split(","))):
            try:
                a, b = (int(v) for v in part.split("-", 1)) if "-" in part else (int(part),) * 2
            except ValueError:
                raise ValueError(f"expected {what} indices, e.g. 0,3 or 0-2") from None
            if a < 0 or b < a:
                raise ValueError(f"'{part}' is not a range of {what} indices (write low-high)")
    return check


def _formats(spec: str) -> None:
    known = ("data", "usd", "hair", "ply")
    fm = [f.strip() for f in spec.split(",") if f.strip()]
    bad = [f for f in fm if f not in known]
    if bad or not fm:
        raise ValueError(f"unknown format {bad[0]!r} (known: {', '.join(known)})" if bad
                         else f"no format named (known: {', '.join(known)})")


@dataclass
class SegmentConfig:
    """HSV chroma keying (paper §4): background key, then skin key, dark pixels are hair."""

    background_hue: float = _p(120.0, "deg", "green screen hue (OpenCV hue x2)", lo=0.0, hi=360.0)
    background_hue_tol: float = _p(25.0, "deg", "hue distance still keyed as background", lo=0.0, hi=180.0)
    background_min_saturation: float = _p(0.25, "1", "background must be at least this saturated", lo=0.0, hi=1.0)
    background_min_value: float = _p(0.15, "1", "pixels darker than this are never background", lo=0.0, hi=1.0)
    skin_hue: float = _p(18.0, "deg", "skin hue", lo=0.0, hi=360.0)
    skin_hue_tol: float = _p(15.0, "deg", "hue distance still keyed as skin", lo=0.0, hi=180.0)
    skin_min_saturation: float = _p(0.15, "1", "skin saturation range, low end", lo=0.0, hi=1.0)
    skin_max_saturation: float = _p(0.52, "1", "skin saturation range, high end: brown hair "
                                                            "of the same hue is more saturated", lo=0.0, hi=1.0)
    skin_min_value: float = _p(0.28, "1", "skin is at least this bright", lo=0.0, hi=1.0)
    dark_value: float = _p(0.12, "1", "very dark pixels count as foreground hair (paper §4)", lo=0.0, hi=1.0)
    method: str = _p("adaptive", "-", "'adaptive' (default): the HSV rule above seeds a colour "
                                      "and texture model learnt from this capture's images; "
                                      "'hsv': the rule alone (issue 14, docs/DECISIONS.md)", choices=("adaptive", "hsv"))
    denoise: float = _p(0.6, "px", "Gaussian blur before keying (sensor noise keys as speckle)", lo=0.0, hi=20.0)
    smooth: float = _p(1.0, "px", "Gaussian smoothing of the class posteriors (label speckle)", lo=0.0, hi=20.0)


@dataclass
class OrientationConfig:
    """The oriented filter bank (ALGORITHM.md, 2D orientation)."""

    angles: int = _p(64, "count", "K angles theta_i = i*pi/K; the field uses 32 to 180", lo=4, hi=720)
    wavelengths: list = _p([4.0, 8.0], "px", "the scale of each filter: a Gabor's period (the "
                                             "default: 4 and 8, OpenCV's usual bank), the "
                                             "across-strand Gaussian sigma of the odd, even and "
                                             "quadrature kernels (there 1 and 2 suit strands "
                                             "thinner than a pixel): docs/DECISIONS.md, "
                                             "'Orientation filter'", gt=0.0, hi=64.0)
    elongation: float = _p(2.0, "1", "along-strand sigma / across-strand sigma", gt=0.0, hi=20.0)
    filter: str = _p("gabor", "-", "'gabor' (default: an even Gabor, the texture of locks; "
                                   "docs/DECISIONS.md, 'A Gabor bank'), 'quadrature' (the odd and "
                                   "even kernels' energy; the default before), 'odd' (first "
                                   "derivative across: edges; the bank before issue 14) or "
                                   "'even' (second derivative: a strand's crest)",
                     choices=("gabor", "quadrature", "odd", "even"))
    scales: str = _p("sum", "-", "how the scales' response curves combine: 'sum' (default: "
                                 "the curves added, then one analysis) or 'best' (each scale's "
                                 "analysis, the more confident kept per pixel; the default "
                                 "before the Gabor bank)", choices=("sum", "best"))
    harmonics: int = _p(7, "count", "angular harmonics per parity steering the bank (odd "
                                    "m = 1, 3, ...; even m = 0, 2, ...); 7 reproduce "
                                    "elongation-3 kernels to 1.2% (odd) and 3.5% (even) L2, "
                                    "the default Gabor to 9.5% (11 measured the same "
                                    "accuracy on the quick set's views)", lo=1, hi=31)
    radius_sigmas: float = _p(4.0, "1", "kernel half-size in sigmas: of the larger axis for "
                                        "odd, even and quadrature kernels (3 suits them), of "
                                        "the across-strand sigma for a Gabor (OpenCV's rule "
                                        "is 3; 4 measured better)", gt=0.0, hi=10.0)
    max_confidence: float = _p(100.0, "1/rad^2", "confidence 1/sigma^2 is clamped here", gt=0.0)
    min_response: float = _p(1e-4, "luminance", "a pixel whose response curve spans less than "
                                                "this has no direction (confidence 0); far below "
                                                "one 8-bit step, above float32 round-off", lo=0.0)
    smooth: float = _p(0.0, "px", "sigma of a Gaussian over each image's doubled-angle field "
                                  "(cos 2theta, sin 2theta), weighted by confidence, after the "
                                  "bank; confidence is the bank's. 2 px cut the 2D error against "
                                  "the front-most true strand by 22-37% on the quick set and "
                                  "both presets (ruby studio 10.8 -> 7.8 deg) but moved F1 by "
                                  "-0.002 over the quick set and cost ruby brown-tan 0.03: Eq. "
                                  "1's disc already averages the field, and the 3D reading of "
                                  "the seen hair did not improve (docs/DECISIONS.md, "
                                  "'Orientation smoothed over the lock'); 0 (default): the "
                                  "bank's own angle per pixel", lo=0.0, hi=32.0)


@dataclass
class VolumeConfig:
    """Visual hull, distance fields, visibility (paper §3.1, §3.2)."""

    voxel_size: float = _p(2e-3, "m", "grid spacing of the carve and the distance fields", gt=0.0)
    margin: float = _p(0.15, "m", "box around the scalp mesh, before it is cut to the views", lo=0.0)
    visibility_eps_voxels: float = _p(2.0, "voxels", "depth test slack, scaled by 1/|n.v|", lo=0.0)
    silhouette_slack: float = _p(1.5, "px", "a camera carves only past this distance beyond "
                                            "the voxel's footprint: single strands fall under "
                                            "half a pixel's coverage and out of the mask", lo=0.0)
    min_views: int = _p(2, "count", "a voxel seen by fewer cameras is not in the hull (one view "
                                    "leaves depth unconstrained)", lo=1)
    outside_band: float = _p(10e-3, "m", "the grid keeps this much room outside the hull for ld", lo=0.0)
    depth_scale: int = _p(0, "1", "depth maps at 1/depth_scale of the image resolution; 0: as "
                                  "many pixels as a voxel spans (the hull has no finer detail)", lo=0, hi=64)


@dataclass
class RootsConfig:
    """Hair roots and initial directions (paper §4, ALGORITHM.md)."""

    count: int = _p(20000, "count", "Saff-Kuijlaars directions over the whole sphere cast onto "
                    "the scalp (about 40% land in the scalp region a one-sided rig faces); "
                    "coverage, not per-hair accuracy: 10,000 -> 20,000 raised F1 on all 29 "
                    "quick-rig runs measured (+0.026 mean), precision unchanged, for twice "
                    "the growth time (docs/DECISIONS.md, 'More roots')", lo=1, hi=10_000_000)
    scalp_polar_max: float = _p(100.0, "deg", "scalp region of a whole head: polar angle from up", lo=0.0, hi=180.0)
    scalp_polar_back: float = _p(120.0, "deg", "the same limit straight behind the face: the "
                                               "nape's hairline lies lower than the temples' "
                                               "(on the cosine of the azimuth from the face "
                                               "between; needs a face direction, given or "
                                               "inferred): 120 over the quick set, "
                                               "docs/DECISIONS.md 'Roots behind and beside the "
                                               "face'", lo=0.0, hi=180.0)
    beyond_cap: float = _p(1.2, "1", "on a whole head, a candidate below the cap (and off the "
                                     "face) that its camera labels hair is a root too where "
                                     "the hull over it is as thick as the cap's median within "
                                     "this factor either way: short hair low on the head, not "
                                     "hanging hair over bare skin (thicker) nor skin keyed as "
                                     "hair (thinner) (docs/DECISIONS.md, 'Where the hairline "
                                     "lies'); 0: the cap alone", lo=0.0)
    face_exclusion: float = _p(20.0, "deg", "no roots within this angle of the face direction, "
                                            "below the brow (ALGORITHM.md's 60° and the 40° "
                                            "after it left out the temples, where hair that "
                                            "falls beside the face grows: 20 over the quick "
                                            "set, docs/DECISIONS.md)", lo=0.0, hi=180.0)
    initial: str = _p("observed", "-", "d0 from the observed orientation at the root where there "
                                       "is one ('observed', ALGORITHM.md) or the paper's "
                                       "heuristic alone ('heuristic')", choices=("observed", "heuristic"))
    brow_elevation: float = _p(20.0, "deg", "the brow: elevation above the horizontal through "
                                            "the scalp centre (ALGORITHM.md leaves it unnamed)", lo=-90.0, hi=90.0)
    hair_reach: float = _p(2e-3, "m", "a candidate counts as hair when a pixel within this "
                                      "distance of its projection is labelled hair (whole pixels "
                                      "at the hull's centre, as growth.hair_stop_reach reads a "
                                      "tip): sparse hair shows skin between strands a pixel wide, "
                                      "and one pixel per root lost 2 of 3 of its roots (F1 0.570 "
                                      "-> 0.670 with masks given; 23 other runs within 0.002; "
                                      "not in the paper; 0: the pixel itself; docs/DECISIONS.md, "
                                      "'Roots of sparse hair')", lo=0.0, hi=0.02)
    unfaced: bool = _p(False, "flag", "keep candidates in the scalp region that no camera faces "
                                      "(no mask can say hair or not there)")


@dataclass
class GrowthConfig:
    """Temporally consistent growth (paper §3.3, Eq. 3-9; ALGORITHM.md departures)."""

    segment_length: float = _p(0.8e-3, "m", "Ls (paper §4: 0.8 mm)", lo=1e-4, hi=0.05)
    r0: float = _p(20e-3, "m", "R0, the curvature threshold radius (paper: typically 20 mm)", gt=0.0)
    distance: str = _p("chord", "-", "'chord' |a-b|^2 (default) or 'paper' (1-a.b)^2", choices=("chord", "paper"))
    alpha1: float = _p(10.0, "1", "weight of E_s (chord default)", lo=0.0)
    alpha2: float = _p(10.0, "1", "weight of E_SS (chord default)", lo=0.0)
    alpha3: float = _p(0.01, "1", "weight of E_C; starting value from a 2.5 mm run", lo=0.0)
    alpha4: float = _p(3.0, "1", "weight of E_B; 3 retuned at Ls = 0.8 mm (1 was the 2.5 mm "
                      "reference's): F1 0.50 -> 0.57, precision 0.70 -> 0.63 (docs/DECISIONS.md)", lo=0.0)
    scalp_weight: float = _p(5.0 / 3.0, "1", "E_B^H's weight relative to E_B^S: alpha4 weights "
                             "E_B^S, alpha4 * scalp_weight (5 by default) E_B^H (the paper has "
                             "one weight, scalp_weight = 1); E_B^H's lift off the scalp raised F1 "
                             "on 12 of 16 quick-set runs and both presets, E_B^S's weight moved "
                             "none of them (docs/DECISIONS.md)", lo=0.0)
    w_min: float = _p(0.1, "1", "W(l) = w_min + (1 - w_min) exp(-s / w_scale)", lo=0.0, hi=1.0)
    w_scale: float = _p(50e-3, "m", "length scale of W(l); s is the length grown so far", gt=0.0)
    a1: float = _p(0.0, "m", "E_B^S ramp: zero penalty for ld >= a2, full at ld = a1", lo=0.0)
    a2: float = _p(3e-3, "m", "E_B^S ramp start", gt=0.0)
    b1: float = _p(0.0, "m", "E_B^H ramp: full penalty at lh = b1", lo=0.0)
    b2: float = _p(1.5e-3, "m", "E_B^H ramp start (ALGORITHM.md: 3 mm); 1.5 mm at E_B^H's "
                               "weight 5 raised F1 on 14 of 16 quick-set runs (docs/DECISIONS.md); "
                               "0.75, 1.1 and 8 mm measured later: ruby, whose hair rests on its "
                               "bust, gains at less lift, the grooms that rise off the head lose "
                               "(docs/DECISIONS.md, 'Where precision is lost along a hair')",
                   gt=0.0)
    lift_depth: float = _p(20e-3, "m", "E_B^H's lift follows the hair layer (not in the "
                           "paper): where the hull over a root is less deep than this, b2 is "
                           "scaled by that depth / lift_depth (a quarter at least); 0: b2 at "
                           "every root. Slicked and tied hair lies in a layer under 10 mm: "
                           "ponytail F1 0.36 -> 0.50 (docs/DECISIONS.md)", lo=0.0)
    lift_run: float = _p(0.0, "m", "E_B^H's lift rises along the hair (not in the paper): at "
                          "arc length s from the root, b2 is scaled by min(1, s / lift_run), so "
                          "the hair leaves the scalp at about atan(b2 / lift_run) rather than "
                          "climbing to b2 in its first segments (at 0, the default, ruby's, "
                          "wavy's and sparse hair's first 2 mm rise at a median 52 deg, the true "
                          "hair's at 4-19, and stand 6 mm off the scalp at 10 mm against 1-3). "
                          "2 mm: small preset F1 +0.034, but the quick rig's wavy -0.062 and "
                          "fibermesh -0.015 to -0.029: the lift carries hairs up to the layer "
                          "the cameras see (docs/DECISIONS.md, 'A lift that rises along the "
                          "hair'); measured, not a default", lo=0.0)
    depth_free: float = _p(0.0, "m", "E_B^D (not in the paper): tips deeper than this inside "
                                     "the hull are pushed out towards the seen layer; 0 (the "
                                     "default) turns it off: it lifts fibermesh's hair but "
                                     "costs ruby and both presets (docs/DECISIONS.md)", lo=0.0)
    depth_ramp: float = _p(10e-3, "m", "E_B^D reaches E_B's full weight this far past depth_free", gt=0.0)
    alpha5: float = _p(0.0, "1", "weight of E_F, the normal-flow position term between frames "
                       "(not in the paper; docs/DECISIONS.md): 0 turns it and the flow off", lo=0.0)
    flow_ridge: float = _p(1e-3, "1", "E_F's quadratic is M / tr M + ridge I: directions no "
                                      "camera's flow constrains are held this weakly still", gt=0.0)
    flow_preset: str = _p("medium", "-", "OpenCV DIS optical flow preset: ultrafast, fast, medium", choices=("ultrafast", "fast", "medium"))
    degeneracy: float = _p(0.01, "1", "o is empty when (lambda1 - lambda0) / tr M is below this", lo=0.0, hi=1.0)
    coherence_power: float = _p(1.0, "1", "Eq. 2's weight of camera j is the mean confidence over "
                                          "Eq. 1's disc times its coherence (the averaged "
                                          "doubled-angle vector's length over the mean "
                                          "confidence) to this power: 1 is ALGORITHM.md's. "
                                          "2 and 3 raised the noisy brown-tan looks (ruby "
                                          "keyed +0.03) and lowered fibermesh (to -0.013): "
                                          "quick-set mean +0.001 (docs/DECISIONS.md, 'Views "
                                          "weighed by their coherence')", lo=0.0, hi=8.0)
    trust_decay: float = _p(0.0, "m", "Eq. 1-2's o at a tip deeper inside the hull than "
                                      "trust_depth gives way to the previous direction: o <- "
                                      "w o + (1 - w) d_prev, normalised, w = exp(-(ld - "
                                      "trust_depth) / trust_decay). There the cameras read the "
                                      "hair over the tip, not the tip's own (not in the paper; "
                                      "0, the default, turns it off: at 10 mm it lifts "
                                      "fibermesh by 0.3 and costs ruby up to 0.13 and the "
                                      "paper preset 0.10; docs/DECISIONS.md, 'Which stage "
                                      "costs the F1')", lo=0.0)
    trust_depth: float = _p(5e-3, "m", "the depth inside the hull where trust_decay starts", lo=0.0)
    trust_root_depth: float = _p(0.0, "m", "trust_decay applies only to hairs whose root lies "
                                           "deeper than this inside the hull (frame 0): a thick "
                                           "layer over a root is hair that stands off the head; "
                                           "0: to every hair. At 35 mm ruby holds and fibermesh "
                                           "keeps most of its gain, but the paper preset loses "
                                           "0.016 (23% of its roots lie that deep) and the "
                                           "small one 0.067", lo=0.0)
    tangent_prior: float = _p(0.1, "1", "mu of Eq. 2's prior that hair runs along the hull's "
                              "surface (not in the paper; 0: off): o is the smallest eigenvector of "
                              "M / tr M + mu n n^T, n the hull's normal at the tip. Cameras on one "
                              "side hold a line's depth loosely; 0.1 measured best over the quick set "
                              "and presets (docs/DECISIONS.md, 'A prior on Eq. 2')", lo=0.0, hi=10.0)
    tangent_views: int = _p(0, "count", "0 (default): the tangent prior's mu is the same at every "
                            "tip; V > 0: mu is tangent_prior where V or more cameras see the "
                            "tip and tangent_prior * V / n where n < V do, so that the prior "
                            "holds a line's depth harder where fewer views say it (a ring of 6 "
                            "cameras sees most hair from two: docs/DECISIONS.md, 'Cameras all "
                            "around'; measured, not yet a default); not in the paper",
                            lo=0, hi=64)
    stop: str = _p("paper", "-", "'paper' (default: any frame out, the paper's rule) or 'band' "
                   "(ALGORITHM.md's: a share of frames or a depth out); with the unobserved "
                   "stop and alpha4 = 3 the paper's rule measured better (docs/DECISIONS.md)", choices=("paper", "band"))
    stop_fraction: float = _p(0.3, "1", "band rule: stop when more than this share of frames is out", lo=0.0, hi=1.0)
    out_tolerance: float = _p(0.0, "m", "a tip counts as out of the volume when ld is below minus "
                                        "this (0: the paper's ld < 0)", lo=0.0)
    stop_depth: float = _p(5e-3, "m", "band rule: stop when any frame is this far outside", lo=0.0)
    hair_stop: float = _p(0.4, "1", "a tip also counts as out in a frame when fewer than this "
                                    "share of the cameras seeing it label it hair (the hull holds "
                                    "the head and neck too: hairs ran on past their ends into "
                                    "them); 0.4 keeps a tip two of five cameras call hair, where "
                                    "keying takes hair for skin of a close colour (docs/"
                                    "DECISIONS.md, \"The hair-label vote\"); 0 turns the test "
                                    "off (the paper has none)", lo=0.0, hi=1.0)
    unobserved_stop: float = _p(0.9, "1", "stop a hair when, over the last unobserved_length, this "
                                          "share of its (segment, frame) tips had no observed "
                                          "orientation: past that it only extrapolates (hairs "
                                          "ran on past their ends; 0.9 since the fifth stop of 2026-12-17, "
                                          "docs/DECISIONS.md \"The hair-label vote\"); 1.01 turns it "
                                          "off (the paper)", lo=0.0, hi=2.0)
    unobserved_length: float = _p(10e-3, "m", "the window of the unobserved-stop rule", gt=0.0)
    unobserved_deep_length: float = _p(0.2, "m", "the unobserved-stop window of a tip deeper "
                                                "than unobserved_deep_depth inside the hull "
                                                "in every frame: hair in front hides what "
                                                "runs inside the layer, and it comes back "
                                                "into view (fibermesh's standing hair, a "
                                                "ponytail's tie, a crest centimetres deep); "
                                                "what is not seen again is cut back by "
                                                "unobserved_cut. 0: unobserved_length "
                                                "everywhere (not in the paper; docs/"
                                                "DECISIONS.md, 'Hair the cameras lose "
                                                "inside the layer'; 30 mm until the first "
                                                "stop of 2026-12-22, 'A deep layer hides "
                                                "hair for longer')", lo=0.0)
    unobserved_deep_depth: float = _p(3e-3, "m", "the depth inside the hull past which "
                                                 "unobserved_deep_length applies", lo=0.0)
    unobserved_cut: float = _p(0.5, "1", "a hair the unobserved stop ends is cut back to the "
                                         "last segment at which at least this share of frames "
                                         "observed an orientation: past it the hair was only "
                                         "extrapolated (0: kept, as before the rule)", lo=0.0,
                               hi=1.0)
    hair_stop_reach: float = _p(2e-3, "m", "the hair-label test counts a camera's vote as hair "
                                           "when a pixel within this distance of the tip's "
                                           "projection is labelled hair (in that view's whole "
                                           "pixels at the hull's centre): a strand is far under a "
                                           "pixel wide, and a tip 2 mm beside it is on it. Sparse "
                                           "hair F1 0.17 -> 0.52, paper preset 0.851 -> 0.844 (not "
                                           "in the paper; 0: the pixel itself; docs/DECISIONS.md, "
                                           "'Thin hair and the hair-label test')", lo=0.0, hi=0.02)
    hair_stop_every: int = _p(2, "segments", "how often the hair-label test runs (it costs a "
                                             "projection per camera on the host)", lo=1)
    hair_stop_window: float = _p(1.6e-3, "m", "the hair-label test stops a hair only when "
                                              "its tip has failed the vote at every test over "
                                              "this length (1.6 mm: two tests in a row), and "
                                              "the hair is then cut back to where the failing "
                                              "run began: a tip that leaves a strand's pixels "
                                              "over skin and finds hair again grows on. Sparse "
                                              "hair 0.670 -> 0.680, ruby brown-tan keyed 0.652 "
                                              "-> 0.660, nothing measured lower by more than "
                                              "0.001; 4 mm gained twice that but took the small "
                                              "preset's precision under its floor (not in the "
                                              "paper; 0: the first failed test stops it; docs/"
                                              "DECISIONS.md, 'The hair-label window')", lo=0.0)
    seed_spacing: float = _p(4e-3, "m", "hairs grown both ways from seeds on seen hair that no "
                                        "root's hair reached, at most one per cube of this side "
                                        "(hairocl.seeds; not in the paper; 0: off, the paper's "
                                        "roots only). Over the quick set and six further "
                                        "grooms, 28 runs: mean F1 +0.022 when seeds came "
                                        "(fourth stop of 2026-12-21, first pick), +0.015 more "
                                        "from seed_pick 'best' (seventh stop); docs/"
                                        "DECISIONS.md, 'Seeds on seen hair'", lo=0.0)
    seed_cover: float = _p(4e-3, "m", "a seed lies at least this far from every hair grown "
                                      "from a root (before noise removal)", gt=0.0)
    seed_consistency: float = _p(8.0, "deg", "a seed's observed line, projected into each view "
                                             "that sees it, is within this of that view's "
                                             "orientation map: a point of the visual hull that "
                                             "is not hair gets lines from different strands "
                                             "(15: ponytail gains more, dense loses 0.016)",
                                 gt=0.0, hi=90.0)
    seed_quantile: float = _p(1.0, "1", "the seed's line test reads this quantile of its views' "
                                         "disagreements (1, the default: the worst view). The "
                                         "worst of more views is larger: at 1, 18-21% of the "
                                         "points two views see pass, 0-0.6% of those six or "
                                         "more see, so a 12-view rig seeds half as much as a "
                                         "6-view one. 0.5 lifts fibermesh on the 12-view rig "
                                         "0.469 -> 0.743 but costs wavy 0.052, ruby 0.020 and "
                                         "the paper preset 0.042 (docs/DECISIONS.md, 'The "
                                         "seeds' line test and the number of views'); "
                                         "measured, not a default", gt=0.0, hi=1.0)
    seed_agree: int = _p(5, "count", "the seed's line test reads only the views that agree "
                                     "best with its line, this many of them (fewer see it: "
                                     "all; 0: every view, the default until the third stop "
                                     "of 2026-12-25): with seed_quantile 1, this many views "
                                     "must agree to seed_consistency however many see the "
                                     "seed. With seed_explained, fibermesh on the 12-view "
                                     "dev rig 0.455 -> 0.751, curly there 0.393 -> 0.430, "
                                     "the paper preset 0.857 -> 0.852, the 6-view quick rig "
                                     "-0.015 (long) to +0.007 (fibermesh); alone it cost the "
                                     "paper preset 0.043 (docs/DECISIONS.md, 'The seeds' "
                                     "line test by agreeing views' and 'Seeds where the "
                                     "roots' hairs explain the views')", lo=0)
    seed_explained: float = _p(0.9, "1", "a seed is dropped where at least this share of the "
                                         "views that see it already show, at its pixel, a "
                                         "root's hair (the nearest drawn there) along that "
                                         "view's orientation map to seed_explained_angle: the "
                                         "roots' hairs explain what those views see there, "
                                         "and what is left is more often the hull's empty "
                                         "part than hair. Adopted with seed_agree 5 (third "
                                         "stop of 2026-12-25): the paper preset 0.821 -> "
                                         "0.852, fibermesh on the dev rig 0.469 -> 0.751, long "
                                         "0.891 -> 0.905, bangs 0.804 -> 0.821; fibermesh on "
                                         "the quick rig 0.709 -> 0.662 (0: off; docs/"
                                         "DECISIONS.md, 'Seeds where the roots' hairs explain "
                                         "the views')", lo=0.0, hi=1.0)
    seed_explained_angle: float = _p(20.0, "deg", "how near a drawn root's hair runs to a "
                                                  "view's map to explain it (seed_explained). "
                                                  "At 20 the roots' hairs explain 93% of the "
                                                  "pixels the paper preset's views label "
                                                  "hair, 19-81% on the quick rig's captures",
                                     gt=0.0, hi=90.0)
    seed_depth: float = _p(9e-3, "m", "a seed lies 0.5 mm to this deep inside the hull in every "
                                      "frame (the seen hair lies 4-28 mm in on one-sided rigs; "
                                      "3 mm until the seventh stop of 2026-12-21: docs/"
                                      "DECISIONS.md, 'Seeds on seen hair')", gt=0.5e-3)
    seed_pick: str = _p("best", "-", "which candidate a cube of seed_spacing keeps: 'best' "
                                     "(default) the one whose views agree best of those that "
                                     "pass the line test; 'first' (until the seventh stop of "
                                     "2026-12-21) its first in voxel order, if that one passes",
                         choices=("first", "best"))
    seed_cell_share: float = _p(0.0, "1", "seed_pick = 'best' only: a cube keeps a seed only "
                                          "where at least this share of its candidates pass the "
                                          "line test (0: one is enough)", lo=0.0, hi=1.0)
    seed_hair_share: float = _p(1.0, "1", "a seed is hair where at least this share of the "
                                          "views that see it label it hair, in frame 0 and "
                                          "every other frame (0.5 until the seventh stop of "
                                          "2026-12-21; 1 keeps sparse hair's strands over skin "
                                          "from seeding: 4% of its best seeds pass, 72-84% "
                                          "elsewhere)", gt=0.0, hi=1.0)
    seed_hair_reach: float = _p(0.0, "m", "the seed's hair-label test reads each view's hair "
                                           "grown by this (as growth.hair_stop_reach does a "
                                           "tip's; 0, the default: the labels as keyed; "
                                           "2 mm until the seventh stop of 2026-12-21)", lo=0.0)
    seed_pixel: float = _p(0.0, "m", "a view counts for a seed (the two that see it, the "
                                     "label and line tests) only where one of its pixels "
                                     "spans at most this at the seed (0, the default: every "
                                     "view counts). 1.5 mm until the fifth session of "
                                     "2026-12-25, a stand-in that kept the small preset's "
                                     "seeds (2.0-2.1 mm a pixel; they cost F1 0.056 then) "
                                     "out and with them ratboy's (1.9-2.5 mm); since the "
                                     "roots' hairs' veto (growth.seed_explained) the small "
                                     "preset keeps 19 seeded hairs at 0 and moves 0.757 -> "
                                     "0.756, and ratboy on the dev rig gains 0.083 -> 0.151 "
                                     "(docs/DECISIONS.md, 'Seeds from coarse views')",
                           lo=0.0)
    seed_scalp: float = _p(5e-3, "m", "a seed lies at least this far from the scalp (a root's "
                                      "hair starts there)", lo=0.0)
    seed_min_length: float = _p(10e-3, "m", "a seeded hair shorter than this is dropped", lo=0.0)
    max_length: float = _p(0.6, "m", "length limit of one hair", gt=0.0, hi=5.0)
    max_iterations: int = _p(20, "count", "Levenberg-Marquardt iterations per segment", lo=1, hi=1000)
    tolerance: float = _p(1e-6, "1", "relative energy decrease that ends the iterations", lo=0.0)
    damping: float = _p(1e-3, "1", "initial Levenberg-Marquardt damping", gt=0.0)
    batch_size: int = _p(0, "hairs", "hairs per launch; 0 chooses from device memory", lo=0)


@dataclass
class NoiseConfig:
    """Grown hairs' clean-up: the tips the stop rules ran past, then noisy-hair removal (Eq. 10)."""

    remove: bool = _p(False, "flag", "remove the hairs whose E_N is over the threshold (the "
                                     "paper's noisy-hair removal). Off by default: on 13 "
                                     "captures filmed for 4 frames median + 3 MAD lost F1 on "
                                     "11 (up to 0.24), taking the hairs on the layer the "
                                     "cameras see (docs/DECISIONS.md, 'Noise removal off by "
                                     "default'). E_N stays per hair in the result, and "
                                     "`hairocl export --max-noise` applies a threshold "
                                     "afterwards; a threshold >= 0 removes whatever this says")
    threshold: float = _p(-1.0, "1/m", "E_N threshold; negative means median + mad_k x MAD")
    mad_k: float = _p(3.0, "1", "multiplier of the median absolute deviation", lo=0.0)
    min_length: float = _p(10e-3, "m", "median and MAD are taken over hairs at least this long: "
                                       "E_N grows with length, and a crowd of stubs (roots in "
                                       "unseen places) drove the threshold to zero", lo=0.0)
    tip_trim: float = _p(0.0, "m", "a hair that a stop rule ended (any reason but "
                                   "growth.max_length) loses this much of its tip: the rules "
                                   "fire only after the tip has left the hair (reached the "
                                   "hull's surface, or run unobserved); 0 keeps every point "
                                   "(the paper) (docs/DECISIONS.md)", lo=0.0)
    label_stub: float = _p(10e-3, "m", "a hair the hair-label test (growth.hair_stop) ended "
                                       "before it was this long (a stub's length) is dropped: "
                                       "its root sits on what one camera took for hair and the "
                                       "others do not (docs/DECISIONS.md, \"Stubs the hair-"
                                       "label test ended\"); 0 keeps them (the paper)", lo=0.0)
    unobserved_stub: float = _p(10e-3, "m", "a hair the unobserved stop ended shorter than "
                                            "this (after growth.unobserved_cut) is dropped: "
                                            "the cameras lost it within a stub's length of "
                                            "its root (docs/DECISIONS.md, \"Hair the cameras "
                                            "lose inside the layer\"); 0 keeps them", lo=0.0)


@dataclass
class RunConfig:
    """The result folder: stage cache, checkpoints, outputs, previews (no stage's hash holds these)."""

    keep_stages: bool = _p(True, "flag", "keep each stage's output in OUT/stages/ (hash-stamped) so "
                                         "that a second run skips it; off saves disk at paper scale")
    checkpoint_seconds: float = _p(60.0, "s", "growth saves its state this often, so a killed run "
                                              "resumes mid-growth; 0 every segment, < 0 never")
    formats: str = _p("data,usd,hair,ply", "list", "outputs written: data (strands.npz), usd "
                                                   "(strands.usdc), hair (hair/*.hair), ply", check=_formats)
    previews: bool = _p(True, "flag", "draw OUT/previews/ (overlays, a new view, an animation)")
    preview_frames: str = _p("", "frames", "frames drawn, e.g. '0,15,29'; empty: first, middle, last", check=_index_list("frame"))
    preview_cameras: str = _p("", "cameras", "views drawn over, e.g. '0,3'; empty: every camera", check=_index_list("camera"))
    animation: str = _p("mp4", "format", "the animated preview: mp4, gif or none", choices=("mp4", "gif", "none"))


SECTIONS = {"segment": SegmentConfig, "orientation": OrientationConfig, "volume": VolumeConfig,
            "roots": RootsConfig, "growth": GrowthConfig, "noise": NoiseConfig, "run": RunConfig}


class ConfigError(ValueError):
    """A configuration file or override that cannot be used."""


@dataclass
class Config:
    """All stages' parameters."""

    segment: SegmentConfig = field(default_factory=SegmentConfig)
    orientation: OrientationConfig = field(default_factory=OrientationConfig)
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    roots: RootsConfig = field(default_factory=RootsConfig)
    growth: GrowthConfig = field(default_factory=GrowthConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    run: RunConfig = field(default_factory=RunConfig)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "Config":
        cfg = cls()
        for sec, values in data.items():
            if sec not in SECTIONS:
                raise ConfigError(f"{source}: unknown section [{sec}] "
                                  f"(known: {', '.join(SECTIONS)})")
            if not isinstance(values, dict):
                raise ConfigError(f"{source}: [{sec}] must be a table")
            for key, value in values.items():
                cfg.set(f"{sec}.{key}", value, source)
        return cfg

    @classmethod
    def load(cls, path: str | Path | None) -> "Config":
        """Defaults, or a TOML file's values over them."""
        if path is None:
            return cls()
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{p}: file is missing") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML ({exc})") from None
        return cls.from_dict(data, str(p))

    def set(self, dotted: str, value: Any, source: str = "override") -> None:
        """Set ``section.key`` to a value, converted to the field's type."""
        sec, _, key = dotted.partition(".")
        if sec not in SECTIONS or not key:
            raise ConfigError(f"{source}: '{dotted}' is not section.key "
                              f"(sections: {', '.join(SECTIONS)})")
        obj = getattr(self, sec)
        fields = {f.name: f for f in dataclasses.fields(obj)}
        if key not in fields:
            raise ConfigError(f"{source}: [{sec}] has no parameter '{key}' "
                              f"(has: {', '.join(fields)})")
        current = getattr(obj, key)
        try:
            if isinstance(value, str) and not isinstance(current, str):
                value = tomllib.loads(f"v = {value}")["v"]
            if isinstance(current, bool):
                if not isinstance(value, bool):
                    raise ValueError("not true or false")
            elif isinstance(current, int):
                if float(value) != int(value):
                    raise ValueError("not an integer")
                value = int(value)
            elif isinstance(current, float):
                value = float(value)
            elif isinstance(current, list):
                value = [float(v) for v in value]
            elif isinstance(current, str):
                value = str(value)
                if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
                    value = tomllib.loads(f"v = {value}")["v"]   # a TOML string, quotes and all
        except (ValueError, TypeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{source}: {dotted} = {value!r}: expected "
                              f"{type(current).__name__} ({exc})") from None
        try:
            check_value(dotted, value, fields[key].metadata)
        except ValueError as exc:
            raise ConfigError(f"{source}: {exc}") from None
        setattr(obj, key, value)
        self._check_pairs(source)

    def validate(self, source: str = "config") -> "Config":
        """Check every parameter against its declaration (for configs built in Python, which
        ``set`` did not see); raises ConfigError naming the first fault. Returns self."""
        for sec in SECTIONS:
            obj = getattr(self, sec)
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                kind = type(f.default) if f.default is not dataclasses.MISSING else list
                if kind in (int, float) and (isinstance(v, bool) or
                                             not isinstance(v, (int, float))):
                    raise ConfigError(f"{source}: {sec}.{f.name} = {v!r}: expected a number")
                try:
                    check_value(f"{sec}.{f.name}", v, f.metadata)
                except (ValueError, TypeError) as exc:
                    raise ConfigError(f"{source}: {exc}") from None
        self._check_pairs(source)
        return self

    def _check_pairs(self, source: str) -> None:
        """The checks that span two parameters: ramps and ranges whose ends must be ordered."""
        g, sg = self.growth, self.segment
        for lo, hi in (("a1", "a2"), ("b1", "b2")):
            if getattr(g, hi) <= getattr(g, lo):
                raise ConfigError(f"{source}: growth.{hi} = {getattr(g, hi)!r} must be above "
                                  f"growth.{lo} = {getattr(g, lo)!r} (the ramp runs from "
                                  f"{hi} down to {lo})")
        if sg.skin_max_saturation < sg.skin_min_saturation:
            raise ConfigError(f"{source}: segment.skin_max_saturation = "
                              f"{sg.skin_max_saturation!r} is below segment.skin_min_saturation "
                              f"= {sg.skin_min_saturation!r}")

    def with_overrides(self, overrides: list[str] | dict | None) -> "Config":
        """A copy with ``section.key=value`` overrides applied."""
        cfg = Config.from_dict(self.to_dict())
        items = overrides.items() if isinstance(overrides, dict) else \
            (o.split("=", 1) if "=" in o else (o, None) for o in (overrides or []))
        for k, v in items:
            if v is None:
                raise ConfigError(f"override '{k}' is not section.key=value")
            cfg.set(k.strip(), v.strip() if isinstance(v, str) else v)
        return cfg

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """The resolved configuration as TOML, each value with its unit and note."""
        lines = []
        for sec in SECTIONS:
            obj = getattr(self, sec)
            lines.append(f"[{sec}]")
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                lines.append(f"{f.name} = {_toml_value(v)}  # [{f.metadata['unit']}] "
                             f"{f.metadata['doc']}")
            lines.append("")
        return "\n".join(lines)

    def save(self, path: str | Path) -> None:
        from .io import atomic_write_text
        atomic_write_text(path, self.to_toml())


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")
