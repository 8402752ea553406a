"""The per-image maps stage: labels and orientation for every image of a capture, on disk.

``OUT/maps/<camera>/<frame:06d>.exr`` (float32 channels theta, variance, confidence) and
``OUT/masks/<camera>/<frame:06d>.png`` (0 background, 1 skin, 2 hair).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .capture import Capture
from .config import Config
from .io import write_exr, write_png
from .orientation import OrientationBank
from .preview import orientation_picture, orientation_sheet
from .segment import capture_segment_config, key_image


def write_maps(capture: Capture, out: str | Path, config: Config | None = None,
               device=None, progress: bool = True) -> Path:
    """Compute and write labels and orientation maps, one frame's views per launch."""
    config = config or Config()
    out = Path(out)
    seg_cfg = capture_segment_config(capture, config)
    bank = OrientationBank(config.orientation, device)
    bar = None
    if progress:
        from .progress import bar as progress_bar
        bar = progress_bar(total=capture.n_cameras * capture.n_frames, desc="maps", unit="img")
    pictures: list = []
    for k in range(capture.n_frames):
        imgs = [capture.image(j, k) for j in range(capture.n_cameras)]
        labels = []
        for j, img in enumerate(imgs):
            m = capture.mask(j, k)
            labels.append(m if m is not None else key_image(img, seg_cfg))
        shapes = {im.shape[:2] for im in imgs}
        groups = [list(range(len(imgs)))] if len(shapes) == 1 else [[j] for j in range(len(imgs))]
        for g in groups:
            maps = bank([imgs[j] for j in g], np.stack([labels[j] for j in g]))
            for i, j in enumerate(g):
                name, frame = capture.cameras[j].name, capture.frames[k]
                if k == 0:
                    pictures.append((orientation_picture(maps.theta[i], maps.confidence[i]),
                                     f"{name} orientation"))
                write_exr(out / "maps" / name / f"{frame:06d}.exr",
                          {"theta": maps.theta[i], "variance": maps.variance[i],
                           "confidence": maps.confidence[i]})
                write_png(out / "masks" / name / f"{frame:06d}.png", labels[j])
                if bar:
                    bar.update()
    if bar:
        bar.close()
    orientation_sheet([p for p, _ in pictures], [n for _, n in pictures],
                      out / "previews" / "orientation_frame0.png", columns=3)
    return out
