"""A reader of Cem Yuksel's HAIR format, written from the format's description
(www.cemyuksel.com/research/hairmodels), independent of hairocl.export's writer.

Header, 128 bytes, little endian: "HAIR"; uint32 strand count; uint32 total points;
uint32 flags (bit 0 segments array, 1 points, 2 thickness, 3 transparency, 4 colour);
uint32 default segments; float default thickness; float default transparency;
float[3] default colour; char[88] file information. Then, in this order and each only
if its bit is set: uint16 segments per strand; float[3] points; float thickness per
point; float transparency per point; float[3] colour per point.
"""

from __future__ import annotations

import numpy as np


def read_hair(path) -> dict:
    raw = open(path, "rb").read()
    if raw[:4] != b"HAIR":
        raise ValueError("not a HAIR file")
    hdr = np.frombuffer(raw[4:20], "<u4")
    strands, points, flags, default_segments = (int(v) for v in hdr)
    thickness, transparency = np.frombuffer(raw[20:28], "<f4")
    colour = np.frombuffer(raw[28:40], "<f4")
    info = raw[40:128].split(b"\0", 1)[0].decode()
    off = 128
    out = {"strands": strands, "points_total": points, "flags": flags, "info": info,
           "default_thickness": float(thickness), "default_transparency": float(transparency),
           "default_colour": colour.copy()}
    if flags & 1:
        seg = np.frombuffer(raw, "<u2", strands, off)
        off += 2 * strands
    else:
        seg = np.full(strands, default_segments, np.uint16)
    out["segments"] = seg.astype(np.int64)
    if flags & 2:
        out["points"] = np.frombuffer(raw, "<f4", 3 * points, off).reshape(points, 3)
        off += 12 * points
    for bit, name, width in ((4, "thickness", 1), (8, "transparency", 1), (16, "colour", 3)):
        if flags & bit:
            out[name] = np.frombuffer(raw, "<f4", width * points, off).reshape(points, -1)
            off += 4 * width * points
    if off != len(raw):
        raise ValueError(f"{len(raw) - off} bytes after the last array")
    if int((out["segments"] + 1).sum()) != points:
        raise ValueError("segment counts do not add up to the point count")
    return out


def read_ply_colours(path) -> np.ndarray | None:
    """The vertices' red, green, blue [N, 3] uint8 of a PLY read_ply_polylines reads."""
    return read_ply_polylines(path, colours=True)[2]


def read_ply_polylines(path, colours: bool = False):
    """Vertices [N, 3] and edges [M, 2] of a binary little-endian PLY (x y z [rgb]; edges);
    with colours, also the vertices' rgb [N, 3] (None without)."""
    raw = open(path, "rb").read()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    lines = raw[:end].decode().splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    elements, cur = [], None
    for ln in lines[2:]:
        w = ln.split()
        if w[0] == "element":
            cur = [w[1], int(w[2]), []]
            elements.append(cur)
        elif w[0] == "property":
            cur[2].append((w[2], {"float": "<f4", "uchar": "u1", "int": "<i4"}[w[1]]))
    off, arrays = end, {}
    for name, n, props in elements:
        dt = np.dtype(props)
        arrays[name] = np.frombuffer(raw, dt, n, off)
        off += dt.itemsize * n
    assert off == len(raw)
    v = arrays["vertex"]
    e = arrays["edge"]
    out = (np.stack([v["x"], v["y"], v["z"]], axis=1),
           np.stack([e["vertex1"], e["vertex2"]], axis=1))
    if not colours:
        return out
    rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1) if "red" in v.dtype.names else None
    return out + (rgb,)
