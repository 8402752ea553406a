"""The capture contract: loading, video frame access, and one test per validation fault."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.capture import VideoSource
from hairocl.errors import CaptureError


def _cams(d: Path) -> list:
    return json.loads((d / "cameras.json").read_text())


def _set_cams(d: Path, cams: list) -> None:
    (d / "cameras.json").write_text(json.dumps(cams))


def test_small_capture_loads(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    assert 4 <= cap.n_cameras <= 6 and 3 <= cap.n_frames <= 5
    img = cap.image(0, 0)
    cam = cap.cameras[0]
    assert img.shape == (cam.height, cam.width, 3) and img.dtype == np.uint8
    assert set(np.unique(cap.mask(1, 2))) <= {0, 1, 2}
    gt = cap.groundtruth()
    assert gt["positions"].shape[:2] == (gt["point_count"].size, cap.n_frames)
    assert cap.scalp_kind == "head" and cap.face is not None


def test_frames_as_a_range(capture_copy):
    toml = capture_copy / "capture.toml"
    toml.write_text(toml.read_text().replace("frames = 4", "frames = [1, 2]"))
    cap = hairocl.load_capture(capture_copy)
    assert cap.frames == [1, 2]
    assert cap.image_path(0, 0).name == "000001.png"


def test_missing_camera_folder(capture_copy):
    shutil.rmtree(capture_copy / "images" / "cam02")
    with pytest.raises(CaptureError, match=r"images/cam02: camera folder is missing"):
        hairocl.load_capture(capture_copy)


def test_frame_counts_differ(capture_copy):
    (capture_copy / "images" / "cam01" / "000003.png").unlink()
    with pytest.raises(CaptureError, match=r"images/cam01: frame counts differ between cameras: "
                                           r"'cam01' has 3, 'cam00' has 4"):
        hairocl.load_capture(capture_copy)


def test_unreadable_image(capture_copy):
    (capture_copy / "images" / "cam00" / "000001.png").write_bytes(b"this is not a png at all")
    with pytest.raises(CaptureError, match=r"cam00/000001.png: not a PNG file"):
        hairocl.load_capture(capture_copy)


def test_truncated_image(capture_copy):
    p = capture_copy / "images" / "cam03" / "000002.png"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(CaptureError, match=r"cam03/000002.png: truncated PNG"):
        hairocl.load_capture(capture_copy)


def test_truncated_jpeg(capture_copy):
    import cv2
    src = capture_copy / "images" / "cam00"
    for p in sorted(src.glob("*.png")):
        cv2.imwrite(str(p.with_suffix(".jpg")), cv2.imread(str(p)))
        p.unlink()
    j = src / "000001.jpg"
    j.write_bytes(j.read_bytes()[:-400])
    with pytest.raises(CaptureError, match=r"cam00/000001.jpg: truncated JPEG"):
        hairocl.load_capture(capture_copy)


def test_image_size_differs_from_camera(capture_copy):
    import cv2
    p = capture_copy / "images" / "cam04" / "000000.png"
    img = cv2.imread(str(p))
    cv2.imwrite(str(p), img[:-2])
    with pytest.raises(CaptureError, match=r"cam04/000000.png: image is 240x178, camera 'cam04' "
                                           r"is 240x180"):
        hairocl.load_capture(capture_copy)


def test_mask_size_differs(capture_copy):
    import cv2
    p = capture_copy / "masks" / "cam01" / "000001.png"
    cv2.imwrite(str(p), cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[:, :-3])
    with pytest.raises(CaptureError, match=r"masks/cam01/000001.png: mask is 237x180"):
        hairocl.load_capture(capture_copy)


def test_non_finite_numbers(capture_copy):
    text = (capture_copy / "cameras.json").read_text()
    cams = json.loads(text)
    cams[1]["t"][2] = float("nan")
    (capture_copy / "cameras.json").write_text(json.dumps(cams))  # json writes NaN
    with pytest.raises(CaptureError, match=r"cameras.json: camera 'cam01': t has non-finite"):
        hairocl.load_capture(capture_copy)


def test_r_not_a_rotation(capture_copy):
    cams = _cams(capture_copy)
    R = np.array(cams[2]["R"])
    R[:, 0] *= -1  # a reflection: orthonormal, det -1
    cams[2]["R"] = R.tolist()
    _set_cams(capture_copy, cams)
    with pytest.raises(CaptureError, match=r"camera 'cam02': R is not a rotation"):
        hairocl.load_capture(capture_copy)


def test_duplicate_camera_names(capture_copy):
    cams = _cams(capture_copy)
    cams[3]["name"] = cams[0]["name"]
    _set_cams(capture_copy, cams)
    with pytest.raises(CaptureError, match=r"cameras.json: duplicate camera name 'cam00'"):
        hairocl.load_capture(capture_copy)


def test_scalp_missing(capture_copy):
    (capture_copy / "scalp.obj").unlink()
    with pytest.raises(CaptureError, match=r"scalp.obj: scalp mesh is missing"):
        hairocl.load_capture(capture_copy)


def test_scalp_empty(capture_copy):
    (capture_copy / "scalp.obj").write_text("# nothing here\n")
    with pytest.raises(CaptureError, match=r"scalp.obj: scalp mesh is (empty|unreadable)"):
        hairocl.load_capture(capture_copy)


def test_scalp_seen_by_no_camera(capture_copy):
    lines = (capture_copy / "scalp.obj").read_text().splitlines()
    moved = []
    for ln in lines:
        if ln.startswith("v "):
            x, y, z = map(float, ln.split()[1:])
            ln = f"v {x} {y} {z + 50.0}"  # far above every view
        moved.append(ln)
    (capture_copy / "scalp.obj").write_text("\n".join(moved) + "\n")
    with pytest.raises(CaptureError, match=r"scalp.obj: scalp mesh is seen by no camera"):
        hairocl.load_capture(capture_copy)


def test_missing_toml_and_cameras(capture_copy):
    (capture_copy / "cameras.json").unlink()
    with pytest.raises(CaptureError, match=r"cameras.json: file is missing"):
        hairocl.load_capture(capture_copy)
    (capture_copy / "capture.toml").unlink()
    with pytest.raises(CaptureError, match=r"capture.toml: file is missing"):
        hairocl.load_capture(capture_copy)


def test_colmap_and_yaml_cameras_in_a_capture(capture_copy):
    from hairocl.cameras import read_cameras_json, write_colmap, write_opencv_yaml
    cams = read_cameras_json(capture_copy / "cameras.json")
    ref = hairocl.load_capture(capture_copy)
    pts = np.asarray(ref.scalp.vertices)
    toml = capture_copy / "capture.toml"
    base = toml.read_text()
    write_colmap(cams, capture_copy / "sparse" / "0", binary=True)
    toml.write_text(base.replace('cameras = "cameras.json"', 'cameras = "sparse/0"'))
    a = hairocl.load_capture(capture_copy)
    write_opencv_yaml(cams, capture_copy / "calib.yml")
    toml.write_text(base.replace('cameras = "cameras.json"', 'cameras = "calib.yml"'))
    b = hairocl.load_capture(capture_copy)
    for c0, c1, c2 in zip(ref.cameras, a.cameras, b.cameras):
        assert np.nanmax(np.abs(c0.project(pts) - c1.project(pts))) < 1e-6
        assert np.nanmax(np.abs(c0.project(pts) - c2.project(pts))) < 1e-6


def _write_video(path: Path, n: int, w: int = 64, h: int = 48) -> None:
    import cv2
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (w, h))
    assert vw.isOpened()
    for k in range(n):  # frame k is a flat grey level that survives compression
        vw.write(np.full((h, w, 3), 10 + 20 * k, np.uint8))
    vw.release()


def test_video_frames_are_exact_under_seeking(tmp_path):
    p = tmp_path / "cam.mp4"
    _write_video(p, 12)
    src = VideoSource(p)
    assert src.info()[0] == 12
    for k in [5, 0, 11, 3, 3, 4, 10, 1]:
        level = float(src.read(k).mean())
        assert abs(level - (10 + 20 * k)) < 4, (k, level)


def test_capture_from_videos(capture_copy):
    import cv2
    cap = hairocl.load_capture(capture_copy)
    (capture_copy / "videos").mkdir()
    for j, cam in enumerate(cap.cameras):
        vw = cv2.VideoWriter(str(capture_copy / "videos" / f"{cam.name}.mp4"),
                             cv2.VideoWriter_fourcc(*"mp4v"), 30, (cam.width, cam.height))
        for k in range(cap.n_frames):
            vw.write(cv2.cvtColor(cap.image(j, k), cv2.COLOR_RGB2BGR))
        vw.release()
    ref3, ref0 = cap.image(2, 3).astype(float), cap.image(2, 0).astype(float)
    shutil.rmtree(capture_copy / "images")
    vcap = hairocl.load_capture(capture_copy)
    assert vcap.videos is not None and vcap.n_frames == cap.n_frames
    got = vcap.image(2, 3).astype(float)
    diff = np.abs(got - ref3).mean()
    assert diff < 12  # lossy codec, same frame
    assert diff < np.abs(got - ref0).mean()


def test_info_cli(small_capture_dir, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    r = CliRunner().invoke(main, ["info", str(small_capture_dir)])
    assert r.exit_code == 0 and "cameras" in r.output
    r = CliRunner().invoke(main, ["info", str(tmp_path / "nothing")])
    assert r.exit_code != 0 and "capture folder is missing" in r.output


@pytest.mark.parametrize("line", ['unit = "mm"', "framez = 3"])
def test_unknown_capture_keys_are_refused(capture_copy, line):
    """A typo must not run a millimetre capture as metres (issue 15)."""
    toml = capture_copy / "capture.toml"
    toml.write_text(line + "\n" + toml.read_text())
    key = line.split()[0]
    with pytest.raises(CaptureError, match=rf"capture.toml: unknown key {key}"):
        hairocl.load_capture(capture_copy)


def test_a_whole_head_mesh_is_detected_when_the_capture_does_not_say(capture_copy):
    """scalp_kind defaults to 'auto': a closed head is a head, a cap is a scalp (issue 14)."""
    import trimesh
    toml = capture_copy / "capture.toml"
    toml.write_text(toml.read_text().replace('scalp_kind = "head"\n', ""))
    assert hairocl.load_capture(capture_copy).scalp_kind == "head"       # the synthetic ellipsoid
    m = trimesh.load(capture_copy / "scalp.obj", force="mesh", process=False)
    cap_faces = np.nonzero(m.triangles_center[:, 2] > m.bounds[:, 2].mean() - 0.01)[0]
    m.submesh([cap_faces], append=True).export(capture_copy / "scalp.obj")
    assert hairocl.load_capture(capture_copy).scalp_kind == "scalp"


# issue 15: the right message, naming the file, instead of a traceback

def test_damaged_groundtruth_is_named_by_info(capture_copy):
    from click.testing import CliRunner
    from hairocl.cli import main
    r = CliRunner().invoke(main, ["info", str(capture_copy)])
    assert r.exit_code == 0 and "strands of up to" in r.output, r.output
    gt = capture_copy / "groundtruth" / "strands.npz"
    gt.write_bytes(gt.read_bytes()[: gt.stat().st_size // 2])        # truncated
    r = CliRunner().invoke(main, ["info", str(capture_copy)])
    assert r.exit_code == 2 and f"{gt}: not a readable .npz archive" in r.output, r.output
    assert "Traceback" not in r.output
    np.savez(gt, positions=np.zeros((3, 99, 4, 3)))                  # wrong frame count
    with pytest.raises(CaptureError, match="positions has 99 frames"):
        hairocl.load_capture(capture_copy).groundtruth()


@pytest.mark.parametrize("text, says", [
    ("", "file is empty"),
    ("%YAML:1.0\n---\ncameras: [ {name: a, K: [1,2\n", r"not readable as OpenCV FileStorage \("),
    ("%YAML:1.0\n---\nnames: 5\n", "malformed OpenCV FileStorage"),
])
def test_bad_opencv_yaml_is_one_message(tmp_path, text, says):
    from hairocl.cameras import read_opencv_yaml
    p = tmp_path / "intri.yml"
    p.write_text(text)
    with pytest.raises(CaptureError, match=f"intri.yml: {says}") as e:
        read_opencv_yaml(p)
    assert "/io/opencv" not in str(e.value)                          # no OpenCV source paths


def test_a_zero_colmap_quaternion_blames_images_txt(tmp_path):
    from hairocl.cameras import Camera, read_colmap, write_colmap
    K = np.array([[50.0, 0, 31.5], [0, 50, 23.5], [0, 0, 1]])
    cams = [Camera(n, 64, 48, K, np.zeros(5), np.eye(3), np.array([x, 0, 1.0]))
            for n, x in (("a", 0.0), ("b", 0.1))]
    write_colmap(cams, tmp_path)
    p = tmp_path / "images.txt"
    p.write_text(p.read_text().replace("1 1.0 0.0 0.0 0.0", "1 0 0 0 0", 1))
    with pytest.raises(CaptureError, match=r"images.txt: image 'a/.*quaternion 0 0 0 0"):
        read_colmap(tmp_path)
