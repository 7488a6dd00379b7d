"""The frozen 3D reconstruction a virtual camera reads: a top-down orthographic RGB-D map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.errors import InvalidInput


@dataclass(frozen=True)
class Reconstruction:
    """A top-down map of a pile and its ground, captured once, before any crane is near.

    Pixel convention (as seen from above, x to the right, y up): ``height[i, j]`` is the
    surface height at ``x = x_min + (j + 0.5) * dx``, ``y = y_max - (i + 0.5) * dy`` with
    ``dx = (x_max - x_min) / W`` and ``dy = (y_max - y_min) / H``.

    Attributes:
        height: (H, W) float32 surface height in the pile frame [m].
        grey: (H, W) float32 greyscale in [0, 1].
        extent: (x_min, x_max, y_min, y_max) of the map in the pile frame [m].
        ground: height reported outside the map [m] (ground-level background).
    """

    height: np.ndarray
    grey: np.ndarray
    extent: tuple[float, float, float, float]
    ground: float = 0.0

    def __post_init__(self) -> None:
        h = np.asarray(self.height, dtype=np.float32)
        g = np.asarray(self.grey, dtype=np.float32)
        if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
            raise InvalidInput(
                f"reconstruction height must be a 2-D map of at least 2x2, got {h.shape}"
            )
        if g.shape != h.shape:
            raise InvalidInput(f"reconstruction grey {g.shape} must match height {h.shape}")
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(g))):
            raise InvalidInput("reconstruction maps must be finite")
        try:
            ext = tuple(float(v) for v in self.extent)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"extent must be 4 numbers, got {self.extent!r}") from exc
        if len(ext) != 4 or not all(np.isfinite(ext)):
            raise InvalidInput(f"extent must be 4 finite numbers, got {self.extent!r}")
        if not (ext[1] > ext[0] and ext[3] > ext[2]):
            raise InvalidInput(f"extent must have x_max > x_min and y_max > y_min, got {ext}")
        if not np.isfinite(self.ground):
            raise InvalidInput("ground must be finite")
        h.setflags(write=False)
        g.setflags(write=False)
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "grey", g)
        object.__setattr__(self, "extent", ext)
        object.__setattr__(self, "ground", float(self.ground))

    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape  # type: ignore[return-value]

    @property
    def background_grey(self) -> float:
        """Grey seen outside the map: the median grey of the map's outer ring of pixels.

        The capture looks far beyond the pile, so its border is ground (or the background a
        capture fills in where it saw nothing); extending it keeps the view uniform.
        """
        g = self.grey
        ring = np.concatenate([g[0], g[-1], g[1:-1, 0], g[1:-1, -1]])
        return float(np.median(ring))
