"""Perlin-noise terrain patches under the piles, and the flat apron around them.

Pile frame: x, y horizontal with the patch centred at the origin, z up. The patch spans
``[-size/2, size/2]`` in x and y. Its heights fade to exactly 0 over the outer
``TerrainConfig.border`` metres, so the rim of every patch lies at z = 0 of the pile
frame, and the relief (max - min over the patch, the rim included) is drawn in
``[relief_min, relief_max]`` with mean ``relief_mean``.

Ground outside the patch: a static *apron*, four flat boxes around the patch whose top
is flush with the rim at z = 0 of the pile frame, out to ``apron_half`` from the pile
centre (default 16 m, so that a pile placed up to 8 m from the slew axis has ground
under every point within the crane's 8 m reach). The apron is built in the pile's own
client when the pile settles (a log end hanging over the patch edge rests on it) and,
optionally, by :func:`craneassist.sim.piles.spawn_pile` in the world.

Grid: ``heights[i, j]`` is the height at ``x = -size/2 + j * size / (grid - 1)``,
``y = -size/2 + i * size / (grid - 1)`` (row index along y, column index along x).
The default 16 x 16 grid (0.33 m cells) is the coarsest that keeps the smooth relief of
a 2-octave, 2-cell Perlin patch; finer grids cost more physics (see the notes and
``craneassist bench sim``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.sim.config import TerrainConfig


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin2d(u: np.ndarray, v: np.ndarray, cells: int, rng: np.random.Generator) -> np.ndarray:
    """Classic 2-D gradient (Perlin) noise on a ``cells x cells`` lattice.

    Args:
        u, v: coordinates in [0, 1] (same shape), scaled to the lattice.
        cells: lattice cells per side (>= 1).
        rng: draws the unit gradients at the (cells + 1)^2 lattice corners.

    Returns:
        noise of the shape of ``u``, roughly in [-0.7, 0.7], 0 at every lattice corner.
    """
    ang = rng.uniform(0.0, 2.0 * np.pi, size=(cells + 1, cells + 1))
    gx, gy = np.cos(ang), np.sin(ang)
    x = np.clip(u, 0.0, 1.0) * cells
    y = np.clip(v, 0.0, 1.0) * cells
    x0 = np.minimum(np.floor(x).astype(int), cells - 1)
    y0 = np.minimum(np.floor(y).astype(int), cells - 1)
    fx, fy = x - x0, y - y0

    def dot(ix: np.ndarray, iy: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        return gx[iy, ix] * dx + gy[iy, ix] * dy

    n00 = dot(x0, y0, fx, fy)
    n10 = dot(x0 + 1, y0, fx - 1.0, fy)
    n01 = dot(x0, y0 + 1, fx, fy - 1.0)
    n11 = dot(x0 + 1, y0 + 1, fx - 1.0, fy - 1.0)
    sx, sy = _fade(fx), _fade(fy)
    nx0 = n00 + sx * (n10 - n00)
    nx1 = n01 + sx * (n11 - n01)
    return nx0 + sy * (nx1 - nx0)


def _border_window(coord: np.ndarray, half: float, border: float) -> np.ndarray:
    """1 inside, smoothstep to 0 over the outer ``border`` metres of ``[-half, half]``."""
    if border <= 0:
        w = np.ones_like(coord)
        w[np.isclose(np.abs(coord), half)] = 0.0
        return w
    t = np.clip((half - np.abs(coord)) / border, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def sample_relief(rng: np.random.Generator, cfg: TerrainConfig) -> float:
    """Draw a patch's elevation difference [m]: ``relief_min + span * Beta(a, b)``.

    ``a = 2`` and ``b`` chosen so the mean is ``relief_mean``; always within
    ``[relief_min, relief_max]``.
    """
    span = cfg.relief_max - cfg.relief_min
    if span <= 0:
        return float(cfg.relief_min)
    m = (cfg.relief_mean - cfg.relief_min) / span
    if not 0.0 < m < 1.0:
        raise InvalidInput(
            f"relief_mean {cfg.relief_mean} must lie strictly between relief_min "
            f"{cfg.relief_min} and relief_max {cfg.relief_max}"
        )
    a = 2.0
    b = a * (1.0 - m) / m
    return float(cfg.relief_min + span * rng.beta(a, b))


def _check_cfg(cfg: TerrainConfig) -> None:
    if cfg.grid < 3:
        raise InvalidInput(f"terrain grid must be at least 3 samples per side, got {cfg.grid}")
    if not (np.isfinite(cfg.size) and cfg.size > 0):
        raise InvalidInput(f"terrain size must be a positive length in metres, got {cfg.size}")
    if not (0 <= cfg.relief_min <= cfg.relief_max):
        raise InvalidInput(
            f"need 0 <= relief_min <= relief_max, got {cfg.relief_min}, {cfg.relief_max}"
        )
    if cfg.octaves < 1 or cfg.base_cells < 1:
        raise InvalidInput(
            f"octaves and base_cells must be >= 1, got {cfg.octaves}, {cfg.base_cells}"
        )
    if not 0 <= cfg.border < cfg.size / 2:
        raise InvalidInput(f"border must be in [0, size/2), got {cfg.border}")


def generate_heights(rng: np.random.Generator, cfg: TerrainConfig | None = None) -> np.ndarray:
    """A (grid, grid) heightmap [m] in the pile frame: Perlin relief, rim at 0.

    The noise (``octaves`` octaves, ``base_cells`` lattice cells at the lowest one, each
    next octave twice the cells and half the amplitude) is faded to 0 over the border and
    scaled so that ``max - min`` equals a relief drawn by :func:`sample_relief`.

    Deterministic given the state of ``rng``.
    """
    cfg = cfg or TerrainConfig()
    _check_cfg(cfg)
    relief = sample_relief(rng, cfg)
    s = np.linspace(0.0, 1.0, cfg.grid)
    u, v = np.meshgrid(s, s)  # u along x (columns), v along y (rows)
    noise = np.zeros_like(u)
    for o in range(cfg.octaves):
        noise += 0.5**o * perlin2d(u, v, cfg.base_cells * 2**o, rng)
    coord = (s - 0.5) * cfg.size
    w = _border_window(coord, cfg.size / 2, cfg.border)
    h = noise * np.outer(w, w)
    span = float(h.max() - h.min())
    if span < 1e-9:  # a degenerate draw (gradients cancel): fall back to one bump
        h = np.outer(w, w)
        span = 1.0
    return h * (relief / span)


@dataclass(frozen=True)
class Terrain:
    """A heightmap in the pile frame.

    Attributes:
        heights: (grid, grid) heights [m], row index along y, column index along x.
        size: side of the square patch [m].
    """

    heights: np.ndarray
    size: float

    def __post_init__(self) -> None:
        h = np.asarray(self.heights, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] < 3:
            raise InvalidInput(f"terrain heights must be a square grid of >= 3x3, got {h.shape}")
        if not np.all(np.isfinite(h)):
            raise InvalidInput("terrain heights must be finite")
        if not (np.isfinite(self.size) and self.size > 0):
            raise InvalidInput(f"terrain size must be positive [m], got {self.size}")
        h = h.copy()
        h.setflags(write=False)
        object.__setattr__(self, "heights", h)
        object.__setattr__(self, "size", float(self.size))

    @property
    def grid(self) -> int:
        return int(self.heights.shape[0])

    @property
    def relief(self) -> float:
        """Elevation difference max - min [m]."""
        return float(self.heights.max() - self.heights.min())

    def height_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Terrain height [m] at pile-frame (x, y), exactly as PyBullet's heightfield.

        Each grid cell is split into two triangles along its (x+, y-) to (x-, y+)
        diagonal, as Bullet's heightfield does by default; the height is linear on each.
        Outside the patch: 0 (the apron).
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        n = self.grid
        fx = (x / self.size + 0.5) * (n - 1)
        fy = (y / self.size + 0.5) * (n - 1)
        inside = (fx >= 0) & (fx <= n - 1) & (fy >= 0) & (fy <= n - 1)
        fxc = np.clip(fx, 0, n - 1)
        fyc = np.clip(fy, 0, n - 1)
        j0 = np.minimum(np.floor(fxc).astype(int), n - 2)
        i0 = np.minimum(np.floor(fyc).astype(int), n - 2)
        tx, ty = fxc - j0, fyc - i0
        h = self.heights
        h00, h10 = h[i0, j0], h[i0, j0 + 1]
        h01, h11 = h[i0 + 1, j0], h[i0 + 1, j0 + 1]
        lower = h00 + tx * (h10 - h00) + ty * (h01 - h00)
        upper = h11 + (1 - tx) * (h01 - h11) + (1 - ty) * (h10 - h11)
        z = np.where(tx + ty <= 1.0, lower, upper)
        return np.where(inside, z, 0.0)


def generate_terrain(rng: np.random.Generator, cfg: TerrainConfig | None = None) -> Terrain:
    """A fresh :class:`Terrain` from ``rng`` (see :func:`generate_heights`)."""
    cfg = cfg or TerrainConfig()
    return Terrain(generate_heights(rng, cfg), cfg.size)


def _quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def create_terrain_body(
    p,
    client: int,
    terrain: Terrain,
    colour: tuple[float, float, float] = TerrainConfig().colour,
    lateral_friction: float = TerrainConfig().lateral_friction,
    rolling_friction: float = TerrainConfig().rolling_friction,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
) -> int:
    """Create the static heightfield body of ``terrain`` in a PyBullet client.

    The pile frame is placed at world ``origin`` turned by ``yaw`` [rad] about z. PyBullet
    centres a heightfield vertically at (min + max) / 2, so the body's base sits there
    (rotated with the frame) and world heights equal ``origin[2] + heights``.

    Returns:
        the body id.
    """
    h = terrain.heights
    n = terrain.grid
    cell = terrain.size / (n - 1)
    # PyBullet's heightfield data index is x + y * rows: our rows (y) are the outer index.
    data = h.reshape(-1).tolist()
    shape = p.createCollisionShape(
        p.GEOM_HEIGHTFIELD,
        meshScale=[cell, cell, 1.0],
        heightfieldTextureScaling=(n - 1) / 2,
        heightfieldData=data,
        numHeightfieldRows=n,
        numHeightfieldColumns=n,
        physicsClientId=client,
    )
    mid = 0.5 * (float(h.max()) + float(h.min()))
    pos = [origin[0], origin[1], origin[2] + mid]  # a vertical offset: the yaw leaves it
    body = p.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=shape,
        basePosition=pos,
        baseOrientation=_quat_yaw(yaw),
        physicsClientId=client,
    )
    p.changeVisualShape(
        body, -1, rgbaColor=[*colour, 1.0], textureUniqueId=-1, physicsClientId=client
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=lateral_friction,
        rollingFriction=rolling_friction,
        physicsClientId=client,
    )
    return body


def create_apron_body(
    p,
    client: int,
    size: float,
    apron_half: float,
    colour: tuple[float, float, float] = TerrainConfig().colour,
    lateral_friction: float = TerrainConfig().lateral_friction,
    rolling_friction: float = TerrainConfig().rolling_friction,
    thickness: float = 0.5,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
) -> int:
    """Create the flat ground around a patch: a static body of four boxes, top at z = 0.

    The boxes frame the ``size x size`` patch (its hole) out to ``apron_half`` [m] from
    the pile centre; their top is at the pile frame's z = 0 (the patch rim), ``thickness``
    [m] deep. Placed at world ``origin`` turned by ``yaw`` like the terrain.

    Returns:
        the body id.
    """
    a, b = float(apron_half), float(size) / 2
    if not a > b:
        raise InvalidInput(f"apron_half {a} must exceed half the patch size {b} [m]")
    t = float(thickness)
    # Two long boxes along x (north and south) spanning the full width, two short ones
    # along y (east and west) filling the gap beside the patch.
    halves = [
        [a, (a - b) / 2, t / 2],
        [a, (a - b) / 2, t / 2],
        [(a - b) / 2, b, t / 2],
        [(a - b) / 2, b, t / 2],
    ]
    offs = [
        [0.0, (a + b) / 2, -t / 2],
        [0.0, -(a + b) / 2, -t / 2],
        [(a + b) / 2, 0.0, -t / 2],
        [-(a + b) / 2, 0.0, -t / 2],
    ]
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX] * 4,
        halfExtents=halves,
        collisionFramePositions=offs,
        physicsClientId=client,
    )
    rgba = [*colour, 1.0]
    vis = p.createVisualShapeArray(
        [p.GEOM_BOX] * 4,
        halfExtents=halves,
        visualFramePositions=offs,
        rgbaColors=[rgba] * 4,
        physicsClientId=client,
    )
    body = p.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(origin),
        baseOrientation=_quat_yaw(yaw),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=lateral_friction,
        rollingFriction=rolling_friction,
        physicsClientId=client,
    )
    return body
