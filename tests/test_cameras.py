"""Camera model and the three calibration paths: cameras.json, COLMAP (txt, bin), OpenCV YAML."""

from __future__ import annotations

import numpy as np
import pytest

from hairocl.cameras import (Camera, quat_to_rot, read_cameras_json, read_colmap,
                             read_opencv_yaml, rot_to_quat, write_cameras_json, write_colmap,
                             write_opencv_yaml)
from hairocl.errors import CaptureError
from hairocl.synth import EllipsoidHead, SynthSpec
from hairocl.synth import build_rig

AGREE_PX = 1e-6  # the paths carry float64 numbers in text: round trips are exact to ~1e-9 px


def _rig(rng) -> list[Camera]:
    cams = build_rig(SynthSpec(cameras=7, width=333, height=217), EllipsoidHead())
    for c in cams:  # awkward but legal numbers: tangential distortion, off-centre principal point
        c.dist = np.array([rng.normal(0, 0.05), rng.normal(0, 0.01), rng.normal(0, 1e-3),
                           rng.normal(0, 1e-3), 0.0])
        c.K[0, 2] += rng.normal(0, 3)
        c.K[1, 1] *= 1.01
    return cams


def _points(rng, n=500):
    return np.array([0.0, 0.0, 1.55]) + rng.normal(0, 0.08, size=(n, 3))


def test_three_paths_agree(tmp_path):
    rng = np.random.default_rng(11)
    cams = _rig(rng)
    pts = _points(rng)
    write_cameras_json(cams, tmp_path / "cameras.json")
    write_colmap(cams, tmp_path / "colmap_txt", binary=False)
    write_colmap(cams, tmp_path / "colmap_bin", binary=True)
    write_opencv_yaml(cams, tmp_path / "intri.yml")
    paths = {"json": read_cameras_json(tmp_path / "cameras.json"),
             "colmap-txt": read_colmap(tmp_path / "colmap_txt"),
             "colmap-bin": read_colmap(tmp_path / "colmap_bin"),
             "yaml": read_opencv_yaml(tmp_path / "intri.yml")}
    for name, loaded in paths.items():
        assert [c.name for c in loaded] == [c.name for c in cams], name
        for a, b in zip(cams, loaded):
            assert (a.width, a.height) == (b.width, b.height)
            d = np.abs(a.project(pts) - b.project(pts))
            assert np.nanmax(d) < AGREE_PX, (name, a.name, np.nanmax(d))


def test_colmap_principal_point_is_half_a_pixel_off(tmp_path):
    cam = _rig(np.random.default_rng(0))[0]
    write_colmap([cam], tmp_path / "m")
    line = [ln for ln in (tmp_path / "m" / "cameras.txt").read_text().splitlines()
            if not ln.startswith("#")][0].split()
    assert float(line[6]) == pytest.approx(cam.K[0, 2] + 0.5)
    assert float(line[7]) == pytest.approx(cam.K[1, 2] + 0.5)


def test_quaternion_round_trip_and_order():
    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quat_to_rot(q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        q2 = rot_to_quat(R)
        assert np.allclose(q2, q * np.sign(q[0]), atol=1e-10)
    # (w, x, y, z): a quarter turn about z maps x to y
    R = quat_to_rot([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])


def test_project_matches_opencv_and_undistort_inverts():
    import cv2
    rng = np.random.default_rng(2)
    cam = _rig(rng)[3]
    pts = _points(rng)
    rvec = cv2.Rodrigues(cam.R)[0]
    ref = cv2.projectPoints(pts, rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
    assert np.abs(cam.project(pts) - ref).max() < 1e-6
    uv = cam.project(pts)
    rays = cam.pixel_rays(uv)
    v = pts - cam.center
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    assert np.abs(rays - v).max() < 1e-9


def test_points_behind_the_camera_are_nan():
    cam = _rig(np.random.default_rng(1))[0]
    behind = cam.center - 0.5 * cam.forward
    assert np.all(np.isnan(cam.project(behind[None])))


def test_far_points_folded_back_by_distortion_are_out_of_view():
    """Barrel distortion's polynomial turns back past the image corners: a point far to the
    side projects near the image centre. in_image says yes, in_view says no (issue 15: a
    scalp moved 100 m away passed the capture's "seen by a camera" check)."""
    cam = Camera("c", 640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]),
                 np.array([-0.3, 0.0, 0.0, 0.0, 0.0]), np.eye(3), np.zeros(3))
    r = np.sqrt(1 / 0.3)                           # r (1 - 0.3 r^2) = 0: back at the centre
    far = np.array([[100.0 * (r + 0.01), 0.0, 100.0]])
    assert cam.in_image(cam.project(far))[0]       # folded back into the picture
    assert not cam.in_view(far)[0]
    near = np.array([[0.2, -0.1, 1.0], [0.6, 0.45, 1.0]])   # inside the corners' reach
    assert cam.in_view(near).all()
    assert not cam.in_view(np.array([[0.0, 0.0, -1.0]]))[0]  # behind


def test_yaml_with_rodrigues_vector_and_separate_extrinsics(tmp_path):
    import cv2
    cams = _rig(np.random.default_rng(4))[:3]
    fi = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    fe = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    fi.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in cams:
        fi.write("", c.name)
    fi.endWriteStruct()
    for c in cams:
        fi.write(f"K_{c.name}", c.K)
        fi.write(f"dist_{c.name}", c.dist.reshape(1, 5))
        fe.write(f"R_{c.name}", cv2.Rodrigues(c.R)[0])
        fe.write(f"T_{c.name}", c.t.reshape(3, 1))
    fi.release()
    fe.release()
    loaded = read_opencv_yaml(tmp_path / "intri.yml", tmp_path / "extri.yml")
    pts = _points(np.random.default_rng(9))
    for a, b in zip(cams, loaded):
        assert (b.width, b.height) == (0, 0)  # sizes come from the images
        assert np.nanmax(np.abs(a.project(pts) - b.project(pts))) < 1e-6


def test_bad_rotation_and_duplicates_are_refused(tmp_path):
    cams = _rig(np.random.default_rng(3))[:2]
    cams[1].R = cams[1].R * 1.01
    write_cameras_json(cams, tmp_path / "cameras.json")
    with pytest.raises(CaptureError, match=r"cameras.json: camera 'cam01': R is not a rotation"):
        read_cameras_json(tmp_path / "cameras.json")
    cams = _rig(np.random.default_rng(3))[:2]
    cams[1].name = cams[0].name
    write_colmap(cams, tmp_path / "dup")
    with pytest.raises(CaptureError, match="duplicate camera name 'cam00'"):
        # COLMAP keeps the first pose of a name; the JSON path refuses duplicates outright
        write_cameras_json(cams, tmp_path / "dup.json") or read_cameras_json(tmp_path / "dup.json")
