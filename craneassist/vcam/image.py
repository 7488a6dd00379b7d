"""Colour conversion and PNG output for virtual-camera frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput

# ITU-R BT.601 luma weights (R, G, B); they sum to 1, so a grey colour keeps its level and a
# colour within +-10 % of a grey level per channel stays within +-10 % of it.
GREY_WEIGHTS: tuple[float, float, float] = (0.299, 0.587, 0.114)


def rgb_to_grey(rgb) -> np.ndarray:
    """Greyscale of RGB colours with the BT.601 weights :data:`GREY_WEIGHTS`.

    Args:
        rgb: (..., 3) colours; floats in [0, 1], or uint8 in 0..255 (scaled by 1/255).
            A trailing alpha channel (..., 4) is ignored.

    Returns:
        (...) float32 grey in [0, 1] for inputs in range.

    Raises:
        InvalidInput: the last axis is not 3 or 4 long, or a value is not finite.
    """
    a = np.asarray(rgb)
    if a.ndim < 1 or a.shape[-1] not in (3, 4):
        raise InvalidInput(f"rgb must have a last axis of 3 (or 4 with alpha), got {a.shape}")
    scale = 1.0 / 255.0 if a.dtype == np.uint8 else 1.0
    a = a[..., :3].astype(np.float64) * scale
    if not np.all(np.isfinite(a)):
        raise InvalidInput("rgb must be finite")
    return (a @ np.asarray(GREY_WEIGHTS)).astype(np.float32)


def frames_to_image(frames, scale: int = 4, gap: int = 2) -> np.ndarray:
    """Tile frames into one uint8 picture: depth on the top row, grey below, one column each.

    Args:
        frames: (2, N, N) one frame or (F, 2, N, N) a strip; values in [0, 1] (clipped).
        scale: integer upscaling (nearest) of each frame.
        gap: white pixels between tiles (after scaling).

    Returns:
        (rows, cols) uint8 image. Depth is drawn as is (darker = nearer the camera).
    """
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim == 3:
        f = f[None]
    if f.ndim != 4 or f.shape[1] != 2 or f.shape[0] < 1:
        raise InvalidInput(f"frames must be (2, N, M) or (F, 2, N, M), got {np.shape(frames)}")
    if not np.all(np.isfinite(f)):
        raise InvalidInput("frames must be finite")
    if int(scale) != scale or scale < 1 or int(gap) != gap or gap < 0:
        raise InvalidInput(f"scale must be an integer >= 1 and gap >= 0, got {scale!r}, {gap!r}")
    n_f, _, h, w = f.shape
    tiles = np.clip(f, 0.0, 1.0).repeat(scale, axis=2).repeat(scale, axis=3)
    th, tw = h * scale, w * scale
    img = np.ones((2 * th + 3 * gap, n_f * tw + (n_f + 1) * gap))
    for k in range(n_f):
        x = gap + k * (tw + gap)
        for ch in range(2):
            y = gap + ch * (th + gap)
            img[y : y + th, x : x + tw] = tiles[k, ch]
    return np.round(img * 255).astype(np.uint8)


def save_frames_png(frames, path: str | Path, scale: int = 4, gap: int = 2) -> Path:
    """Save a frame or a strip of frames as a PNG (see :func:`frames_to_image`); returns the path.

    Needs Pillow (it comes with matplotlib, the ``sim`` extra).
    """
    from craneassist.errors import require

    image = require("PIL.Image", "sim")
    path = Path(path)
    image.fromarray(frames_to_image(frames, scale, gap), mode="L").save(path)
    return path
