"""craneassist.vcam: the virtual orthographic RGB-D camera over a frozen reconstruction.

Imports numpy only (PNG output loads Pillow lazily).
"""

from __future__ import annotations

from craneassist.vcam.camera import VirtualCamera
from craneassist.vcam.config import VcamConfig
from craneassist.vcam.image import GREY_WEIGHTS, frames_to_image, rgb_to_grey, save_frames_png
from craneassist.vcam.reconstruction import Reconstruction

__all__ = [
    "GREY_WEIGHTS",
    "Reconstruction",
    "VcamConfig",
    "VirtualCamera",
    "frames_to_image",
    "rgb_to_grey",
    "save_frames_png",
]
