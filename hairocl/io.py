"""Files in and out: images (PNG, JPEG, 16-bit, EXR), atomic writes, deterministic npz.

EXR goes through the OpenEXR package only (OpenCV 5 wheels cannot read or write it);
arrays are made C-contiguous float32 first, as OpenEXR silently scrambles others.
"""

from __future__ import annotations

import io as _io
import os
import struct
import tempfile
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from .errors import CaptureError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr")


# ----------------------------------------------------------------------------- atomic writes

def _umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


TEMP_MARK = ".hairocl-tmp-"   # in every temporary's name: a sweep removes only these
FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp alone gives 0600


def _atomic(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write to a temporary name beside ``path``, then rename: never a partial file."""
    return _atomic(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def write_npz(fh, arrays: Mapping[str, np.ndarray], compresslevel: int = 1) -> None:
    """An .npz archive into a binary file object, whose bytes depend only on the arrays.

    Fixed zip timestamps; members stream, so a large array is never held twice. Level 1
    deflate: float data barely compresses further, and level 6 took 2-3x longer. Level 0
    stores (for caches of large fields, where deflating costs seconds and saves little).
    """
    method = zipfile.ZIP_STORED if compresslevel == 0 else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(fh, "w", compression=method, allowZip64=True) as zf:
        for name in arrays:
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            if method == zipfile.ZIP_DEFLATED:
                info._compresslevel = compresslevel  # ZipInfo members ignore the archive's level
            info.external_attr = 0o644 << 16
            a = np.asarray(arrays[name])  # keeps 0-d arrays 0-d, unlike ascontiguousarray
            with zf.open(info, "w", force_zip64=a.nbytes > (1 << 30)) as member:
                np.lib.format.write_array(member, a if a.flags.c_contiguous else a.copy(order="C"),
                                          allow_pickle=False)


def npz_bytes(arrays: Mapping[str, np.ndarray], compresslevel: int = 1) -> bytes:
    """The bytes of write_npz (small archives)."""
    buf = _io.BytesIO()
    write_npz(buf, arrays, compresslevel)
    return buf.getvalue()


def save_npz(path: str | Path, compresslevel: int = 1, **arrays: np.ndarray) -> Path:
    """Atomic, deterministic ``np.savez_compressed``, streamed to a temporary file."""
    return _atomic(path, lambda fh: write_npz(fh, arrays, compresslevel))


# ----------------------------------------------------------------------------- images

def _png_size(head: bytes, path: Path) -> tuple[int, int]:
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise CaptureError(path, "not a PNG file (bad signature)")
    w, h = struct.unpack(">II", head[16:24])
    return w, h


def _jpeg_size(data: bytes, path: Path) -> tuple[int, int]:
    if data[:2] != b"\xff\xd8":
        raise CaptureError(path, "not a JPEG file (bad signature)")
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
            i += 1 if marker == 0xFF else 2
            continue
        (seg,) = struct.unpack(">H", data[i + 2:i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + seg
    raise CaptureError(path, "JPEG has no frame header (truncated?)")


def _head_tail(path: Path, head: int = 1 << 16, tail: int = 32) -> tuple[bytes, bytes, int]:
    """The first and last bytes of a file and its size, without reading it all."""
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        size = fh.tell()
        fh.seek(0)
        h = fh.read(head)
        fh.seek(max(0, size - tail))
        return h, fh.read(tail), size


def check_image_file(path: str | Path) -> tuple[int, int]:
    """Size (width, height) of an image from its header, refusing truncated files."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        img = read_image(path)
        return img.shape[1], img.shape[0]
    try:
        head, tail, size = _head_tail(path)
    except OSError as exc:
        raise CaptureError(path, f"unreadable ({exc.strerror})") from None
    if size == 0:
        raise CaptureError(path, "empty file")
    if suffix == ".png":
        if size < 24:
            raise CaptureError(path, "truncated PNG")
        dims = _png_size(head[:24], path)
        if b"IEND" not in tail[-16:]:
            raise CaptureError(path, "truncated PNG (no IEND chunk at the end)")
        return dims
    if suffix in (".jpg", ".jpeg"):
        try:
            dims = _jpeg_size(head, path)
        except CaptureError:  # the frame header can sit past large metadata: read it all
            dims = _jpeg_size(path.read_bytes(), path)
        if b"\xff\xd9" not in tail:
            raise CaptureError(path, "truncated JPEG (no end-of-image marker)")
        return dims
    raise CaptureError(path, f"unsupported image type '{suffix}'")


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of an EXR file as float32 arrays (RGB groups split into R, G, B)."""
    import OpenEXR
    path = Path(path)
    try:
        with OpenEXR.File(str(path)) as f:
            chans = {k: np.array(v.pixels) for k, v in f.channels().items()}
    except Exception as exc:  # the OpenEXR binding raises plain Exception subclasses
        raise CaptureError(path, f"unreadable EXR ({exc})") from None
    out: dict[str, np.ndarray] = {}
    for k, v in chans.items():
        if v.ndim == 3:
            for i, c in enumerate(k[: v.shape[2]] if len(k) == v.shape[2] else "RGBA"):
                out[c] = v[..., i].astype(np.float32)
        else:
            out[k] = v.astype(np.float32)
    return out


def write_exr(path: str | Path, channels: Mapping[str, np.ndarray]) -> Path:
    """Write float32 channels to an EXR file, atomically."""
    import OpenEXR
    chans = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}", suffix=".exr", dir=path.parent)
    os.fchmod(fd, FILE_MODE)
    os.close(fd)
    try:
        with OpenEXR.File(header, chans) as f:
            f.write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_image(path: str | Path) -> np.ndarray:
    """An image as stored: uint8/uint16 [H, W] or [H, W, C] in RGB(A) order, or float32."""
    import cv2
    path = Path(path)
    if path.suffix.lower() == ".exr":
        ch = read_exr(path)
        if all(c in ch for c in "RGB"):
            return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
        if not ch:
            raise CaptureError(path, "EXR has no channels")
        return ch["Y"] if "Y" in ch else ch[next(iter(ch))]
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(path, "unreadable image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB(A) or grey uint8/uint16 PNG atomically (bytes depend only on pixels)."""
    import cv2
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA if img.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())


def to_gray_float(image: np.ndarray) -> np.ndarray:
    """Luminance in [0, 1] as float32 from grey, RGB or RGBA of any supported dtype."""
    img = np.asarray(image)
    if img.dtype == np.uint8:
        f = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        f = img.astype(np.float32) / 65535.0
    else:
        f = img.astype(np.float32)
    if f.ndim == 3:
        f = f[..., :3]
        if f.shape[-1] == 3:
            f = f @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        else:
            f = f[..., 0]
    return np.ascontiguousarray(f)


def to_rgb_float(image: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] as float32 from grey, RGB or RGBA of any supported dtype."""
    img = np.asarray(image)
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype, 1.0)
    f = img.astype(np.float32) / np.float32(scale)
    if f.ndim == 2:
        f = np.repeat(f[..., None], 3, axis=-1)
    return np.ascontiguousarray(f[..., :3])
