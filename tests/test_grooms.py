"""Grooms made elsewhere: readers against hairocl's writers, refusals by name, placement,
and the photographic renderer's coverage."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from hairocl.export import hair_bytes, ply_bytes
from hairocl.synth.readers import GroomError, read_groom, read_head
from hairocl.synth.placed import axis, place_groom, world_rotation


def _strands(seed: int = 0, n: int = 7) -> list[np.ndarray]:
    """Awkward polylines: different lengths (2 to 17 points), curved, in metres."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        k = 2 + (i * 5) % 16
        t = np.linspace(0, 1, k)[:, None]
        out.append(rng.normal(size=3) * 0.05 + t * rng.normal(size=3) * 0.1 + t ** 2 * 0.01)
    return out


def _flat(strands):
    return np.concatenate(strands), np.array([len(s) for s in strands])


def _same(c, strands, atol=1e-6):
    assert len(c) == len(strands)
    for got, want in zip(c.strands(), strands):
        assert np.allclose(got, want, atol=atol)


@pytest.mark.parametrize("suffix, write, seed", [(".hair", hair_bytes, 1), (".ply", ply_bytes, 2)])
def test_hair_and_ply_round_trip(tmp_path, suffix, write, seed):
    s = _strands(seed)
    pts, cnt = _flat(s)
    p = tmp_path / f"g{suffix}"
    p.write_bytes(write(pts.astype(np.float32), cnt, np.full((len(cnt), 3), 0.5)))
    _same(read_groom(p), s)


def test_usd_round_trip_with_the_up_axis(tmp_path):
    pytest.importorskip("pxr")
    from hairocl.export import write_usd
    s = _strands(3)
    P = max(len(x) for x in s)
    pos = np.full((len(s), 1, P, 3), np.nan, np.float32)
    for i, x in enumerate(s):
        pos[i, 0, :len(x)] = x
    cnt = np.array([len(x) for x in s])
    p = write_usd(tmp_path / "g.usdc", pos, cnt, np.arange(len(s)), np.zeros(len(s)), [0], [0],
                  up=(0, 1, 0))                     # a y-up stage: the reader applies its xform
    _same(read_groom(p), s, atol=1e-5)


def test_obj_polylines(tmp_path):
    s = _strands(4, 3)
    lines, base = [], 1
    for x in s:
        lines += [f"v {a} {b} {c}" for a, b, c in x]
        lines.append("l " + " ".join(str(base + i) for i in range(len(x))))
        base += len(x)
    p = tmp_path / "g.obj"
    p.write_text("\n".join(lines) + "\n")
    _same(read_groom(p), s)


def test_tressfx_text_and_binary(tmp_path):
    s = [np.arange(12.0).reshape(4, 3) * 0.01 + i for i in range(3)]
    text = ["version 2.0", "scale 2.0", "rotation 0 0 0", "translation 1 0 0",
            "numStrands 3", "is sorted 1"]
    for i, x in enumerate(s):
        text.append(f"strand {i} numVerts 4 texcoord 0.0 0.0")
        text += [", ".join(f"{v:.6f}" for v in row) for row in x]      # comma-separated too
    p = tmp_path / "t2.tfx"
    p.write_text("\n".join(text) + "\n")
    _same(read_groom(p), [x * 2 + np.array([1.0, 0, 0]) for x in s])
    head = struct.pack("<fIIIIIII", 4.0, 3, 4, 160, 0, 0, 0, 0).ljust(160, b"\0")
    xyzw = np.zeros((3, 4, 4), "<f4")
    xyzw[..., :3] = np.stack(s)
    p4 = tmp_path / "t4.tfx"
    p4.write_bytes(head + xyzw.tobytes())
    _same(read_groom(p4), s)


def test_tfxmesh(tmp_path):
    p = tmp_path / "h.tfxmesh"
    p.write_text("# a tetrahedron\nnumOfBones 0\nnumOfVertices 4\n"
                 "0 0 0 0 0 0 1 0 0 0 0 1 0 0 0\n1 1 0 0 0 0 1 0 0 0 0 1 0 0 0\n"
                 "2 0 1 0 0 0 1 0 0 0 0 1 0 0 0\n3 0 0 1 0 0 1 0 0 0 0 1 0 0 0\n"
                 "numOfTriangles 4\n0 0 2 1\n1 0 1 3\n2 0 3 2\n3 1 2 3\n")
    m = read_head(p)
    assert m.vertices.shape == (4, 3) and m.faces.shape == (4, 3)


@pytest.mark.parametrize("name,data,fault", [
    ("cut.hair", lambda: hair_bytes(np.zeros((8, 3), np.float32), np.array([4, 4]))[:-20],
     "truncated"),
    ("bad.hair", lambda: b"NOPE" + bytes(200), "not a HAIR file"),
    ("cut.tfx", lambda: b"version 2.0\nnumStrands 2\nstrand 0 numVerts 3 texcoord 0 0\n"
                        b"0 0 0\n1 1 1\n", "truncated"),
    ("short.tfx", lambda: struct.pack("<fIIIIIII", 4.0, 10, 32, 160, 0, 0, 0, 0).ljust(200, b"\0"),
     "truncated"),
    ("junk.tfx", lambda: b"version 2.0\nstrand 0 numVerts 2\n1 2 x\n4 5 6\n", "not three numbers"),
    ("none.obj", lambda: b"v 0 0 0\nv 1 1 1\n", "no 'l' lines"),
    ("cut.ply", lambda: ply_bytes(np.zeros((4, 3), np.float32), np.array([4]))[:-6], "truncated"),
    ("g.abc", lambda: b"", "unknown groom format"),
])
def test_bad_groom_files_are_refused_by_name(tmp_path, name, data, fault):
    p = tmp_path / name
    p.write_bytes(data())
    with pytest.raises(GroomError, match=fault) as e:
        read_groom(p)
    assert name in str(e.value)


def test_placement_flips_a_tip_first_file_and_drops_zero_length(tmp_path):
    """Strands on a unit-ish head in cm, y up: a reversed copy is flipped back, a zero-length
    strand dropped, both with warnings; follow hairs multiply the count."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(60, 3))
    d[:, 1] = np.abs(d[:, 1]) + 0.5                 # the upper half (y up)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    roots = d * 9.0                                   # a 9 cm head, in cm
    strands = [np.stack([r + r / 9 * t for t in np.linspace(0, 6, 8)]) for r in roots]
    strands.append(np.zeros((3, 3)) + roots[0])       # zero length
    lines, base = [], 1
    for x in strands:
        lines += [f"v {a} {b} {c}" for a, b, c in x[::-1]]          # stored tip first
        lines.append("l " + " ".join(str(base + i) for i in range(len(x))))
        base += len(x)
    p = tmp_path / "rev.obj"
    p.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning) as rec:
        placed = place_groom([p], units="cm", up="+y", face="+z", follow=2)
    msgs = " ".join(str(w.message) for w in rec)
    assert "tip first" in msgs and "dropped" in msgs
    assert placed.flipped == 60 and placed.dropped == 1 and len(placed.strands) == 180
    top = np.array([s[0] for s in placed.strands])
    tip = np.array([s[-1] for s in placed.strands])
    c = placed.head.centre
    assert np.median(np.linalg.norm(tip - c, axis=1)) > np.median(np.linalg.norm(top - c, axis=1))
    seg = np.linalg.norm(np.diff(placed.strands[0], axis=0), axis=1)
    assert np.allclose(seg, 2e-3)                     # resampled at the truth's spacing


def test_coverage_conserves_a_strands_projected_area():
    """Sub-pixel strands splat their projected area (width x length, in pixels) exactly."""
    from hairocl.cameras import look_at
    from hairocl.synth.render import HeadView, _width_px, coverage
    cam = look_at("c", np.array([0.0, -1.0, 0.0]), np.zeros(3), np.array([0, 0, 1.0]),
                  64, 48, 60.0, (0, 0, 0, 0, 0))
    hv = HeadView(np.full((48, 64), np.inf), np.zeros((48, 64, 3)))
    rng = np.random.default_rng(3)
    a = rng.uniform(-0.1, 0.1, size=(5, 3)) * [1, 0, 1]
    pos = np.stack([a + t * np.array([0.06, 0.0, 0.05]) for t in np.linspace(0, 1, 9)], axis=1)
    width = 80e-6
    cov = coverage(cam, hv, pos, width)
    uv = cam.project(pos.reshape(-1, 3)).reshape(pos.shape[0], -1, 2)
    length_px = np.linalg.norm(np.diff(uv, axis=1), axis=2).sum()
    depth = 1.0                                        # every point is 1 m from the camera
    want = length_px * float(_width_px(cam, np.array([depth]), width)[0])
    assert cov.sum() == pytest.approx(want, rel=1e-3)
    assert cov.max() < 0.5                             # far under a pixel: partial coverage


def _obj_groom(path, roots: np.ndarray) -> Path:
    """Straight 6 cm strands out of a 9 cm head (cm), as OBJ polylines, root first."""
    lines, base = [], 1
    for r in roots:
        lines += [f"v {a} {b} {c}" for a, b, c in (r + r / 9 * t for t in np.linspace(0, 6, 8))]
        lines.append("l " + " ".join(str(base + i) for i in range(8)))
        base += 8
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_head_mesh_cut_to_the_hair_says_so(tmp_path):
    """A body far larger than the hair is kept only near the hair's box (placed._near_hair)
    for collisions and scalp.obj, but the views see all of it; the placement warns with
    the mesh's name and how many triangles it left out, and a head that lies wholly near
    the hair is kept whole, with no warning."""
    import trimesh
    import warnings
    d = np.random.default_rng(1).normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    top = d * np.sign(d[:, 1:2]) * 9.0                # the upper half only, y up
    head = trimesh.creation.icosphere(3, radius=9.0)
    body = trimesh.creation.box((30.0, 60.0, 20.0))
    body.apply_translation([0.0, -45.0, 0.0])         # a torso well below the hair
    whole = trimesh.util.concatenate([head, body])
    (tmp_path / "body.obj").write_bytes(whole.export(file_type="obj").encode())
    (tmp_path / "head.obj").write_bytes(head.export(file_type="obj").encode())
    groom = _obj_groom(tmp_path / "top.obj", top)
    with pytest.warns(UserWarning, match=r"body\.obj: \d+ of 1292 triangles") as rec:
        placed = place_groom([groom], tmp_path / "body.obj", units="cm", up="+y", face="+z")
    msg = next(str(w.message) for w in rec if "triangles" in str(w.message))
    n = int(msg.split(": ")[1].split()[0])
    assert len(placed.head.mesh().faces) == 1292 - n and n >= 12          # the box at least
    # the torso, left out of the cut mesh, still stands in front of a camera and hides
    # what lies behind it: a ray from 1 m in front (the face is -y) meets its front 10 cm
    # before its centre
    R = world_rotation(axis("+y"), axis("+z"))
    shift = placed.strands[0][0] - (top[0] * 0.01) @ R.T
    centre = (np.array([0.0, -45.0, 0.0]) * 0.01) @ R.T + shift
    eye, ray = centre - [0.0, 1.0, 0.0], np.array([[0.0, 1.0, 0.0]])
    t, nrm = placed.head.hit(eye, ray)
    assert t[0] == pytest.approx(0.9, abs=1e-6) and nrm[0] @ ray[0] < -0.9
    assert np.isinf(placed.head.ray_hit(eye, ray)[0])              # not in the cut mesh
    assert placed.head.occluded(eye, (centre + [0.0, 0.2, 0.0])[None])[0]
    assert not placed.head.occluded(eye, (centre - [0.0, 0.2, 0.0])[None])[0]
    around = _obj_groom(tmp_path / "around.obj", d * 9.0)   # hair all round: the box holds it
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        placed = place_groom([around], tmp_path / "head.obj", units="cm", up="+y", face="+z")
    assert not [w for w in rec if "triangles" in str(w.message)]
    assert len(placed.head.mesh().faces) == len(head.faces)
