"""The capture contract: load and validate a capture folder (DESIGN.md, Capture on disk).

Everything is checked before any work starts, and a fault is one ``CaptureError`` that
names the file and what is wrong with it. Images are read lazily, one at a time.
Internally lengths are metres: a capture in "cm" or "mm" is scaled on the way in.
"""

from __future__ import annotations

import re
import sys
import threading
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cameras import Camera, check_camera, read_cameras_json, read_colmap, read_opencv_yaml
from .errors import CaptureError
from .io import check_image_file, read_image

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
FRAME_RE = re.compile(r"^(\d{6})\.(png|jpg|jpeg|exr)$", re.IGNORECASE)
__all__ = ["Capture", "CaptureError", "load_capture", "axis_vector"]


def axis_vector(spec: str | list, path: Path, key: str) -> np.ndarray:
    """A unit vector from '+z', '-y', … or a 3-list."""
    if isinstance(spec, str):
        m = re.fullmatch(r"([+-]?)([xyz])", spec.strip().lower())
        if not m:
            raise CaptureError(path, f"{key} = '{spec}' is not an axis like '+z' or '-y'")
        v = np.zeros(3)
        v["xyz".index(m.group(2))] = -1.0 if m.group(1) == "-" else 1.0
        return v
    v = np.asarray(spec, dtype=np.float64).ravel()
    if v.size != 3 or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise CaptureError(path, f"{key} must be an axis or a non-zero 3-vector")
    return v / np.linalg.norm(v)


CAPTURE_KEYS = {"name", "units", "up", "up_axis", "fps", "frames", "scalp", "scalp_kind", "face",
                "scalp_centre", "scalp_center", "chroma", "cameras", "extrinsics"}
WHOLE_HEAD_BALANCE = 0.2   # downward / upward facing projected area above which a mesh is a head


def is_whole_head(mesh, up: np.ndarray) -> bool:
    """Whether a scalp mesh is a whole head (or bust, or body) rather than the scalp alone:
    a closed surface faces down as much as up (the chin, the jaw, under the ears); a scalp
    cap hardly faces down at all."""
    n = np.asarray(mesh.face_normals) @ (np.asarray(up, float) / np.linalg.norm(up))
    a = np.asarray(mesh.area_faces)
    upward = float(np.sum(np.clip(n, 0, None) * a))
    downward = float(np.sum(np.clip(-n, 0, None) * a))
    return upward > 0 and downward / upward > WHOLE_HEAD_BALANCE


class VideoSource:
    """Exact frame access to one synchronized video: frame k is the k-th decoded frame.

    Container seeking is not frame-exact for every codec, so frames are decoded forward
    from the current position (reopening to go back); sequential access costs nothing.
    """

    def __init__(self, path: Path):
        self.path = path
        self._cap = None
        self._next = 0
        self._lock = threading.Lock()

    def _open(self):
        import cv2
        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise CaptureError(self.path, "unreadable video")
        self._next = 0

    def info(self) -> tuple[int, int, int]:
        """(frame count, width, height), counting frames by decoding when needed."""
        import cv2
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise CaptureError(self.path, "unreadable video")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n = 0
        while cap.grab():
            n += 1
        cap.release()
        return n, w, h

    def read(self, k: int) -> np.ndarray:
        import cv2
        with self._lock:
            if self._cap is None or k < self._next:
                self._open()
            while self._next < k:
                if not self._cap.grab():
                    raise CaptureError(self.path, f"video ends before frame {k}")
                self._next += 1
            ok, img = self._cap.read()
            if not ok:
                raise CaptureError(self.path, f"video ends before frame {k}")
            self._next += 1
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass
class Capture:
    """A validated capture: cameras, frame list, image access, scalp mesh, ground truth."""

    path: Path
    name: str
    cameras: list[Camera]
    frames: list[int]
    fps: float
    up: np.ndarray
    units: str
    scalp: "object"  # trimesh.Trimesh, in metres
    scalp_path: Path
    scalp_kind: str = "scalp"
    face: np.ndarray | None = None
    scalp_centre: np.ndarray | None = None
    chroma: dict = field(default_factory=dict)
    image_paths: list[list[Path]] | None = None
    videos: list[VideoSource] | None = None
    mask_paths: list[list[Path]] | None = None
    groundtruth_path: Path | None = None
    settings: dict = field(default_factory=dict)

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def camera_index(self, camera: int | str) -> int:
        if isinstance(camera, str):
            for i, c in enumerate(self.cameras):
                if c.name == camera:
                    return i
            raise KeyError(f"no camera named '{camera}'")
        return int(camera)

    def image_path(self, camera: int | str, k: int) -> Path | None:
        """The file of camera's k-th frame (k counts from 0), or None for videos."""
        return None if self.image_paths is None else self.image_paths[self.camera_index(camera)][k]

    def image(self, camera: int | str, k: int) -> np.ndarray:
        """Camera's k-th frame (k counts from 0 over ``frames``), as stored (RGB order)."""
        j = self.camera_index(camera)
        if self.videos is not None:
            img = self.videos[j].read(self.frames[k])
            where = self.videos[j].path
        else:
            where = self.image_paths[j][k]
            img = read_image(where)
        cam = self.cameras[j]
        if img.shape[:2] != (cam.height, cam.width):
            raise CaptureError(where, f"image is {img.shape[1]}x{img.shape[0]}, camera "
                                      f"'{cam.name}' is {cam.width}x{cam.height}")
        return img

    def mask(self, camera: int | str, k: int) -> np.ndarray | None:
        """Given labels (0 background, 1 skin, 2 hair) for camera's k-th frame, if any."""
        if self.mask_paths is None:
            return None
        j = self.camera_index(camera)
        p = self.mask_paths[j][k]
        m = read_image(p)
        if m.ndim == 3:
            m = m[..., 0]
        cam = self.cameras[j]
        if m.shape != (cam.height, cam.width):
            raise CaptureError(p, f"mask is {m.shape[1]}x{m.shape[0]}, camera '{cam.name}' "
                                  f"is {cam.width}x{cam.height}")
        if m.max() > 2:
            raise CaptureError(p, f"mask has label {int(m.max())}; labels are 0, 1, 2")
        return m.astype(np.uint8)

    def groundtruth(self) -> dict | None:
        """Ground-truth arrays of a synthetic capture (``positions`` [S, F, P, 3] metres)."""
        if self.groundtruth_path is None:
            return None
        p = self.groundtruth_path
        try:
            with np.load(p, allow_pickle=False) as z:
                gt = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise CaptureError(p, f"not a readable .npz archive (truncated or damaged: "
                                  f"{type(exc).__name__}: {exc})") from None
        pos = gt.get("positions")
        if pos is None:
            raise CaptureError(p, "has no 'positions' array")
        if pos.ndim != 4 or pos.shape[-1] != 3:
            raise CaptureError(p, f"positions has shape {pos.shape}; expected [strands, frames, "
                                  f"points, 3]")
        if pos.shape[1] != self.n_frames:
            raise CaptureError(p, f"positions has {pos.shape[1]} frames; the capture has "
                                  f"{self.n_frames}")
        if np.isinf(pos).any():
            raise CaptureError(p, "positions holds infinite values (NaN pads, inf does not)")
        return gt

    def _truth_line(self) -> str:
        gt = self.groundtruth()            # opened, so that info finds a damaged file
        if gt is None:
            return "none"
        S, F, P, _ = gt["positions"].shape
        return f"groundtruth/strands.npz: {S} strands of up to {P} points over {F} frames"

    def summary(self) -> str:
        """A human-readable description for ``hairocl info``."""
        src = "videos" if self.videos is not None else "images"
        lines = [f"capture   {self.name}  ({self.path})",
                 f"cameras   {self.n_cameras}: " + ", ".join(
                     f"{c.name} {c.width}x{c.height}" for c in self.cameras[:6])
                 + (" …" if self.n_cameras > 6 else ""),
                 f"frames    {self.n_frames} ({self.frames[0]}..{self.frames[-1]}) at "
                 f"{self.fps:g} fps, from {src}",
                 f"units     {self.units} (internally metres), up {self.up.tolist()}",
                 f"scalp     {self.scalp_path.name}: {len(self.scalp.vertices)} vertices, "
                 f"{len(self.scalp.faces)} faces, {self.scalp_kind}"
                 + (f", face {np.round(self.face, 3).tolist()}" if self.face is not None else ""),
                 f"masks     {'given' if self.mask_paths else 'none (chroma keying)'}",
                 f"truth     {self._truth_line()}"]
        lo, hi = self.scalp.bounds
        lines.append(f"bounds    scalp {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} m")
        return "\n".join(lines)


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise CaptureError(path, "file is missing")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(path, f"not valid TOML ({exc})") from None


def _load_cameras(root: Path, settings: dict, toml_path: Path) -> list[Camera]:
    spec = settings.get("cameras", "cameras.json")
    p = root / spec
    if p.is_dir():
        return read_colmap(p)
    if p.suffix.lower() in (".yml", ".yaml", ".xml"):
        extri = settings.get("extrinsics")
        return read_opencv_yaml(p, root / extri if extri else None)
    if not p.exists():
        raise CaptureError(p, "file is missing (cameras named by capture.toml)")
    return read_cameras_json(p)


def _frame_files(folder: Path) -> dict[int, Path]:
    out = {}
    for f in folder.iterdir():
        m = FRAME_RE.match(f.name)
        if m and f.is_file():
            out[int(m.group(1))] = f
    return out


def _select_frames(spec, available: list[int], toml_path: Path) -> list[int]:
    if spec is None:
        return available
    if isinstance(spec, int):
        if spec < 1:
            raise CaptureError(toml_path, f"frames = {spec}: need at least one frame")
        if spec > len(available):
            raise CaptureError(toml_path, f"frames = {spec}, but only {len(available)} "
                                          f"frames are on disk")
        return available[:spec]
    if isinstance(spec, list) and len(spec) == 2 and all(isinstance(v, int) for v in spec):
        first, last = spec
        if last < first:
            raise CaptureError(toml_path, f"frames = {spec}: last is before first")
        return list(range(first, last + 1))
    raise CaptureError(toml_path, f"frames = {spec!r}: expected a count or [first, last]")


def _scan_images(root: Path, cams: list[Camera], frames_spec, toml_path: Path,
                 sub: str = "images") -> tuple[list[int], list[list[Path]]]:
    base = root / sub
    per_cam = []
    for c in cams:
        folder = base / c.name
        if not folder.is_dir():
            raise CaptureError(folder, f"camera folder is missing (camera '{c.name}')")
        per_cam.append(_frame_files(folder))
    counts = [len(f) for f in per_cam]
    if len(set(counts)) > 1:
        j = int(np.argmin(counts))
        ref = int(np.argmax(counts))
        raise CaptureError(base / cams[j].name,
                           f"frame counts differ between cameras: '{cams[j].name}' has "
                           f"{counts[j]}, '{cams[ref].name}' has {counts[ref]}")
    if counts[0] == 0:
        raise CaptureError(base / cams[0].name, "no frames (expected 000000.png, …)")
    available = sorted(per_cam[0])
    frames = _select_frames(frames_spec, available, toml_path) if sub == "images" else frames_spec
    paths = []
    for c, files in zip(cams, per_cam):
        row = []
        for k in frames:
            if k not in files:
                raise CaptureError(base / c.name / f"{k:06d}.png",
                                   f"frame {k} is missing for camera '{c.name}'")
            row.append(files[k])
        paths.append(row)
    return frames, paths


def _check_sizes(cams: list[Camera], paths: list[list[Path]], what: str) -> None:
    for c, row in zip(cams, paths):
        for p in row:
            w, h = check_image_file(p)
            if c.width == 0 and c.height == 0:  # size from the images (YAML without W_, H_)
                c.width, c.height = w, h
            if (w, h) != (c.width, c.height):
                raise CaptureError(p, f"{what} is {w}x{h}, camera '{c.name}' is "
                                      f"{c.width}x{c.height}")


def _load_scalp(root: Path, settings: dict, toml_path: Path, scale: float):
    import trimesh
    spec = settings.get("scalp")
    if spec is None:
        cands = [root / n for n in ("scalp.obj", "scalp.ply") if (root / n).exists()]
        if not cands:
            raise CaptureError(root / "scalp.obj", "scalp mesh is missing")
        p = cands[0]
    else:
        p = root / spec
    if not p.is_file():
        raise CaptureError(p, "scalp mesh is missing")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise CaptureError(p, f"scalp mesh is unreadable ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise CaptureError(p, "scalp mesh is empty (no faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise CaptureError(p, "scalp mesh has non-finite vertices")
    if scale != 1.0:
        mesh.apply_scale(scale)
    return p, mesh


def _check_scalp_seen(mesh, cams: list[Camera], path: Path) -> None:
    v = np.asarray(mesh.vertices)
    for c in cams:
        if np.any(c.in_view(v)):
            return
    raise CaptureError(path, "scalp mesh is seen by no camera (outside every view)")


def load_capture(path: str | Path) -> Capture:
    """Read and validate a capture folder; raise ``CaptureError`` naming file and fault."""
    root = Path(path)
    if not root.is_dir():
        raise CaptureError(root, "capture folder is missing")
    toml_path = root / "capture.toml"
    s = _read_toml(toml_path)
    unknown = sorted(set(s) - CAPTURE_KEYS)
    if unknown:   # a typo (unit = "mm") must not silently run a millimetre capture as metres
        raise CaptureError(toml_path, f"unknown key{'s' if len(unknown) > 1 else ''} "
                                      f"{', '.join(unknown)} (known: {', '.join(sorted(CAPTURE_KEYS))})")
    units = s.get("units", "m")
    if units not in UNITS:
        raise CaptureError(toml_path, f"units = '{units}': expected one of {', '.join(UNITS)}")
    scale = UNITS[units]
    up = axis_vector(s.get("up", s.get("up_axis", "+z")), toml_path, "up")
    fps = float(s.get("fps", 30.0))
    if not np.isfinite(fps) or fps <= 0:
        raise CaptureError(toml_path, f"fps = {fps}: must be positive")

    cams = _load_cameras(root, s, toml_path)
    if scale != 1.0:
        for c in cams:
            c.t = c.t * scale

    videos = image_paths = None
    if (root / "images").is_dir():
        frames, image_paths = _scan_images(root, cams, s.get("frames"), toml_path)
        _check_sizes(cams, image_paths, "image")
    elif (root / "videos").is_dir():
        videos, counts = [], []
        for c in cams:
            vp = next((root / "videos" / f"{c.name}{ext}" for ext in (".mp4", ".mov", ".avi", ".mkv")
                       if (root / "videos" / f"{c.name}{ext}").is_file()), None)
            if vp is None:
                raise CaptureError(root / "videos" / f"{c.name}.mp4",
                                   f"video is missing (camera '{c.name}')")
            src = VideoSource(vp)
            n, w, h = src.info()
            if c.width == 0 and c.height == 0:
                c.width, c.height = w, h
            if (w, h) != (c.width, c.height):
                raise CaptureError(vp, f"video is {w}x{h}, camera '{c.name}' is "
                                       f"{c.width}x{c.height}")
            if n == 0:
                raise CaptureError(vp, "video has no decodable frames")
            videos.append(src)
            counts.append(n)
        if len(set(counts)) > 1:
            j = int(np.argmin(counts))
            raise CaptureError(videos[j].path, f"frame counts differ between cameras: "
                                               f"{counts[j]} here, {max(counts)} elsewhere")
        frames = _select_frames(s.get("frames"), list(range(counts[0])), toml_path)
        if frames[-1] >= counts[0]:
            raise CaptureError(toml_path, f"frames reach {frames[-1]}, videos have {counts[0]}")
    else:
        raise CaptureError(root / "images", "no images/ or videos/ folder")
    for c in cams:
        check_camera(c, root / s.get("cameras", "cameras.json"))

    mask_paths = None
    if (root / "masks").is_dir():
        _, mask_paths = _scan_images(root, cams, frames, toml_path, sub="masks")
        _check_sizes(cams, mask_paths, "mask")

    scalp_path, scalp = _load_scalp(root, s, toml_path, scale)
    _check_scalp_seen(scalp, cams, scalp_path)
    kind = s.get("scalp_kind", "auto")
    if kind not in ("scalp", "head", "auto"):
        raise CaptureError(toml_path, f"scalp_kind = '{kind}': expected 'scalp', 'head' or "
                                      "'auto'")
    if kind == "auto":    # most users will not know to say that their mesh is a whole head
        kind = "head" if is_whole_head(scalp, up) else "scalp"
    face = axis_vector(s["face"], toml_path, "face") if "face" in s else None
    centre = s.get("scalp_centre", s.get("scalp_center"))
    if centre is not None:
        centre = np.asarray(centre, dtype=np.float64).ravel() * scale
        if centre.size != 3 or not np.all(np.isfinite(centre)):
            raise CaptureError(toml_path, "scalp_centre must be three finite numbers")
    chroma = s.get("chroma", {})
    if not isinstance(chroma, dict):
        raise CaptureError(toml_path, "[chroma] must be a table")
    gt = root / "groundtruth" / "strands.npz"
    return Capture(path=root, name=str(s.get("name", root.name)), cameras=cams, frames=frames,
                   fps=fps, up=up, units=units, scalp=scalp, scalp_path=scalp_path,
                   scalp_kind=kind, face=face, scalp_centre=centre, chroma=chroma,
                   image_paths=image_paths, videos=videos, mask_paths=mask_paths,
                   groundtruth_path=gt if gt.is_file() else None, settings=s)
