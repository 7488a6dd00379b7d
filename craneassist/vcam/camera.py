"""The virtual camera: a 2 x 64 x 64 depth + grey image from a frozen reconstruction.

How a render works (all numpy, no per-pixel Python):

1. The pixel grid is fixed: pixel ``(i, k)`` of an ``N x N`` image looks at the camera-frame
   offset ``(u, v) = ((k + 0.5) / N - 0.5, 0.5 - (i + 0.5) / N)`` times the side ``s`` (u to
   the image's right, v to its top). It is precomputed once as a ``(3, N*N)`` matrix of
   rows ``[1, u, v]``.
2. A pose gives the world point of each pixel, ``c + s R(yaw) (u, v)``, and the map's
   continuous pixel coordinates are affine in that point, so both compose into one
   ``2 x 3`` matrix: one matmul gives every sample's (column, row) coordinate.
3. Bilinear interpolation in cell form: for the cell with corners ``f00 f01 / f10 f11`` the
   value is ``a + b fx + fy (c + d fx)`` with ``a = f00``, ``b = f01 - f00``,
   ``c = f10 - f00``, ``d = f11 - f10 - f01 + f00``. Those four coefficients of both
   channels are precomputed per cell (once per reconstruction, cached), so a render is one
   gather of 8 floats per pixel and three multiply-adds. The two channels travel as
   one complex64 number (depth + i grey), so each of those steps is one numpy call over
   both channels: multiplying by a real fraction (``fx + 0i``) scales both parts exactly,
   as two float32 products would.
4. Outside the map: the maps are padded with a ring at the ground height and background
   grey, and samples beyond it read the background (with a bilinear blend over the last
   half pixel of the map). Columns beyond the map are clamped into the padded map, but only
   for a view that reaches beyond it (an affine map's extremes are at the grid's corners, so
   the pose alone decides); rows need no clamping: a row above or below the padded map gives
   a flat cell index outside the table, and ``take(mode="clip")`` reads its first or last
   cell, both background.

The depth coefficients hold ``-height / depth_max``; adding ``z / depth_max`` gives the
normalised depth, clamped into ``[0, 1]`` unless the map's height range shows it is inside.
"""

from __future__ import annotations

import math

import numpy as np

from craneassist._numpy import clip as _clip
from craneassist.errors import InvalidInput
from craneassist.vcam.config import VcamConfig
from craneassist.vcam.reconstruction import Reconstruction

_PAD = 2  # background ring around the map [map pixels]
_EDGE = 1e-2  # margin [map pixels] that decides, despite float32 rounding, whether to clamp
_ROW_LIMIT = float(2**22)  # rows beyond +-this are clamped (keeps floor() and the index finite)
_DEPTH_EDGE = 1e-4  # margin of the normalised depth that decides whether to clamp it


class _Prepared:
    """Per-(reconstruction, config) data of a render: cell coefficients, the map's geometry
    and the camera's side law."""

    __slots__ = (
        "coef", "dot_w", "x0", "y1", "inv_dx", "inv_dy", "fmax", "gmax", "a_min", "a_max",
        "depth_max", "side", "h_near", "h_span", "s_near", "s_span",
    )  # fmt: skip

    def __init__(self, recon: Reconstruction, config: VcamConfig) -> None:
        h, w = recon.shape
        depth_max = config.depth_max
        bg_h = recon.ground
        bg_g = recon.background_grey
        hp, wp = h + 2 * _PAD, w + 2 * _PAD
        depth = np.full((hp + 1, wp + 1), -bg_h / depth_max, dtype=np.float64)
        grey = np.full((hp + 1, wp + 1), bg_g, dtype=np.float64)
        depth[_PAD : _PAD + h, _PAD : _PAD + w] = -recon.height.astype(np.float64) / depth_max
        grey[_PAD : _PAD + h, _PAD : _PAD + w] = recon.grey
        coef = np.empty((8, hp, wp), dtype=np.float64)
        for ch, m in enumerate((depth, grey)):
            f00, f01 = m[:-1, :-1], m[:-1, 1:]
            f10, f11 = m[1:, :-1], m[1:, 1:]
            coef[0 + ch] = f00
            coef[2 + ch] = f01 - f00
            coef[4 + ch] = f10 - f00
            coef[6 + ch] = f11 - f10 - f01 + f00
        # (cells, 4) complex64: a, b, c, d of a cell, each depth + i grey; one row per cell,
        # so the gather reads 32 contiguous bytes per pixel.
        table = np.ascontiguousarray(coef.reshape(8, hp * wp).T, dtype=np.float32)
        self.coef = table.view(np.complex64)
        self.coef.setflags(write=False)
        self.dot_w = np.array([1.0, wp], dtype=np.float32)  # flat index = column + wp * row
        x_min, x_max, y_min, y_max = recon.extent
        self.x0, self.y1 = x_min, y_max
        self.inv_dx = w / (x_max - x_min)
        self.inv_dy = h / (y_max - y_min)
        # clamp so that floor() stays a valid cell and the fraction reaches (almost) 1
        self.fmax = float(np.float32(wp - 1 - 1e-3))
        self.gmax = float(np.float32(hp - 1 - 1e-3))
        # range of the depth coefficient a over every corner value, ring included: the
        # bilinear value lies within it
        self.a_min, self.a_max = float(depth.min()), float(depth.max())
        self.depth_max = depth_max
        # VcamConfig.side's law, its constants taken out (the same float operations); a
        # subclass with its own law is called instead
        self.side = None if type(config).side is VcamConfig.side else config.side
        self.h_near, self.h_span = config.h_near, config.h_far - config.h_near
        self.s_near, self.s_span = config.s_near, config.s_far - config.s_near


class VirtualCamera:
    """Orthographic straight-down RGB-D camera on the grapple, reading a frozen reconstruction.

    The reconstruction never updates (not after grasping either); only the camera moves.
    Per-reconstruction tables are cached by identity, which is safe because a
    :class:`Reconstruction` is frozen and its arrays are read-only.

    Args:
        config: camera parameters (paper defaults).
    """

    def __init__(self, config: VcamConfig | None = None) -> None:
        self.config = config if config is not None else VcamConfig()
        n = int(self.config.resolution)
        c = (np.arange(n, dtype=np.float64) + 0.5) / n - 0.5
        u = np.tile(c, n)  # column offset, image right
        v = np.repeat(-c, n)  # row offset, image up (row 0 at the top)
        self._grid = np.stack([np.ones(n * n), u, v]).astype(np.float32)  # (3, N*N)
        self._grid.setflags(write=False)
        self._n = n
        self._umax = float(c[-1])  # largest |u| (and |v|) of a pixel centre
        self._cache: tuple[Reconstruction, VcamConfig, _Prepared] | None = None

    def _prepared(self, recon: Reconstruction) -> _Prepared:
        cache = self._cache
        if cache is not None and cache[0] is recon and cache[1] is self.config:
            return cache[2]
        if not isinstance(recon, Reconstruction):
            raise InvalidInput(f"recon must be a Reconstruction, got {type(recon).__name__}")
        prep = _Prepared(recon, self.config)
        self._cache = (recon, self.config, prep)
        return prep

    def side(self, z: float) -> float:
        """Image side [m] at camera height ``z`` [m] (see :class:`VcamConfig`)."""
        return self.config.side(z)

    def render(self, recon: Reconstruction, r_rel, yaw_rel: float) -> np.ndarray:
        """Render one frame.

        Args:
            recon: the pile's frozen reconstruction.
            r_rel: (3,) camera (grapple) position relative to the pile frame origin [m];
                ``z`` is the height above the pile frame and sets the image side.
            yaw_rel: grapple yaw relative to the pile [rad]; turning the grapple by
                ``theta`` turns the image content by ``-theta``.

        Returns:
            (2, N, N) float32: channel 0 depth in [0, 1] (0 .. ``depth_max`` metres from
            the camera plane), channel 1 grey in [0, 1]. Row 0 is the image top (the
            camera's +y side), column 0 its left.

        Raises:
            InvalidInput: a non-finite or wrongly shaped pose, or ``recon`` not a
                :class:`Reconstruction`.
        """
        x, y, z, yaw = _pose(r_rel, yaw_rel)
        prep = self._prepared(recon)
        if prep.side is None:
            t = (z - prep.h_near) / prep.h_span
            t = min(max(t, 0.0), 1.0)
            s = prep.s_near + prep.s_span * t
        else:
            s = prep.side(z)
        cs, sn = math.cos(yaw) * s, math.sin(yaw) * s
        # map column f = (X - x_min) / dx - 0.5 + PAD, row g = (y_max - Y) / dy - 0.5 + PAD,
        # with X = x + cs u - sn v, Y = y + sn u + cs v
        ix, iy = prep.inv_dx, prep.inv_dy
        f0 = (x - prep.x0) * ix + (_PAD - 0.5)
        g0 = (prep.y1 - y) * iy + (_PAD - 0.5)
        fu, fv, gu, gv = cs * ix, -sn * ix, -sn * iy, -cs * iy
        m = np.empty((2, 3), dtype=np.float32)  # item by item: cheaper than np.array(list)
        m[0, 0] = f0
        m[0, 1] = fu
        m[0, 2] = fv
        m[1, 0] = g0
        m[1, 1] = gu
        m[1, 2] = gv
        fg = m @ self._grid  # (2, N*N) float32: column, row
        # the samples span f0 +- fh, g0 +- gh (an affine map's extremes are the grid's corners)
        umax = self._umax
        fh = (abs(fu) + abs(fv)) * umax
        if not (_EDGE <= f0 - fh and f0 + fh <= prep.fmax - _EDGE):
            f = fg[0]
            _clip(f, 0.0, prep.fmax, out=f)
        gh = (abs(gu) + abs(gv)) * umax
        if not (-_ROW_LIMIT <= g0 - gh and g0 + gh <= _ROW_LIMIT):
            g = fg[1]
            _clip(g, 0.0, prep.gmax, out=g)
        cell = np.floor(fg)  # float32 throughout: a mixed int/float op would run in float64
        fg -= cell  # now the fractions (fx, fy)
        fx, fy = fg.astype(np.complex64)
        # row * wp + column, exact in float32 while inside the table (< 2**24); a row
        # outside it gives an index outside the table, which reads a background corner cell
        idx = np.dot(prep.dot_w, cell).astype(np.intp)
        a, b, c, d = prep.coef.take(idx, axis=0, mode="clip").T.copy()  # (N*N,) each
        b *= fx
        b += a
        d *= fx
        d += c
        d *= fy
        b += d
        out = b.view(np.float32).reshape(-1, 2).T.copy()  # (2, N*N): depth, grey
        depth = out[0]
        zn = z / prep.depth_max
        depth += zn
        if not (zn + prep.a_min >= _DEPTH_EDGE and zn + prep.a_max <= 1.0 - _DEPTH_EDGE):
            _clip(depth, 0.0, 1.0, out=depth)
        return out.reshape(2, self._n, self._n)


def _pose(r_rel, yaw_rel) -> tuple[float, float, float, float]:
    try:
        x, y, z = r_rel
        x, y, z, yaw = float(x), float(y), float(z), float(yaw_rel)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(
            f"r_rel must be 3 numbers [m] and yaw_rel one number [rad], got {r_rel!r}, {yaw_rel!r}"
        ) from exc
    # one check for the usual case; the sum of finite numbers is non-finite only on overflow
    if not math.isfinite(x + y + z + yaw) and not (
        math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(yaw)
    ):
        raise InvalidInput(f"camera pose must be finite, got r_rel={r_rel!r}, yaw_rel={yaw_rel!r}")
    return x, y, z, yaw
