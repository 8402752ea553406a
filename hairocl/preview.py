"""Pictures of captures and results: contact sheets of the input views, label overlays."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .capture import Capture
from .io import TEMP_MARK, to_rgb_float, write_png

LABEL_COLOURS = np.array([[0, 0, 0], [0.9, 0.7, 0.55], [0.85, 0.25, 0.1]])


def _tile(images: list[np.ndarray], names: list[str], columns: int, tile_w: int) -> np.ndarray:
    import cv2
    h0, w0 = images[0].shape[:2]
    tile_h = int(round(tile_w * h0 / w0))
    rows = math.ceil(len(images) / columns)
    sheet = np.full((rows * tile_h, columns * tile_w, 3), 0.1, dtype=np.float32)
    for i, (img, name) in enumerate(zip(images, names)):
        r, c = divmod(i, columns)
        t = cv2.resize(img, (tile_w, tile_h), interpolation=cv2.INTER_AREA)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_w:(c + 1) * tile_w] = t
    sheet = np.clip(sheet * 255 + 0.5, 0, 255).astype(np.uint8)
    for i, name in enumerate(names):
        r, c = divmod(i, columns)
        cv2.putText(sheet, name, (c * tile_w + 4, r * tile_h + 14), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return sheet


def contact_sheet(capture: Capture, out: str | Path, frame: int = 0, columns: int = 4,
                  tile_width: int = 320, labels: bool = False) -> Path:
    """Every camera's view of one frame in a grid (optionally with its labels beside)."""
    imgs, names = [], []
    for j, cam in enumerate(capture.cameras):
        img = to_rgb_float(capture.image(j, frame))
        if labels:
            m = capture.mask(j, frame)
            if m is not None:
                img = np.concatenate([img, LABEL_COLOURS[m].astype(np.float32)], axis=1)
        imgs.append(img)
        names.append(f"{cam.name}  frame {capture.frames[frame]}")
    sheet = _tile(imgs, names, min(columns, len(imgs)), tile_width * (2 if labels else 1))
    return write_png(out, sheet)


def orientation_picture(theta: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """RGB float [H, W, 3]: hue = strand angle (doubled, so 0 and pi match), value = confidence."""
    import cv2
    c = confidence / max(float(np.percentile(confidence[confidence > 0], 95))
                         if np.any(confidence > 0) else 1.0, 1e-12)
    hsv = np.stack([np.degrees(theta) * 2.0, np.ones_like(theta), np.clip(c, 0, 1)], axis=-1)
    return cv2.cvtColor(hsv.astype(np.float32), cv2.COLOR_HSV2RGB)


def orientation_sheet(images: list[np.ndarray], names: list[str], out: str | Path,
                      columns: int = 4, tile_width: int = 320) -> Path:
    """A grid of orientation pictures (one per view)."""
    return write_png(out, _tile(images, names, min(columns, len(images)), tile_width))


# ----------------------------------------------------------------------------- strands

def _polylines(img: np.ndarray, cam, pts: np.ndarray, counts: np.ndarray,
               colours: np.ndarray, order: np.ndarray | None = None, thickness: int = 1) -> None:
    """Draw each hair's projection into img (uint8 RGB, in place), anti-aliased, subpixel."""
    import cv2
    P = pts.shape[1]
    flat = pts.reshape(-1, 3)
    ok = np.all(np.isfinite(flat), axis=1)
    uv = np.full((len(flat), 2), np.nan)
    if ok.any():
        uv[ok], depth = cam.project(flat[ok], return_depth=True)
        bad = np.zeros(len(flat), bool)
        bad[np.nonzero(ok)[0][depth <= 0]] = True
        uv[bad] = np.nan
    uv = uv.reshape(len(pts), P, 2)
    col = np.round(np.asarray(colours) * 255).astype(int)
    for i in (range(len(pts)) if order is None else order):
        c = uv[i, :counts[i]]
        c = c[np.all(np.isfinite(c), axis=1)]
        if len(c) < 2:
            continue
        cv2.polylines(img, [np.round(c * 16).astype(np.int32)], False, col[i].tolist(),
                      thickness, cv2.LINE_AA, shift=4)


def overlay(image: np.ndarray, cam, pts: np.ndarray, counts: np.ndarray,
            colours: np.ndarray, dim: float = 0.55) -> np.ndarray:
    """uint8 RGB: one frame's strands drawn over a (dimmed) input view."""
    img = np.clip(to_rgb_float(image) * dim * 255 + 0.5, 0, 255).astype(np.uint8)
    _polylines(img, cam, pts, counts, colours)
    return img


def new_view_camera(capture: Capture, turn_deg: float = 90.0):
    """A camera no rig camera is near: the rig's mean view turned about the up axis,
    at the rig's median distance, aimed at the scalp's centre."""
    from .cameras import look_at
    centre = capture.scalp_centre if capture.scalp_centre is not None \
        else np.asarray(capture.scalp.bounding_sphere.primitive.center)
    up = capture.up / np.linalg.norm(capture.up)
    offs = np.array([c.center - centre for c in capture.cameras])
    dist = float(np.median(np.linalg.norm(offs, axis=1)))
    mean = offs.mean(axis=0)
    mean -= up * (mean @ up)
    if np.linalg.norm(mean) < 1e-9:
        mean = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    mean /= np.linalg.norm(mean)
    a = np.radians(turn_deg)
    side = np.cross(up, mean)
    d = np.cos(a) * mean + np.sin(a) * side
    c0 = capture.cameras[0]
    return look_at("new view", centre + dist * d, centre, up, c0.width, c0.height,
                   float(c0.K[0, 0]))


def new_view(capture: Capture, cam, pts: np.ndarray, counts: np.ndarray,
             colours: np.ndarray) -> np.ndarray:
    """uint8 RGB: the scalp (shaded) and the strands, far to near, from a new camera."""
    import cv2
    img = np.full((cam.height, cam.width, 3), 28, np.uint8)
    mesh = capture.scalp
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    uv, depth = cam.project(tri.reshape(-1, 3), return_depth=True)
    uv, depth = uv.reshape(-1, 3, 2), depth.reshape(-1, 3)
    view = cam.center - tri.mean(axis=1)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    shade = np.abs(np.sum(np.asarray(mesh.face_normals) * view, axis=1))
    for f in np.argsort(-depth.mean(axis=1)):
        if np.all(depth[f] > 0):
            g = int(60 + 120 * shade[f])
            cv2.fillConvexPoly(img, np.round(uv[f] * 16).astype(np.int32), (g, g - 8, g - 16),
                               cv2.LINE_AA, shift=4)
    mid = np.nanmean(pts, axis=1)
    z = (mid - cam.center) @ cam.forward
    order = np.argsort(-np.nan_to_num(z, nan=-np.inf))
    _polylines(img, cam, pts, counts, colours, order)
    return img


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2
    cv2.putText(img, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img


def write_previews(strands, capture: Capture, out: str | Path, frames: list[int] | None = None,
                   cameras: list[int] | None = None, animation: str = "mp4",
                   progress: bool = False) -> list[Path]:
    """OUT/previews: strands over the input views and from a new view for chosen frames, and
    an animation over every frame (a view beside the new view); each hair keeps its colour."""
    from .export import hair_colours
    out = Path(out)
    F = strands.n_frames
    frames = sorted({0, F // 2, F - 1}) if frames is None else frames
    cameras = list(range(capture.n_cameras)) if cameras is None else cameras
    col = hair_colours(strands.root_index)
    cnt = strands.point_count
    nums = strands.frames_numbered()
    novel = new_view_camera(capture)
    written = []
    for k in frames:
        pts = strands.positions[:, k]
        views = [overlay(capture.image(j, k), capture.cameras[j], pts, cnt, col).astype(np.float32)
                 / 255 for j in cameras]
        names = [f"{capture.cameras[j].name}  frame {nums[k]}" for j in cameras]
        written.append(write_png(out / f"overlay_{int(nums[k]):06d}.png",
                                 _tile(views, names, min(4, len(views)), 320)))
        nv = _label(new_view(capture, novel, pts, cnt, col), f"new view  frame {nums[k]}")
        written.append(write_png(out / f"newview_{int(nums[k]):06d}.png", nv))
    if animation != "none" and F > 1:
        written.append(_animation(strands, capture, out, cameras[0], novel, col, animation,
                                  progress))
    return written


def _animation(strands, capture: Capture, out: Path, cam: int, novel, col: np.ndarray,
               kind: str, progress: bool) -> Path:
    """strands.mp4 (or .gif): camera cam's view with overlay beside the new view, every frame."""
    import os
    import tempfile
    import cv2
    if kind not in ("mp4", "gif"):
        raise ValueError(f"run.animation = '{kind}': expected mp4, gif or none")
    nums = strands.frames_numbered()
    frames = []
    it = range(strands.n_frames)
    if progress:
        from .progress import bar as progress_bar
        it = progress_bar(it, desc="previews", unit="frame")
    for k in it:
        pts = strands.positions[:, k]
        a = overlay(capture.image(cam, k), capture.cameras[cam], pts, strands.point_count, col)
        b = new_view(capture, novel, pts, strands.point_count, col)
        if b.shape != a.shape:
            b = cv2.resize(b, (a.shape[1], a.shape[0]))
        frames.append(_label(np.concatenate([a, b], axis=1), f"frame {nums[k]}"))
    path = out / f"strands.{kind}"
    out.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}", suffix=f".{kind}", dir=out)
    os.close(fd)
    try:
        if kind == "mp4":
            h, w = frames[0].shape[:2]
            vw = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(strands.fps), (w, h))
            if not vw.isOpened():
                raise OSError(f"{path}: OpenCV cannot write MP4 here (set run.animation = 'gif')")
            for f in frames:
                vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            vw.release()
        else:
            from PIL import Image
            ims = [Image.fromarray(f) for f in frames]
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:],
                        duration=int(1000 / strands.fps), loop=0)
        from .io import FILE_MODE
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
