"""The presets' synthetic captures, made once under a work folder and shared by every bench
module (``python -m bench``, ``bench.ablation``)."""

from __future__ import annotations

import sys
import time
from pathlib import Path


def preset_capture(size: str, work: Path, frames: int | None = None, **spec) -> Path:
    """The preset's synthetic capture under work/ (made once, reused by later runs); spec
    overrides SynthSpec fields (named in the folder's name)."""
    import hairocl
    spec = {k: v for k, v in spec.items() if v is not None}
    name = (f"{size}-f{frames}" if frames else size) + "".join(
        f"-{k.replace('_', '')}{v:g}" for k, v in sorted(spec.items()))
    path = work / name
    if not (path / "capture.toml").is_file():
        t0 = time.perf_counter()
        hairocl.synth.make_capture(path, size, frames=frames, **spec)
        print(f"synth {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return path
