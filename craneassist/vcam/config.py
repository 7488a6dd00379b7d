"""Every number of the virtual camera, with the paper's values as defaults."""

from __future__ import annotations

from dataclasses import dataclass

from craneassist.errors import InvalidInput


@dataclass(frozen=True)
class VcamConfig:
    """The orthographic, straight-down virtual camera on the grapple.

    The image side follows a linear law in the camera height ``z`` above the pile frame,
    clamped outside ``[h_near, h_far]``::

        s(z) = s_near + (s_far - s_near) * clip((z - h_near) / (h_far - h_near), 0, 1)

    Depth channel: ``clip((z - surface height) / depth_max, 0, 1)``, i.e. the distance from
    the camera plane a real straight-down depth camera would read, mapped linearly from
    ``0 .. depth_max`` metres to ``0 .. 1`` (a surface at or above the camera reads 0, one
    farther than ``depth_max`` reads 1). Grey channel: greyscale in ``[0, 1]``, independent
    of the distance.
    """

    resolution: int = 64  # pixels per side of the square image
    s_near: float = 3.0  # image side at height h_near [m]
    s_far: float = 15.0  # image side at height h_far [m]
    h_near: float = 0.0  # camera height above the pile frame where the side is s_near [m]
    h_far: float = 5.0  # camera height above the pile frame where the side is s_far [m]
    depth_max: float = 10.0  # distance from the camera plane that maps to depth 1.0 [m]

    def __post_init__(self) -> None:
        if int(self.resolution) != self.resolution or self.resolution < 2:
            raise InvalidInput(f"resolution must be an integer >= 2, got {self.resolution!r}")
        for name in ("s_near", "s_far", "depth_max"):
            v = getattr(self, name)
            if not (v > 0 and v < float("inf")):
                raise InvalidInput(f"{name} must be positive and finite, got {v!r}")
        if not (self.h_far > self.h_near) or not all(
            abs(v) < float("inf") for v in (self.h_near, self.h_far)
        ):
            raise InvalidInput(
                f"need finite h_far > h_near, got h_near={self.h_near!r}, h_far={self.h_far!r}"
            )

    def side(self, z: float) -> float:
        """Image side [m] at camera height ``z`` [m] above the pile frame.

        ``VirtualCamera.render`` evaluates this same expression inline, with the constants
        taken out once (it saves a call per frame); change both together. A subclass that
        overrides this method is called instead.
        """
        t = (z - self.h_near) / (self.h_far - self.h_near)
        t = min(max(t, 0.0), 1.0)
        return self.s_near + (self.s_far - self.s_near) * t
