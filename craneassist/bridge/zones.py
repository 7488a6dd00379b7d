"""Keep-out volumes of the geo-fence: axis-aligned boxes (also read from a URDF's fixed root
link) and vertical cylinders, each with its signed distance and gradient, world frame [m]."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import as_vector


@dataclass(frozen=True)
class Box:
    """Axis-aligned box keep-out volume, world frame [m]."""

    name: str
    min: np.ndarray
    max: np.ndarray

    def __post_init__(self) -> None:
        lo = as_vector(self.min, 3, f"keepout {self.name!r} min")
        hi = as_vector(self.max, 3, f"keepout {self.name!r} max")
        if np.any(hi <= lo):
            raise InvalidInput(
                f"keepout {self.name!r}: max {hi.tolist()} must exceed min {lo.tolist()}"
            )
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)

    def signed_distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance [m] (negative inside) and its unit gradient (3,)."""
        c = 0.5 * (self.min + self.max)
        half = 0.5 * (self.max - self.min)
        d = p - c
        qv = np.abs(d) - half
        outside = np.maximum(qv, 0.0)
        n = float(np.linalg.norm(outside))
        if n > 0.0:
            return n, np.sign(d) * outside / n
        i = int(np.argmax(qv))
        g = np.zeros(3)
        g[i] = 1.0 if d[i] >= 0.0 else -1.0
        return float(qv[i]), g


def urdf_box(
    name: str, link: str = "forwarder", index: int = 1, urdf: str | Path | None = None
) -> Box:
    """The ``index``-th (1-based) ``<collision>`` box of the URDF's root ``link`` as a keep-out
    :class:`Box`, world frame [m] (the root link is fixed at the world origin, as PyBullet
    loads it). ``urdf`` None: the bundled crane, so a zone like the cab is never written twice.
    """
    import xml.etree.ElementTree as ET

    if urdf is None:
        from craneassist.kinematics.crane_model import CraneModel

        urdf = CraneModel.default().urdf_path
    if isinstance(index, bool) or not isinstance(index, int) or index < 1:
        raise InvalidInput(f"box must be a 1-based index, got {index!r}")
    try:
        root = ET.parse(str(urdf)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InvalidInput(f"cannot read URDF {urdf}: {exc}") from None
    children = {j.find("child").get("link") for j in root.iter("joint")}
    links = {ln.get("name"): ln for ln in root.iter("link")}
    if link not in links:
        raise InvalidInput(f"URDF {urdf} has no link {link!r}; links: {sorted(links)}")
    if link in children:
        raise InvalidInput(
            f"link {link!r} moves with a joint: only the fixed root link gives a keep-out box"
        )
    boxes = []
    for col in links[link].iter("collision"):
        geom = col.find("geometry/box")
        if geom is None:
            continue
        origin = col.find("origin")
        xyz = np.array(
            [
                float(v)
                for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()
            ]
        )
        rpy = (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()
        if any(float(v) != 0.0 for v in rpy):
            continue  # a rotated box is no axis-aligned keep-out volume
        size = np.array([float(v) for v in geom.get("size").split()])
        boxes.append((xyz - size / 2, xyz + size / 2))
    if not (index <= len(boxes)):
        raise InvalidInput(
            f"link {link!r} has {len(boxes)} axis-aligned collision boxes, asked for #{index}"
        )
    lo, hi = boxes[index - 1]
    return Box(name, lo, hi)


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder keep-out volume: centre (x, y) [m], radius [m], z range [m]."""

    name: str
    center: np.ndarray
    radius: float
    z: np.ndarray

    def __post_init__(self) -> None:
        c = as_vector(self.center, 2, f"keepout {self.name!r} center")
        z = as_vector(self.z, 2, f"keepout {self.name!r} z")
        r = float(self.radius)
        if not (math.isfinite(r) and r > 0.0):
            raise InvalidInput(f"keepout {self.name!r}: radius must be > 0 m, got {self.radius!r}")
        if z[1] <= z[0]:
            raise InvalidInput(
                f"keepout {self.name!r}: z must be [low, high] with low < high, got {z.tolist()}"
            )
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "radius", r)

    def signed_distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance [m] (negative inside) and its unit gradient (3,)."""
        dxy = p[:2] - self.center
        rho = float(np.hypot(dxy[0], dxy[1]))
        radial = rho - self.radius
        zc = 0.5 * (self.z[0] + self.z[1])
        vert = abs(p[2] - zc) - 0.5 * (self.z[1] - self.z[0])
        er = dxy / rho if rho > 1e-12 else np.array([1.0, 0.0])
        ez = 1.0 if p[2] >= zc else -1.0
        if radial > 0.0 or vert > 0.0:
            a, b = max(radial, 0.0), max(vert, 0.0)
            n = math.hypot(a, b)
            return n, np.array([er[0] * a / n, er[1] * a / n, ez * b / n])
        if radial >= vert:
            return radial, np.array([er[0], er[1], 0.0])
        return vert, np.array([0.0, 0.0, ez])


KeepOut = Box | Cylinder
