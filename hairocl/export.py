"""Strands in formats other tools open: USD (usdview, Houdini, Blender), HAIR, PLY.

Every writer goes to a temporary name and renames, so a reader never sees half a file.
Positions are metres in the capture's world frame; the USD stage says which axis is up
and that one unit is one metre, and HAIR / PLY keep metres (their formats have no units
field; the HAIR file's info string says so).
"""

from __future__ import annotations

import colorsys
import os
import struct
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .io import FILE_MODE, TEMP_MARK, atomic_write_bytes

HAIR_INFO = b"hairocl strands; units: metres"
DEFAULT_WIDTH = 80e-6   # a human hair's diameter, metres: USD widths and HAIR thickness


def hair_colours(root_index: np.ndarray) -> np.ndarray:
    """One RGB colour in [0, 1] per hair, fixed by its root index (same in every frame and file)."""
    idx = np.asarray(root_index, np.int64)
    hue = ((idx * 0.6180339887498949) % 1.0)          # golden-ratio hues: neighbours differ
    val = 0.75 + 0.25 * ((idx * 7919) % 3) / 2.0
    return np.array([colorsys.hsv_to_rgb(h, 0.8, v) for h, v in zip(hue, val)], np.float32
                    ).reshape(-1, 3)


def _hair_points(positions: np.ndarray, point_count: np.ndarray, frame: int) -> np.ndarray:
    """Every hair's points of one frame, concatenated in hair order [sum(count), 3]."""
    P = positions.shape[2]
    valid = np.arange(P)[None, :] < point_count[:, None]
    return positions[:, frame][valid].astype(np.float32)


# ----------------------------------------------------------------------------- HAIR

def hair_bytes(points: np.ndarray, point_count: np.ndarray, colours: np.ndarray | None = None,
               thickness: float = DEFAULT_WIDTH) -> bytes:
    """One frame in Cem Yuksel's HAIR format: 128-byte header, segments, points, colours."""
    counts = np.asarray(point_count, np.int64)
    if len(counts) and (counts.min() < 1 or counts.max() > 65536):
        raise ValueError("HAIR stores 1..65536 points per strand")
    n_pts = int(counts.sum())
    flags = 0b00011 | (0b10000 if colours is not None else 0)   # segments, points, [colour]
    info = HAIR_INFO[:87].ljust(88, b"\0")
    head = struct.pack("<4sIII I f f 3f", b"HAIR", len(counts), n_pts, flags,
                       0, float(thickness), 0.0, 0.5, 0.5, 0.5) + info
    assert len(head) == 128
    parts = [head, (counts - 1).astype("<u2").tobytes(), np.asarray(points, "<f4").tobytes()]
    if colours is not None:
        per_point = np.repeat(np.asarray(colours, "<f4"), counts, axis=0)
        parts.append(per_point.tobytes())
    return b"".join(parts)


def display_colours(root_index: np.ndarray, colours: np.ndarray | None) -> np.ndarray:
    """The colour every file gives each hair: as the cameras saw it when known, else the
    identity colour of its root (the previews')."""
    return hair_colours(root_index) if colours is None else np.asarray(colours, np.float32)


def write_hair(folder: str | Path, positions: np.ndarray, point_count: np.ndarray,
               root_index: np.ndarray, frames: Sequence[int], frame_numbers: Sequence[int],
               thickness: float = DEFAULT_WIDTH, colours: np.ndarray | None = None
               ) -> list[Path]:
    """hair/<frame:06d>.hair for each chosen frame (file named by the capture's frame number)."""
    folder = Path(folder)
    col = display_colours(root_index, colours)
    out = []
    for k in frames:
        data = hair_bytes(_hair_points(positions, point_count, k), point_count, col, thickness)
        out.append(atomic_write_bytes(folder / f"{int(frame_numbers[k]):06d}.hair", data))
    return out


# ----------------------------------------------------------------------------- PLY

def ply_bytes(points: np.ndarray, point_count: np.ndarray, colours: np.ndarray | None = None
              ) -> bytes:
    """Binary little-endian PLY of polylines: vertices (with colour) and the edges joining them."""
    counts = np.asarray(point_count, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    seg = np.concatenate([s + np.arange(c - 1) for s, c in zip(start, counts)]) \
        if len(counts) else np.zeros(0, np.int64)
    edges = np.stack([seg, seg + 1], axis=1).astype("<i4")
    n = len(points)
    head = ["ply", "format binary_little_endian 1.0", "comment hairocl strands, metres",
            f"element vertex {n}", "property float x", "property float y", "property float z"]
    if colours is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head += [f"element edge {len(edges)}", "property int vertex1", "property int vertex2",
             "end_header"]
    vert = np.zeros(n, [("p", "<f4", 3)] + ([("c", "u1", 3)] if colours is not None else []))
    vert["p"] = points
    if colours is not None:
        vert["c"] = np.repeat(np.round(np.asarray(colours) * 255).astype(np.uint8), counts, axis=0)
    return ("\n".join(head) + "\n").encode() + vert.tobytes() + edges.tobytes()


def write_ply(path: str | Path, positions: np.ndarray, point_count: np.ndarray,
              root_index: np.ndarray, frame: int = 0, colours: np.ndarray | None = None
              ) -> Path:
    """strands.ply: one frame's hairs as polylines, coloured per hair (the USD's
    displayColor x 255)."""
    data = ply_bytes(_hair_points(positions, point_count, frame), point_count,
                     display_colours(root_index, colours))
    return atomic_write_bytes(path, data)


# ----------------------------------------------------------------------------- USD

def _up_rotation(up: np.ndarray) -> tuple[str, np.ndarray | None]:
    """The stage's up axis for a capture's up vector, and the rotation onto it (None if none)."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    axis = "Y" if abs(up[1]) > max(abs(up[0]), abs(up[2])) else "Z"
    target = np.array([0.0, 1.0, 0.0]) if axis == "Y" else np.array([0.0, 0.0, 1.0])
    if np.allclose(up, target, atol=1e-9):
        return axis, None
    v, c = np.cross(up, target), float(up @ target)
    if np.linalg.norm(v) < 1e-12:                       # opposite: turn half about x
        return axis, np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return axis, np.eye(3) + vx + vx @ vx / (1 + c)


def write_usd(path: str | Path, positions: np.ndarray, point_count: np.ndarray,
              root_index: np.ndarray, noise: np.ndarray, frames: Sequence[int],
              frame_numbers: Sequence[int], fps: float = 30.0, up: Iterable[float] = (0, 0, 1),
              width: float = DEFAULT_WIDTH, scalp=None, colours: np.ndarray | None = None
              ) -> Path:
    """strands.usdc: /Hair (default prim, Xform) / Strands, one linear BasisCurves.

    curveVertexCounts and widths (diameters) are fixed; points are time-sampled at each
    frame's number, with the stage's start and end time codes and frames per second.
    Per-hair primvars: displayColor (``colours``, linear RGB as the cameras saw each hair;
    without them the identity colour), hairocl:identityColor (the previews' colour of each
    root), hairocl:rootIndex, hairocl:noise.
    With a scalp mesh (the capture's), /Hair/Scalp holds it, so that a DCC's hair tools
    have a surface to attach the curves to.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}", suffix=".usdc",
                                dir=path.parent)
    os.close(fd)
    os.unlink(tmp)                                       # USD creates the layer itself
    try:
        stage = Usd.Stage.CreateNew(tmp)
        axis, rot = _up_rotation(np.asarray(list(up), float))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if axis == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        times = [float(frame_numbers[k]) for k in frames]
        stage.SetStartTimeCode(min(times) if times else 0.0)
        stage.SetEndTimeCode(max(times) if times else 0.0)
        root = UsdGeom.Xform.Define(stage, "/Hair")
        stage.SetDefaultPrim(root.GetPrim())
        if rot is not None:
            m = np.eye(4)
            m[:3, :3] = rot.T                            # USD matrices act on row vectors
            root.AddTransformOp().Set(Gf.Matrix4d(m.tolist()))
        curves = UsdGeom.BasisCurves.Define(stage, "/Hair/Strands")
        curves.CreateTypeAttr(UsdGeom.Tokens.linear)
        curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(point_count, np.int32)))
        total = int(np.sum(point_count))
        curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(total, width, np.float32)))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        pts = curves.CreatePointsAttr()
        vel = curves.CreateVelocitiesAttr()
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        F = positions.shape[1]
        for k, t in zip(frames, times):
            p = _hair_points(positions, point_count, k)
            pts.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(p)), Usd.TimeCode(t))
            # velocities (units per second, as USD wants) by central differences of the
            # frames on either side, one-sided at the ends: motion blur between samples
            a, b = max(k - 1, 0), min(k + 1, F - 1)
            if b > a:
                dt = (float(frame_numbers[b]) - float(frame_numbers[a])) / float(fps)
                v = (_hair_points(positions, point_count, b)
                     - _hair_points(positions, point_count, a)) / dt
                vel.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v, np.float32)),
                        Usd.TimeCode(t))
            if len(p):
                lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
        if np.all(np.isfinite(lo)):
            curves.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
        api = UsdGeom.PrimvarsAPI(curves)
        col = api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                UsdGeom.Tokens.uniform)
        col.Set(Vt.Vec3fArray.FromNumpy(display_colours(root_index, colours)))
        api.CreatePrimvar("hairocl:identityColor", Sdf.ValueTypeNames.Color3fArray,
                          UsdGeom.Tokens.uniform).Set(
                              Vt.Vec3fArray.FromNumpy(hair_colours(root_index)))
        api.CreatePrimvar("hairocl:rootIndex", Sdf.ValueTypeNames.IntArray,
                          UsdGeom.Tokens.uniform).Set(Vt.IntArray.FromNumpy(np.asarray(root_index, np.int32)))
        api.CreatePrimvar("hairocl:noise", Sdf.ValueTypeNames.FloatArray,
                          UsdGeom.Tokens.uniform).Set(Vt.FloatArray.FromNumpy(np.asarray(noise, np.float32)))
        if scalp is not None:
            mesh = UsdGeom.Mesh.Define(stage, "/Hair/Scalp")
            f = np.asarray(scalp.faces, np.int32)
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(
                np.ascontiguousarray(scalp.vertices, np.float32)))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.ravel()))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        stage.GetRootLayer().Save()
        del stage
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def parse_frames(spec: str | None, n_frames: int, what: str = "frames") -> list[int]:
    """'0-29', '0,5,10' or '3' as frame indices (inclusive ranges); None is every frame.
    ``what`` names the indices in messages ("cameras" for a camera list)."""
    if spec is None or str(spec).strip() in ("", "all"):
        return list(range(n_frames))
    out: list[int] = []
    for part in str(spec).split(","):
        part = part.strip()
        try:
            a, b = (int(v) for v in part.split("-", 1)) if "-" in part else (int(part),) * 2
        except ValueError:
            raise ValueError(f"{what} '{spec}': expected e.g. 0-29 or 0,5,10") from None
        if b < a:
            raise ValueError(f"{what} '{spec}': the range {part} is reversed (write {b}-{a})")
        out.extend(range(a, b + 1))
    bad = [f for f in out if not 0 <= f < n_frames]
    if bad or not out:
        has = "the strands have frames" if what == "frames" else f"there are {what}"
        raise ValueError(f"{what} '{spec}': {has} 0..{n_frames - 1}")
    return sorted(set(out))
