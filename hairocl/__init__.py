"""hairocl: video-based modeling of dynamic hair on OpenCL.

capture -> maps -> volume -> strands -> outputs; see DESIGN.md and ALGORITHM.md.
"""

from __future__ import annotations

from .cameras import Camera, read_cameras_json, read_colmap, read_opencv_yaml
from .capture import Capture, CaptureError, load_capture
from .config import Config
from .device import (DeviceMemoryError, KernelBuildError, choose_device, get_runtime,
                     list_devices)
from . import synth
from .orientation import OrientationMaps, orientation_maps
from .pyramid import build_pyramid
from .segment import segment
from .volume import Volume, carve
from .roots import Roots, roots
from .strands import Strands, load_strands
from .reconstruct import reconstruct
from .evaluate import evaluate

__version__ = "0.1.0"

__all__ = [
    "Camera", "Capture", "CaptureError", "Config", "DeviceMemoryError", "KernelBuildError",
    "choose_device", "get_runtime", "list_devices", "load_capture", "read_cameras_json",
    "read_colmap", "read_opencv_yaml", "synth", "__version__",
    "OrientationMaps", "orientation_maps", "build_pyramid", "segment", "Volume", "carve",
    "Roots", "roots", "Strands", "load_strands", "reconstruct", "evaluate",
]
