"""Grooms and heads made elsewhere, read into one form: polylines in the file's own units.

Readers: TressFX 2 text ``.tfx`` (space- or comma-separated), TressFX 4 binary ``.tfx``
(float4 per vertex, w = inverse mass), TressFX text meshes (``.tfxmesh``), Cem Yuksel's
``.hair``, USD BasisCurves (``.usd``/``.usda``/``.usdc``/``.usdz``, a result folder's
``strands.usdc`` included), OBJ polylines (``l`` lines) and PLY polylines (vertex and
edge elements, as hairocl's ``strands.ply``). A file that cannot be read is refused with
its name and the fault (:class:`GroomError`); nothing is guessed from a damaged file.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PathError


class GroomError(PathError):
    """A groom or head file that hairocl cannot read, with its name and the fault."""


@dataclass
class Curves:
    """Polylines: points [N, 3] (file units) and points per strand [S] (sum = N)."""

    points: np.ndarray
    counts: np.ndarray

    def strands(self) -> list[np.ndarray]:
        """Each strand's points, root first (as stored)."""
        return np.split(self.points, np.cumsum(self.counts)[:-1]) if len(self.counts) else []

    def __len__(self) -> int:
        return len(self.counts)


GROOM_SUFFIXES = (".tfx", ".hair", ".usd", ".usda", ".usdc", ".usdz", ".obj", ".ply")


def _curves(path: Path, strands: list[np.ndarray]) -> Curves:
    if not strands:
        raise GroomError(path, "holds no strands")
    counts = np.array([len(s) for s in strands], np.int64)
    pts = np.concatenate(strands).astype(np.float64) if len(strands) else np.zeros((0, 3))
    if not np.all(np.isfinite(pts)):
        raise GroomError(path, "has non-finite coordinates")
    return Curves(pts, counts)


# ----------------------------------------------------------------------------- TressFX

_TFX4_HEADER = struct.Struct("<fIIIIIII")   # version, strands, verts/strand, 5 offsets


def _read_tfx_text(path: Path, text: str) -> Curves:
    """TressFX 1.x/2.x text: header lines, then 'strand i numVerts k ...' and k points."""
    lines = text.splitlines()
    header: dict[str, list[str]] = {}
    strands: list[np.ndarray] = []
    i = 0
    n_lines = len(lines)
    while i < n_lines:
        words = lines[i].replace(",", " ").split()
        i += 1
        if not words:
            continue
        if words[0] != "strand":
            header[words[0]] = words[1:]
            continue
        try:
            k = int(words[words.index("numVerts") + 1])
        except (ValueError, IndexError):
            raise GroomError(path, f"line {i}: 'strand' without a vertex count") from None
        if i + k > n_lines:
            raise GroomError(path, f"strand {len(strands)} (line {i}) is truncated: "
                                   f"{k} points announced, {n_lines - i} lines left")
        try:
            pts = np.array([[float(v) for v in lines[i + q].replace(",", " ").split()[:3]]
                            for q in range(k)])
        except ValueError:
            raise GroomError(path, f"strand {len(strands)}: a point line near line {i + 1} "
                                   "is not three numbers") from None
        if pts.shape != (k, 3):
            raise GroomError(path, f"strand {len(strands)}: a point line near line {i + 1} "
                                   "has fewer than three numbers")
        strands.append(pts)
        i += k
    if "numStrands" in header and header["numStrands"] and \
            int(header["numStrands"][0]) != len(strands):
        raise GroomError(path, f"numStrands says {header['numStrands'][0]}, the file holds "
                               f"{len(strands)} strands (truncated?)")
    c = _curves(path, strands)
    scale = float(header.get("scale", ["1"])[0])
    rot = [float(v) for v in header.get("rotation", ["0", "0", "0"])[:3]]
    trans = np.array([float(v) for v in header.get("translation", ["0", "0", "0"])[:3]])
    if any(rot):  # Euler angles in degrees about x, then y, then z (TressFX's exporter)
        import cv2
        R = np.eye(3)
        for axis, a in enumerate(rot):
            v = np.zeros(3)
            v[axis] = np.radians(a)
            R = cv2.Rodrigues(v)[0] @ R
        c.points = c.points @ R.T
    c.points = c.points * scale + trans
    return c


def _read_tfx_binary(path: Path, raw: bytes) -> Curves:
    """TressFX 4.x binary: header {f32 version, u32 strands, u32 verts per strand,
    u32 offset of the float4 positions, ...}, w = inverse mass (ignored)."""
    if len(raw) < _TFX4_HEADER.size:
        raise GroomError(path, f"{len(raw)} bytes: too short for a TressFX 4 header")
    version, n, v, off = _TFX4_HEADER.unpack_from(raw)[:4]
    if not (3.0 <= version < 10.0) or n == 0 or v == 0 or off < _TFX4_HEADER.size:
        raise GroomError(path, f"not a TressFX binary file (version {version:g}, {n} strands, "
                               f"{v} vertices per strand, positions at byte {off})")
    need = off + n * v * 16
    if len(raw) < need:
        raise GroomError(path, f"truncated: {n} strands x {v} vertices need {need} bytes, "
                               f"the file has {len(raw)}")
    xyzw = np.frombuffer(raw, "<f4", n * v * 4, off).reshape(n, v, 4)
    return _curves(path, list(xyzw[..., :3].astype(np.float64)))


def read_tfx(path: str | Path) -> Curves:
    """A TressFX ``.tfx``, text (1.x/2.x) or binary (4.x), told apart by its first bytes."""
    path = Path(path)
    raw = path.read_bytes()
    head = raw[:64]
    if head.lstrip().startswith(b"version") or re.match(rb"\s*[A-Za-z]", head):
        try:
            return _read_tfx_text(path, raw.decode("ascii"))
        except UnicodeDecodeError:
            raise GroomError(path, "starts like TressFX text but holds non-text bytes") from None
    return _read_tfx_binary(path, raw)


def read_tfxmesh(path: str | Path):
    """A TressFX text mesh (``numOfVertices``, then ``numOfTriangles``) as a trimesh."""
    import trimesh
    path = Path(path)
    lines = [ln for ln in path.read_text(errors="replace").splitlines()
             if ln.strip() and not ln.lstrip().startswith("#")]
    idx = {ln.split()[0]: i for i, ln in enumerate(lines)
           if ln.split()[0] in ("numOfVertices", "numOfTriangles")}
    if set(idx) != {"numOfVertices", "numOfTriangles"}:
        raise GroomError(path, "no numOfVertices / numOfTriangles section: not a TressFX mesh")

    def block(key: str, cols: slice, kind) -> np.ndarray:
        i = idx[key]
        n = int(lines[i].split()[1])
        rows = lines[i + 1:i + 1 + n]
        if len(rows) < n:
            raise GroomError(path, f"{key} says {n}, only {len(rows)} lines follow (truncated)")
        try:
            return np.array([[kind(v) for v in r.split()[cols]] for r in rows])
        except ValueError:
            raise GroomError(path, f"a {key} row is not numbers") from None
    v = block("numOfVertices", slice(1, 4), float)
    f = block("numOfTriangles", slice(1, 4), int)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise GroomError(path, "a triangle names a vertex that does not exist")
    return trimesh.Trimesh(v, f, process=False)


# ----------------------------------------------------------------------------- HAIR

def read_hair_file(path: str | Path) -> Curves:
    """Cem Yuksel's HAIR format (128-byte header, then the arrays its flags announce)."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 128 or raw[:4] != b"HAIR":
        raise GroomError(path, "not a HAIR file (no 'HAIR' signature in a 128-byte header)")
    n, total, flags, default_seg = struct.unpack_from("<IIII", raw, 4)
    if not flags & 2:
        raise GroomError(path, "has no points array (flag bit 1 unset)")
    off = 128
    if flags & 1:
        if len(raw) < off + 2 * n:
            raise GroomError(path, "truncated in the segments array")
        seg = np.frombuffer(raw, "<u2", n, off).astype(np.int64)
        off += 2 * n
    else:
        seg = np.full(n, default_seg, np.int64)
    counts = seg + 1
    if int(counts.sum()) != total:
        raise GroomError(path, f"segments add up to {int(counts.sum())} points, the header "
                               f"says {total}")
    if len(raw) < off + 12 * total:
        raise GroomError(path, f"truncated: {total} points need {off + 12 * total} bytes, "
                               f"the file has {len(raw)}")
    pts = np.frombuffer(raw, "<f4", 3 * total, off).reshape(total, 3).astype(np.float64)
    return _curves(path, np.split(pts, np.cumsum(counts)[:-1]) if n else [])


# ----------------------------------------------------------------------------- USD

def read_usd_curves(path: str | Path, time: float | None = None) -> Curves:
    """Every BasisCurves prim of a USD stage in world space, at ``time`` (default: the
    stage's start time code, or the default value)."""
    from pxr import Usd, UsdGeom
    path = Path(path)
    stage = Usd.Stage.Open(str(path)) if path.is_file() else None
    if stage is None:
        raise GroomError(path, "USD cannot open this file")
    t = Usd.TimeCode(time) if time is not None else (
        Usd.TimeCode(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange()
        else Usd.TimeCode.Default())
    cache = UsdGeom.XformCache(t)
    strands: list[np.ndarray] = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        pts = c.GetPointsAttr().Get(t)
        cnt = c.GetCurveVertexCountsAttr().Get(t)
        if pts is None or cnt is None:
            continue
        pts = np.asarray(pts, np.float64)
        cnt = np.asarray(cnt, np.int64)
        if int(cnt.sum()) != len(pts):
            raise GroomError(path, f"{prim.GetPath()}: curveVertexCounts add up to "
                                   f"{int(cnt.sum())}, points has {len(pts)}")
        m = np.asarray(cache.GetLocalToWorldTransform(prim), np.float64)   # row vectors
        pts = pts @ m[:3, :3] + m[3, :3]
        strands += np.split(pts, np.cumsum(cnt)[:-1]) if len(cnt) else []
    if not strands:
        raise GroomError(path, "holds no BasisCurves prim with points")
    return _curves(path, strands)


# ----------------------------------------------------------------------------- OBJ, PLY

def _chains(path: Path, v: np.ndarray, edges: np.ndarray) -> list[np.ndarray]:
    """Polylines from an edge list: chains of vertices of degree <= 2, in edge order."""
    if len(edges) == 0:
        raise GroomError(path, "has vertices but no polylines (no edges or 'l' lines)")
    if edges.min() < 0 or edges.max() >= len(v):
        raise GroomError(path, "an edge names a vertex that does not exist")
    nxt = np.full(len(v), -1, np.int64)
    has_prev = np.zeros(len(v), bool)
    for a, b in edges:
        if nxt[a] >= 0 or has_prev[b]:
            raise GroomError(path, f"vertex {a if nxt[a] >= 0 else b} joins more than two "
                                   "edges: not a set of polylines")
        nxt[a] = b
        has_prev[b] = True
    out = []
    for s in np.nonzero((nxt >= 0) & ~has_prev)[0]:
        chain = [s]
        while nxt[chain[-1]] >= 0 and len(chain) <= len(v):
            chain.append(nxt[chain[-1]])
        out.append(v[chain])
    return out


def read_obj_curves(path: str | Path) -> Curves:
    """OBJ polylines: ``v x y z`` and ``l i j k ...`` lines (1-based, negatives relative)."""
    path = Path(path)
    verts: list[list[float]] = []
    lines: list[list[int]] = []
    for no, ln in enumerate(path.read_text(errors="replace").splitlines(), 1):
        w = ln.split()
        if not w:
            continue
        try:
            if w[0] == "v":
                verts.append([float(x) for x in w[1:4]])
            elif w[0] == "l":
                lines.append([int(x.split("/")[0]) for x in w[1:]])
        except ValueError:
            raise GroomError(path, f"line {no} is not numbers: {ln[:60]!r}") from None
    v = np.array(verts, np.float64).reshape(-1, 3)
    strands = []
    for ids in lines:
        idx = np.array([i - 1 if i > 0 else len(v) + i for i in ids])
        if idx.size and (idx.min() < 0 or idx.max() >= len(v)):
            raise GroomError(path, "an 'l' line names a vertex that does not exist")
        strands.append(v[idx])
    if not strands:
        raise GroomError(path, "has no 'l' lines (polylines)")
    return _curves(path, strands)


_PLY_TYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2",
              "ushort": "u2", "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4",
              "int32": "i4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def read_ply_curves(path: str | Path) -> Curves:
    """PLY polylines (a vertex element with x, y, z and an edge element with vertex1,
    vertex2), ASCII or binary."""
    path = Path(path)
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise GroomError(path, "not a PLY file (no 'ply' signature or no end_header)")
    body = end + len(b"end_header")
    body += 2 if raw[body:body + 2] == b"\r\n" else 1
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    fmt = "ascii"
    for ln in raw[:end].decode("ascii", "replace").splitlines():
        w = ln.split()
        if not w:
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            if w[1] == "list":
                raise GroomError(path, f"element '{elements[-1][0]}' has a list property: "
                                       "only polylines as vertex + edge elements are read")
            if w[1] not in _PLY_TYPES:
                raise GroomError(path, f"unknown PLY type '{w[1]}'")
            elements[-1][2].append((w[2], _PLY_TYPES[w[1]]))
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}
    data: dict[str, np.ndarray] = {}
    off = body
    text = raw[body:].decode("ascii", "replace").split() if fmt == "ascii" else None
    pos = 0
    for name, n, props in elements:
        if fmt == "ascii":
            k = len(props)
            vals = text[pos:pos + n * k]
            if len(vals) < n * k:
                raise GroomError(path, f"truncated in element '{name}'")
            arr = np.array(vals, np.float64).reshape(n, k)
            data[name] = {p: arr[:, i] for i, (p, _) in enumerate(props)}
            pos += n * k
        else:
            if fmt not in order:
                raise GroomError(path, f"unknown PLY format '{fmt}'")
            dt = np.dtype([(p, order[fmt] + t) for p, t in props])
            if len(raw) < off + n * dt.itemsize:
                raise GroomError(path, f"truncated in element '{name}'")
            data[name] = np.frombuffer(raw, dt, n, off)
            off += n * dt.itemsize
    if "vertex" not in data or "edge" not in data:
        raise GroomError(path, "needs a vertex and an edge element (polylines)")
    vx = data["vertex"]
    v = np.stack([np.asarray(vx[c], np.float64) for c in ("x", "y", "z")], axis=1)
    e = data["edge"]
    edges = np.stack([np.asarray(e["vertex1"]), np.asarray(e["vertex2"])], 1).astype(np.int64)
    return _curves(path, _chains(path, v, edges))


# ----------------------------------------------------------------------------- dispatch

def read_groom(path: str | Path) -> Curves:
    """Polylines of a groom file, by its suffix (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise GroomError(path, "no such file")
    suffix = path.suffix.lower()
    readers = {".tfx": read_tfx, ".hair": read_hair_file, ".obj": read_obj_curves,
               ".ply": read_ply_curves}
    if suffix in readers:
        return readers[suffix](path)
    if suffix in (".usd", ".usda", ".usdc", ".usdz"):
        return read_usd_curves(path)
    raise GroomError(path, f"unknown groom format '{suffix}' (known: {', '.join(GROOM_SUFFIXES)})")


def read_head(path: str | Path):
    """A head mesh: ``.tfxmesh`` (TressFX text) or anything trimesh loads (OBJ, PLY, ...)."""
    import trimesh
    path = Path(path)
    if not path.is_file():
        raise GroomError(path, "no such file")
    if path.suffix.lower() == ".tfxmesh":
        mesh = read_tfxmesh(path)
    else:
        try:
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as e:  # trimesh raises many types for a bad file
            raise GroomError(path, f"cannot be read as a mesh: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise GroomError(path, "holds no triangles")
    return mesh
