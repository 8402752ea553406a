"""Calibrated cameras: the OpenCV model, and readers/writers for the rigs people have.

One ``Camera`` type whatever the source: ``cameras.json`` (the capture contract), a
COLMAP model (text or binary), or OpenCV FileStorage YAML (EasyMocap's intri/extri
layout or a ``cameras`` sequence). Convention: x_cam = R·x_world + t, +z forward, +y
down, pixel centres at integer coordinates (OpenCV). COLMAP puts pixel centres at
half-integers, so its principal point is shifted by half a pixel on the way in and out.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .errors import CaptureError

ROTATION_TOL = 1e-5


@dataclass
class Camera:
    """A pinhole camera with OpenCV's radial-tangential distortion (k1, k2, p1, p2, k3)."""

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        d = np.zeros(5)
        dd = np.asarray(self.dist, dtype=np.float64).ravel()
        d[: min(5, dd.size)] = dd[:5]
        self.dist = d
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.width, self.height = int(self.width), int(self.height)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Unit viewing direction (+z of the camera) in world coordinates."""
        return self.R[2].copy()

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points [..., 3] in this camera's frame."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.R.T + self.t

    def distort(self, xn: np.ndarray, yn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the distortion to normalised image coordinates."""
        k1, k2, p1, p2, k3 = self.dist
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        return xd, yd

    def project(self, points: np.ndarray, return_depth: bool = False):
        """Pixel coordinates [..., 2] of world points; NaN for points behind the camera."""
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = np.where(z > 1e-12, z, np.nan)
            xd, yd = self.distort(pc[..., 0] / zs, pc[..., 1] / zs)
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        uv = np.stack([u, v], axis=-1)
        return (uv, z) if return_depth else uv

    def undistort_pixels(self, uv: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Normalised coordinates [..., 2] of pixels, inverting the distortion iteratively."""
        uv = np.asarray(uv, dtype=np.float64)
        K = self.K
        yd = (uv[..., 1] - K[1, 2]) / K[1, 1]
        xd = (uv[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            fx, fy = self.distort(x, y)
            x, y = x - (fx - xd), y - (fy - yd)
        return np.stack([x, y], axis=-1)

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit world-space ray directions [..., 3] through pixels."""
        xy = self.undistort_pixels(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1) @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether pixel coordinates fall inside the image (pixel centres at integers)."""
        u, v = uv[..., 0], uv[..., 1]
        with np.errstate(invalid="ignore"):
            return ((u >= -0.5 + margin) & (u <= self.width - 0.5 - margin)
                    & (v >= -0.5 + margin) & (v <= self.height - 0.5 - margin))

    def view_radius(self) -> float:
        """The largest normalised radius the image reaches (towards its corners), or where
        the distortion polynomial stops growing if sooner: past it, far points fold back
        into the image."""
        K = self.K
        corners = np.array([[-0.5, -0.5], [self.width - 0.5, -0.5], [-0.5, self.height - 0.5],
                            [self.width - 0.5, self.height - 0.5]])
        yd = (corners[:, 1] - K[1, 2]) / K[1, 1]
        xd = (corners[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        r = np.linspace(0.0, 20.0, 20001)[1:]
        best = 0.0
        for x, y in zip(xd, yd):
            reach = np.hypot(x, y)
            ux, uy = x / reach, y / reach
            fx, fy = self.distort(r * ux, r * uy)
            rd = np.hypot(fx, fy)
            stop = np.flatnonzero((np.diff(rd) <= 0) | (rd[1:] >= reach))
            best = max(best, r[stop[0] + 1] if len(stop) else r[-1])
        return float(best)

    def in_view(self, points: np.ndarray) -> np.ndarray:
        """Whether world points lie in this camera's field of view: in front of it, inside
        the image, and within the radius the image's corners reach (not folded back in)."""
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.hypot(pc[..., 0], pc[..., 1]) / np.where(z > 1e-12, z, np.nan)
            ok = (z > 1e-12) & (r <= 1.05 * self.view_radius())
        return ok & self.in_image(self.project(points))

    def to_dict(self) -> dict:
        """The cameras.json record."""
        return {"name": self.name, "width": self.width, "height": self.height,
                "K": self.K.tolist(), "dist": self.dist.tolist(),
                "R": self.R.tolist(), "t": self.t.tolist()}


# ----------------------------------------------------------------------------- checks

def check_camera(cam: Camera, path: str | Path) -> None:
    """Refuse non-finite numbers, a non-rotation R, a bad K or a bad image size."""
    where = f"camera '{cam.name}'"
    for key in ("K", "dist", "R", "t"):
        if not np.all(np.isfinite(getattr(cam, key))):
            raise CaptureError(path, f"{where}: {key} has non-finite numbers")
    err = np.abs(cam.R @ cam.R.T - np.eye(3)).max()
    det = np.linalg.det(cam.R)
    if err > ROTATION_TOL or det < 0:
        raise CaptureError(path, f"{where}: R is not a rotation "
                                 f"(|R Rᵀ − I| = {err:.2e}, det = {det:.4f})")
    if cam.K[0, 0] <= 0 or cam.K[1, 1] <= 0 or abs(cam.K[2, 2] - 1) > 1e-9 or \
            np.any(cam.K[1:, 0] != 0) or cam.K[2, 1] != 0:
        raise CaptureError(path, f"{where}: K is not an upper-triangular intrinsic "
                                 f"matrix with positive focal lengths")
    if cam.width <= 0 or cam.height <= 0:
        raise CaptureError(path, f"{where}: image size {cam.width}x{cam.height} is not positive")


def check_rig(cams: Sequence[Camera], path: str | Path) -> None:
    """Check each camera and refuse duplicate names or an empty rig."""
    if not cams:
        raise CaptureError(path, "no cameras")
    seen: set[str] = set()
    for c in cams:
        if c.name in seen:
            raise CaptureError(path, f"duplicate camera name '{c.name}'")
        seen.add(c.name)
        check_camera(c, path)


# ----------------------------------------------------------------------------- cameras.json

def read_cameras_json(path: str | Path) -> list[Camera]:
    """Cameras from the capture contract's ``cameras.json``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CaptureError(path, "file is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(path, f"not valid JSON ({exc})") from None
    if isinstance(data, dict) and "cameras" in data:
        data = data["cameras"]
    if not isinstance(data, list):
        raise CaptureError(path, "expected a list of camera records")
    cams = []
    for i, rec in enumerate(data):
        missing = [k for k in ("name", "width", "height", "K", "R", "t") if k not in rec]
        if missing:
            raise CaptureError(path, f"camera record {i} lacks {', '.join(missing)}")
        try:
            cams.append(Camera(str(rec["name"]), rec["width"], rec["height"], rec["K"],
                               rec.get("dist", [0, 0, 0, 0, 0]), rec["R"], rec["t"]))
        except (ValueError, TypeError) as exc:
            raise CaptureError(path, f"camera record {i} ('{rec.get('name')}'): "
                                     f"bad shape or type ({exc})") from None
    check_rig(cams, path)
    return cams


def write_cameras_json(cams: Iterable[Camera], path: str | Path) -> None:
    """Write ``cameras.json`` (full float64 precision, stable key order)."""
    Path(path).write_text(json.dumps([c.to_dict() for c in cams], indent=1) + "\n")


# ----------------------------------------------------------------------------- COLMAP

def quat_to_rot(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix from a COLMAP quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """COLMAP quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q if q[0] >= 0 else -q


# model id -> (name, parameter count)
COLMAP_MODELS = {0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4),
                 3: ("RADIAL", 5), 4: ("OPENCV", 8), 6: ("FULL_OPENCV", 12)}
COLMAP_IDS = {name: i for i, (name, _) in COLMAP_MODELS.items()}


def _colmap_intrinsics(model: str, p: Sequence[float], path: Path):
    """K (OpenCV pixel convention) and dist from a COLMAP camera model."""
    p = list(map(float, p))
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = [0, 0, 0, 0, 0]
    elif model == "PINHOLE":
        fx, fy, cx, cy = p[:4]; dist = [0, 0, 0, 0, 0]
    elif model == "SIMPLE_RADIAL":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = [p[3], 0, 0, 0, 0]
    elif model == "RADIAL":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = [p[3], p[4], 0, 0, 0]
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]; dist = [p[4], p[5], p[6], p[7], 0]
    elif model == "FULL_OPENCV":
        fx, fy, cx, cy = p[:4]
        if any(abs(v) > 0 for v in p[9:12]):
            raise CaptureError(path, "FULL_OPENCV with rational terms k4..k6 is not supported")
        dist = [p[4], p[5], p[6], p[7], p[8]]
    else:
        raise CaptureError(path, f"COLMAP camera model {model} is not supported "
                                 f"(use PINHOLE, SIMPLE_RADIAL, RADIAL or OPENCV)")
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])
    return K, np.array(dist, dtype=np.float64)


def _colmap_camera_name(image_name: str) -> str:
    """A rig camera's name from a COLMAP image name: its folder, else the file stem."""
    parts = image_name.replace("\\", "/").split("/")
    return parts[0] if len(parts) > 1 else Path(image_name).stem


def _colmap_assemble(path: Path, intr: dict, images: list, ipath: Path | None = None
                     ) -> list[Camera]:
    """Cameras from COLMAP's intrinsics (``path``: cameras.txt/.bin) and image poses
    (``ipath``: images.txt/.bin, which a pose's fault is blamed on)."""
    cams: dict[str, Camera] = {}
    ipath = ipath or path
    for qvec, tvec, cam_id, img_name in images:
        name = _colmap_camera_name(img_name)
        if name in cams:
            continue
        q = np.asarray(qvec, np.float64)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise CaptureError(ipath, f"image '{img_name}': the quaternion "
                                      f"{' '.join(f'{v:g}' for v in q)} is not a rotation "
                                      f"(zero or not finite)")
        if not np.all(np.isfinite(np.asarray(tvec, np.float64))):
            raise CaptureError(ipath, f"image '{img_name}': the translation is not finite")
        if cam_id not in intr:
            raise CaptureError(path, f"image '{img_name}' names camera id {cam_id}, "
                                     f"which cameras.{path.suffix[1:] or 'txt'} lacks")
        model, w, h, params = intr[cam_id]
        K, dist = _colmap_intrinsics(model, params, path)
        cams[name] = Camera(name, w, h, K, dist, quat_to_rot(qvec), tvec)
    out = list(cams.values())
    check_rig(out, path)
    return out


def read_colmap(model_dir: str | Path) -> list[Camera]:
    """Cameras from a COLMAP model folder (cameras/images as .txt or .bin)."""
    d = Path(model_dir)
    if (d / "cameras.bin").is_file() and (d / "images.bin").is_file():
        return _read_colmap_bin(d)
    if (d / "cameras.txt").is_file() and (d / "images.txt").is_file():
        return _read_colmap_txt(d)
    raise CaptureError(d, "no COLMAP model here (need cameras.txt+images.txt "
                          "or cameras.bin+images.bin)")


def _read_colmap_txt(d: Path) -> list[Camera]:
    intr = {}
    cpath = d / "cameras.txt"
    for n, line in enumerate(cpath.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        try:
            intr[int(f[0])] = (f[1], int(f[2]), int(f[3]), [float(x) for x in f[4:]])
        except (ValueError, IndexError):
            raise CaptureError(cpath, f"line {n}: not 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS'") from None
    images = []
    ipath = d / "images.txt"
    lines = [ln for ln in ipath.read_text().splitlines() if not ln.startswith("#")]
    for i in range(0, len(lines), 2):
        f = lines[i].split()
        if not f:
            continue
        try:
            images.append(([float(x) for x in f[1:5]], [float(x) for x in f[5:8]],
                           int(f[8]), f[9]))
        except (ValueError, IndexError):
            raise CaptureError(ipath, f"image entry {i // 2}: not 'IMAGE_ID QW QX QY QZ "
                                      f"TX TY TZ CAMERA_ID NAME'") from None
    return _colmap_assemble(cpath, intr, images, ipath)


def _read_colmap_bin(d: Path) -> list[Camera]:
    cpath, ipath = d / "cameras.bin", d / "images.bin"
    intr = {}
    try:
        buf = cpath.read_bytes()
        (n,), off = struct.unpack_from("<Q", buf, 0), 8
        for _ in range(n):
            cid, mid, w, h = struct.unpack_from("<iiQQ", buf, off)
            off += 24
            if mid not in COLMAP_MODELS:
                raise CaptureError(cpath, f"COLMAP camera model id {mid} is not supported")
            name, npar = COLMAP_MODELS[mid]
            params = struct.unpack_from(f"<{npar}d", buf, off)
            off += 8 * npar
            intr[cid] = (name, w, h, list(params))
        buf = ipath.read_bytes()
        (n,), off = struct.unpack_from("<Q", buf, 0), 8
        images = []
        for _ in range(n):
            vals = struct.unpack_from("<i7di", buf, off)
            off += 4 + 56 + 4
            end = buf.index(b"\0", off)
            img_name = buf[off:end].decode()
            off = end + 1
            (npts,) = struct.unpack_from("<Q", buf, off)
            off += 8 + npts * 24
            images.append((vals[1:5], vals[5:8], vals[8], img_name))
    except (struct.error, ValueError) as exc:
        raise CaptureError(d, f"truncated or malformed COLMAP binary model ({exc})") from None
    return _colmap_assemble(cpath, intr, images, ipath)


def write_colmap(cams: Sequence[Camera], model_dir: str | Path, binary: bool = False) -> None:
    """Write cameras as a COLMAP model (OPENCV model; one image per camera, no points)."""
    d = Path(model_dir)
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, c in enumerate(cams, 1):
        if abs(c.dist[4]) > 0 or abs(c.K[0, 1]) > 0:
            raise ValueError(f"camera '{c.name}': k3 or skew cannot be stored in COLMAP's OPENCV model")
        k1, k2, p1, p2, _ = c.dist
        params = [c.K[0, 0], c.K[1, 1], c.K[0, 2] + 0.5, c.K[1, 2] + 0.5, k1, k2, p1, p2]
        rows.append((i, c, params, rot_to_quat(c.R)))
    if binary:
        cb = [struct.pack("<Q", len(rows))]
        ib = [struct.pack("<Q", len(rows))]
        for i, c, params, q in rows:
            cb.append(struct.pack("<iiQQ", i, COLMAP_IDS["OPENCV"], c.width, c.height))
            cb.append(struct.pack("<8d", *params))
            ib.append(struct.pack("<i7di", i, *q, *c.t, i))
            ib.append(f"{c.name}/000000.png".encode() + b"\0")
            ib.append(struct.pack("<Q", 0))
        (d / "cameras.bin").write_bytes(b"".join(cb))
        (d / "images.bin").write_bytes(b"".join(ib))
    else:
        ct = ["# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"]
        it = ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
        for i, c, params, q in rows:
            ct.append(f"{i} OPENCV {c.width} {c.height} " + " ".join(repr(float(x)) for x in params))
            it.append(f"{i} " + " ".join(repr(float(x)) for x in (*q, *c.t)) + f" {i} {c.name}/000000.png")
            it.append("")
        (d / "cameras.txt").write_text("\n".join(ct) + "\n")
        (d / "images.txt").write_text("\n".join(it) + "\n")


# ----------------------------------------------------------------------------- OpenCV YAML

def _fs_mat(node) -> np.ndarray | None:
    if node is None or node.empty():
        return None
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    m = node.mat()
    return None if m is None else np.asarray(m, dtype=np.float64)


def _fs_int(node) -> int | None:
    if node is None or node.empty():
        return None
    return int(node.real())


def _fs_rotation(rot, rvec, path: Path, name: str) -> np.ndarray:
    import cv2
    if rot is not None and rot.size == 9:
        return rot.reshape(3, 3)
    if rvec is not None and rvec.size == 3:
        return cv2.Rodrigues(rvec.reshape(3, 1))[0]
    if rot is not None and rot.size == 3:  # EasyMocap's R_<name> is a Rodrigues vector
        return cv2.Rodrigues(rot.reshape(3, 1))[0]
    raise CaptureError(path, f"camera '{name}': no rotation (need R as 3x3, or rvec)")


def read_opencv_yaml(intri: str | Path, extri: str | Path | None = None) -> list[Camera]:
    """Cameras from OpenCV FileStorage YAML.

    Two layouts: a ``cameras`` sequence of maps (name, width, height, K, dist, R or rvec,
    t), or EasyMocap's ``names`` list with ``K_<n>``, ``dist_<n>``, ``R_<n>`` (Rodrigues)
    or ``Rot_<n>`` (3x3), ``T_<n>``, optional ``W_<n>``/``H_<n>``, where the extrinsics may
    sit in a second file. Width and height of 0 mean "take them from the images".
    """
    import cv2
    ipath = Path(intri)
    epath = Path(extri) if extri else ipath
    fs_i = _open_storage(ipath)
    fs_e = fs_i if extri is None else _open_storage(epath)
    try:
        return _yaml_cameras(fs_i, fs_e, ipath, epath)
    except cv2.error as exc:          # a node of the wrong kind (a number where a list goes)
        raise CaptureError(ipath if fs_e is fs_i else f"{ipath} / {epath}",
                           f"malformed OpenCV FileStorage ({_cv_reason(exc)})") from None


def _cv_reason(exc: BaseException) -> str:
    """The user's part of an OpenCV error: the parser's 'file(line): fault', or what an
    assertion wanted, without OpenCV's source paths."""
    import re
    text = str(exc)
    m = re.search(r"\(-\d+:([^)]*)\)\s*(.*?) in function '(.*)'", text, re.S)
    if m:
        kind, what, where = m.groups()
        return where.strip() if kind.startswith("Parsing") else \
            f"a value of the wrong kind: {what.strip()} failed"
    return text.strip().splitlines()[-1] if text.strip() else type(exc).__name__


def _open_storage(path: Path):
    """An OpenCV FileStorage for reading, or CaptureError: missing, empty or not YAML/XML."""
    import cv2
    if not path.is_file():
        raise CaptureError(path, "file is missing")
    if path.stat().st_size == 0:
        raise CaptureError(path, "file is empty")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:       # OpenCV's parser raises on bad syntax
        cause = exc.__cause__ or exc.__context__ or exc
        raise CaptureError(path, f"not readable as OpenCV FileStorage "
                                 f"({_cv_reason(cause)})") from None
    if not fs.isOpened():
        raise CaptureError(path, "not readable as OpenCV FileStorage")
    return fs


def _yaml_cameras(fs_i, fs_e, ipath: Path, epath: Path) -> list[Camera]:
    """The cameras of read_opencv_yaml's two layouts, from opened storages."""
    cams = []
    seq = fs_i.getNode("cameras")
    if not seq.empty() and seq.isSeq():
        for i in range(seq.size()):
            n = seq.at(i)
            name = n.getNode("name").string() or f"cam{i:02d}"
            K, t = _fs_mat(n.getNode("K")), _fs_mat(n.getNode("t"))
            if K is None or t is None:
                raise CaptureError(ipath, f"camera '{name}': needs K and t")
            dist = _fs_mat(n.getNode("dist"))
            R = _fs_rotation(_fs_mat(n.getNode("R")), _fs_mat(n.getNode("rvec")), ipath, name)
            cams.append(Camera(name, _fs_int(n.getNode("width")) or 0,
                               _fs_int(n.getNode("height")) or 0, K,
                               np.zeros(5) if dist is None else dist, R, t))
    else:
        names_node = fs_i.getNode("names")
        if names_node.empty():
            raise CaptureError(ipath, "no 'cameras' sequence and no 'names' list")
        names = [names_node.at(i).string() for i in range(names_node.size())]
        for name in names:
            K = _fs_mat(fs_i.getNode(f"K_{name}"))
            t = _fs_mat(fs_e.getNode(f"T_{name}"))
            if K is None:
                raise CaptureError(ipath, f"camera '{name}': no K_{name}")
            if t is None:
                raise CaptureError(epath, f"camera '{name}': no T_{name}")
            dist = _fs_mat(fs_i.getNode(f"dist_{name}"))
            R = _fs_rotation(_fs_mat(fs_e.getNode(f"Rot_{name}")),
                             _fs_mat(fs_e.getNode(f"R_{name}")), epath, name)
            cams.append(Camera(name, _fs_int(fs_i.getNode(f"W_{name}")) or 0,
                               _fs_int(fs_i.getNode(f"H_{name}")) or 0, K,
                               np.zeros(5) if dist is None else dist, R, t))
    for c in cams:  # sizes may come from the images later; check everything else now
        if c.width == 0 and c.height == 0:
            c.width = c.height = 1
            check_camera(c, ipath)
            c.width = c.height = 0
        else:
            check_camera(c, ipath)
    if len({c.name for c in cams}) != len(cams):
        dup = next(n for n in (c.name for c in cams) if [c.name for c in cams].count(n) > 1)
        raise CaptureError(ipath, f"duplicate camera name '{dup}'")
    return cams


def write_opencv_yaml(cams: Sequence[Camera], path: str | Path) -> None:
    """Write cameras in EasyMocap's one-file layout (names, K_, dist_, Rot_, T_, W_, H_)."""
    import cv2
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in cams:
        fs.write("", c.name)
    fs.endWriteStruct()
    for c in cams:
        fs.write(f"K_{c.name}", c.K)
        fs.write(f"dist_{c.name}", c.dist.reshape(1, 5))
        fs.write(f"Rot_{c.name}", c.R)
        fs.write(f"T_{c.name}", c.t.reshape(3, 1))
        fs.write(f"W_{c.name}", int(c.width))
        fs.write(f"H_{c.name}", int(c.height))
    fs.release()


def look_at(name: str, eye: np.ndarray, target: np.ndarray, up: np.ndarray, width: int,
            height: int, focal: float, dist: Sequence[float] = (0, 0, 0, 0, 0)) -> Camera:
    """A camera at ``eye`` looking at ``target`` with image-up along ``up``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # +x right in the image when +y points down
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])
    return Camera(name, width, height, K, np.asarray(dist, dtype=np.float64), R, -R @ eye)
