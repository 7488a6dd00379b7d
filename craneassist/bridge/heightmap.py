r"""The terrain under the crane as the fence sees it: a heightfield patch on flat ground.

A :class:`HeightMap` is a square grid of heights [m] in its own frame (x, y horizontal with
the patch centred at the origin, rows along y, columns along x; each cell split into two
triangles along its (x+, y-) to (x-, y+) diagonal, as Bullet's heightfield and
:class:`craneassist.sim.terrain.Terrain` do), placed at world ``origin`` turned by ``yaw``
about z. Outside the patch the ground is flat at the patch's rim, ``origin[2]`` (the
simulator's apron; the plane further out lies lower, so the rim is an upper bound there).
:meth:`HeightMap.flat` is level ground at one height.

The fence keeps a body of radius R clear of the ground under its whole footprint, so it
needs an upper bound of the terrain over a disc, :meth:`HeightMap.envelope`:

.. math::  \bar z_R(p) = \max\Big(z_{rim}\,[D(p, R) \not\subset \text{patch}],\;
           \max_v \big(z_v - \Lambda\, (|p - v| - R - c\sqrt 2)_+\big)\Big)

over the grid vertices v (heights :math:`z_v`), with c the cell size and Λ the steepest
slope of the patch. It bounds the terrain over the disc D(p, R) from above: a point of
the disc lies on a triangle whose vertices are within :math:`R + c\sqrt 2` of p, and the
terrain on a triangle is at most its highest vertex. The cones (slope Λ) make it
Lipschitz and give it a gradient that rises as a body nears a hill, so a barrier on it
slows a body's approach into rising ground as well as its descent.

On the wire (key ``terrain``) a height map is JSON: ``{"stamp", "origin": [x, y, z],
"yaw", "size", "heights": [[...], ...]}`` (n rows of n numbers, 3 <= n <= 40) or, for level
ground, ``{"stamp", "flat": z}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput

#: Largest grid side accepted (40 x 40 heights fit in a 16 KB message).
MAX_GRID = 40


@dataclass(frozen=True, eq=False)
class HeightMap:
    """A heightfield patch on flat ground at its rim height (see the module docstring).

    Attributes:
        heights: (n, n) heights [m] relative to the rim, row index along y; None: flat.
        size: side of the square patch [m].
        origin: world position of the patch centre at rim height [m].
        yaw: turn of the patch frame about the world z axis [rad].
    """

    heights: np.ndarray | None
    size: float = 1.0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        o = np.asarray(self.origin, dtype=float).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise InvalidInput(f"terrain origin must be 3 finite numbers [m], got {self.origin!r}")
        if not math.isfinite(self.yaw):
            raise InvalidInput(f"terrain yaw must be finite, got {self.yaw!r}")
        object.__setattr__(self, "origin", tuple(float(v) for v in o))
        object.__setattr__(self, "yaw", float(self.yaw))
        if self.heights is None:
            return
        h = np.array(self.heights, dtype=float)
        if h.ndim != 2 or h.shape[0] != h.shape[1] or not 3 <= h.shape[0] <= MAX_GRID:
            raise InvalidInput(
                f"terrain heights must be a square grid of 3..{MAX_GRID} per side, got {h.shape}"
            )
        if not np.all(np.isfinite(h)) or np.abs(h).max() > 1e3:
            raise InvalidInput("terrain heights must be finite and within +-1000 m")
        if not (math.isfinite(self.size) and 0.0 < self.size <= 1e3):
            raise InvalidInput(f"terrain size must be in (0, 1000] m, got {self.size!r}")
        h.setflags(write=False)
        object.__setattr__(self, "heights", h)
        object.__setattr__(self, "size", float(self.size))
        n = h.shape[0]
        c = self.size / (n - 1)
        s = (np.arange(n) * c) - self.size / 2
        gx, gy = np.meshgrid(s, s)  # columns along x, rows along y
        object.__setattr__(self, "_cell", c)
        object.__setattr__(self, "_verts", np.stack([gx.ravel(), gy.ravel()], axis=1))
        object.__setattr__(self, "_vz", h.ravel() + self.origin[2])
        # steepest triangle: its gradient has components of at most the steepest edge along
        # x and along y
        dx = np.abs(np.diff(h, axis=1)).max() / c
        dy = np.abs(np.diff(h, axis=0)).max() / c
        #: the patch's steepest slope Λ [m/m], an upper bound
        object.__setattr__(self, "slope", float(math.hypot(dx, dy)))

    @classmethod
    def flat(cls, z: float = 0.0) -> HeightMap:
        """Level ground at height ``z`` [m]."""
        return cls(None, origin=(0.0, 0.0, float(z)))

    @property
    def is_flat(self) -> bool:
        return self.heights is None

    @property
    def rim(self) -> float:
        """Height of the ground outside the patch [m]."""
        return self.origin[2]

    # -- frames ----------------------------------------------------------------------------
    def to_local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) [m] in the patch frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = np.asarray(x, dtype=float) - self.origin[0]
        dy = np.asarray(y, dtype=float) - self.origin[1]
        return c * dx + s * dy, -s * dx + c * dy

    # -- the terrain itself ------------------------------------------------------------------
    def height(self, x, y) -> np.ndarray:
        """Ground height [m] at world (x, y) (arrays of one shape, or numbers)."""
        if self.heights is None:
            return np.full(np.shape(np.asarray(x, dtype=float)), self.rim)
        u, v = self.to_local(x, y)
        h, n = self.heights, self.heights.shape[0]
        fx = (u / self.size + 0.5) * (n - 1)
        fy = (v / self.size + 0.5) * (n - 1)
        inside = (fx >= 0) & (fx <= n - 1) & (fy >= 0) & (fy <= n - 1)
        fxc, fyc = np.clip(fx, 0, n - 1), np.clip(fy, 0, n - 1)
        j0 = np.minimum(np.floor(fxc).astype(int), n - 2)
        i0 = np.minimum(np.floor(fyc).astype(int), n - 2)
        tx, ty = fxc - j0, fyc - i0
        h00, h10 = h[i0, j0], h[i0, j0 + 1]
        h01, h11 = h[i0 + 1, j0], h[i0 + 1, j0 + 1]
        lower = h00 + tx * (h10 - h00) + ty * (h01 - h00)
        upper = h11 + (1 - tx) * (h01 - h11) + (1 - ty) * (h10 - h11)
        return np.where(inside, np.where(tx + ty <= 1.0, lower, upper), 0.0) + self.rim

    def highest_under(self, x, y, radius, rings: int = 3) -> np.ndarray:
        """The highest ground [m] found under the disc of ``radius`` [m] (a number, or one
        per point) around world (x, y)
        by sampling it (centre and ``rings`` rings of 12 points): a close lower bound of the
        disc's maximum, for checking clearances, not for the barrier."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        if self.heights is None:
            return np.full(x.shape, self.rim)
        ang = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
        k = np.arange(1, rings + 1) / rings
        r = (
            np.broadcast_to(np.asarray(radius, dtype=float), x.shape)[:, None, None]
            * k[None, :, None]
        )
        xs = np.concatenate(
            [x[:, None], (x[:, None, None] + r * np.cos(ang)).reshape(len(x), -1)], 1
        )
        ys = np.concatenate(
            [y[:, None], (y[:, None, None] + r * np.sin(ang)).reshape(len(y), -1)], 1
        )
        return self.height(xs, ys).max(axis=1)

    # -- the barrier's bound ---------------------------------------------------------------------
    def envelope(self, x, y, radius) -> tuple[np.ndarray, np.ndarray]:
        """Upper bound of the ground over discs of ``radius`` [m] around world points (x, y)
        (arrays of one shape (m,); ``radius`` a number or (m,)), and its gradient d/d(x, y)
        (m, 2), world frame; see the module docstring."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        r = np.broadcast_to(np.asarray(radius, dtype=float), x.shape)
        if self.heights is None:
            return np.full(x.shape, self.rim), np.zeros((x.size, 2))
        u, v = self.to_local(x, y)
        half = self.size / 2
        reach = r + self._cell * math.sqrt(2.0)
        du = u[:, None] - self._verts[None, :, 0]
        dv = v[:, None] - self._verts[None, :, 1]
        dist = np.sqrt(du * du + dv * dv)
        over = dist - reach[:, None]
        cone = self._vz[None, :] - self.slope * np.maximum(over, 0.0)
        k = np.argmax(cone, axis=1)
        rows = np.arange(x.size)
        zbar = cone[rows, k]
        # gradient of the winning cone, in the patch frame, then turned to the world
        d = dist[rows, k]
        active = (over[rows, k] > 0.0) & (d > 1e-12)
        gu = np.where(active, -self.slope * du[rows, k] / np.maximum(d, 1e-12), 0.0)
        gv = np.where(active, -self.slope * dv[rows, k] / np.maximum(d, 1e-12), 0.0)
        outside = (np.abs(u) > half - r) | (np.abs(v) > half - r)
        rim_wins = outside & (self.rim >= zbar)
        zbar = np.where(rim_wins, self.rim, zbar)
        gu, gv = np.where(rim_wins, 0.0, gu), np.where(rim_wins, 0.0, gv)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        grad = np.stack([c * gu - s * gv, s * gu + c * gv], axis=1)
        return zbar, grad

    # -- the wire --------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{"origin", "yaw", "size", "heights"}`` or ``{"flat": z}``."""
        if self.heights is None:
            return {"flat": self.rim}
        return {
            "origin": list(self.origin),
            "yaw": self.yaw,
            "size": self.size,
            "heights": [[round(float(v), 5) for v in row] for row in self.heights],
        }

    @classmethod
    def from_dict(cls, d: Any) -> HeightMap:
        """Strictly decode :meth:`to_dict`'s form; :class:`InvalidInput` says what was wrong."""
        if not isinstance(d, dict):
            raise InvalidInput(f"terrain must be a JSON object, got {type(d).__name__}")

        def number(v: Any, what: str) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidInput(f"terrain {what} must be a number, got {v!r:.60}")
            if type(v) is int and abs(v) > 1e6:  # compared before float(): no overflow
                raise InvalidInput(f"terrain {what} out of range")
            f = float(v)
            if not math.isfinite(f) or abs(f) > 1e6:
                raise InvalidInput(f"terrain {what} must be finite and within +-1e6")
            return f

        if "flat" in d:
            return cls.flat(number(d["flat"], "flat"))
        for key in ("origin", "yaw", "size", "heights"):
            if key not in d:
                raise InvalidInput(f"terrain lacks field {key!r}")
        o, rows = d["origin"], d["heights"]
        if not isinstance(o, list) or len(o) != 3:
            raise InvalidInput("terrain origin must be a list of 3 numbers")
        if not isinstance(rows, list) or not 3 <= len(rows) <= MAX_GRID:
            raise InvalidInput(f"terrain heights must be 3..{MAX_GRID} rows")
        n = len(rows)
        grid = []
        for row in rows:
            if not isinstance(row, list) or len(row) != n:
                raise InvalidInput(f"terrain heights must be {n} rows of {n} numbers")
            grid.append([number(v, "height") for v in row])
        return cls(
            np.array(grid),
            number(d["size"], "size"),
            tuple(number(v, "origin") for v in o),
            number(d["yaw"], "yaw"),
        )
