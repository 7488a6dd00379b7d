"""Limits on the joint velocities, one small object each (in the style of pink and mink).

A limit says, at joint positions q, which joint velocities q̇ (a)-(d) are allowed during
the next control period dt, as linear inequalities ``G q̇ <= h``
(:meth:`Limit.compute_qp_inequalities`). Standing still is always allowed (``h >= 0``), so
scaling a motion down never breaks a limit. The resolver stacks whatever limits it is
given into its QP (:func:`craneassist.kinematics.resolver.build_qp`).

A limit that bounds each joint on its own is a :class:`BoxLimit`: ``lo <= q̇ <= hi``
(:meth:`BoxLimit.box`), which the resolver intersects joint by joint instead of adding
rows. Any other limit may be :attr:`Limit.scalar`: it then answers, in plain floats, how far
a motion may go (:meth:`Limit.scale`), whether a motion is on its boundary
(:meth:`Limit.binds`) and, for the resolver's 2-variable problem, the half-planes it cuts
from a plane of motions (:meth:`Limit.plane_rows`); the resolver's closed form then needs no
rows from it (the hydraulic pump, :class:`~craneassist.kinematics.hydraulics.PumpFlowLimit`,
is one). Here:

- :class:`VelocityLimit`: ``|q̇_k| <= v_max,k`` [rad/s or m/s].
- :class:`ConfigurationLimit`: no joint passes a position limit within dt; it also gives
  the joint-limit-aware articulation weights (:mod:`.weights`), which fall as a joint nears
  a limit so that the other joints take over the motion.

Lists of Python floats in, lists out: they run at every control tick, where numpy's
per-call cost exceeds the arithmetic on four joints.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from craneassist.errors import InvalidInput

_NO_BOX = ([-math.inf] * 4, [math.inf] * 4)


class Constraint(NamedTuple):
    """Linear inequalities ``G q̇ <= h`` on the joint velocities.

    Attributes:
        G: Shape (m, 4) [units of h per rad/s or m/s].
        h: Shape (m,), ``>= 0``.
    """

    G: np.ndarray
    h: np.ndarray


class Limit:
    """A limit on the joint velocities at a configuration (see the module docstring).

    Attributes:
        name: What the limit is, as :attr:`Resolution.binding
            <craneassist.kinematics.resolver.Resolution.binding>` names it.
    """

    name: str = "limit"
    #: True where :meth:`scale`, :meth:`binds` and :meth:`plane_rows` are evaluated in
    #: scalar arithmetic, not from the rows: the resolver's closed form then checks the tip
    #: task's motion against the limit without building its rows (the default methods
    #: build them).
    scalar: bool = False

    def compute_qp_inequalities(self, q: Sequence[float], dt: float) -> Constraint:
        """The rows ``G q̇ <= h`` at joint positions ``q`` [rad, m] for the period ``dt`` [s]."""
        raise NotImplementedError

    def scale(self, q: list[float], qdot: list[float], dt: float) -> float:
        """The largest t in [0, 1] with t q̇ within the limit: 1.0 where q̇ is (standing
        still always is, so the allowed t are an interval from 0)."""
        G, h = self.compute_qp_inequalities(q, dt)
        over = G @ qdot
        big = over > h
        if not big.any():
            return 1.0
        return float(np.min(np.maximum(h[big], 0.0) / over[big]))

    def binds(self, q: list[float], qdot: list[float], dt: float) -> bool:
        """True where q̇ lies on the limit's boundary (a row within 1e-9 of its bound)."""
        G, h = self.compute_qp_inequalities(q, dt)
        return bool(np.any(G @ qdot >= h - 1e-9 * (1.0 + np.abs(h))))

    def plane_rows(
        self, q: list[float], n: list[float], p: list[float], dt: float
    ) -> list[tuple[float, float, float]]:
        """The limit on the motions q̇ = u n + s p with s >= 0, as half-planes
        ``a u + c s <= d`` (:func:`craneassist.kinematics.qp.solve_plane`'s rows)."""
        G, h = self.compute_qp_inequalities(q, dt)
        return list(zip((G @ n).tolist(), (G @ p).tolist(), h.tolist()))


class BoxLimit(Limit):
    """A limit ``lo <= q̇ <= hi`` on each joint separately (``lo <= 0 <= hi``).

    Attributes:
        constant: True where the box does not depend on q (the resolver then
            intersects it once, not at every tick).
    """

    constant: bool = False

    def box(self, q: list[float], dt: float) -> tuple[list[float], list[float]]:
        """(lo, hi) [rad/s or m/s], four each, at joint positions ``q`` for the period ``dt``."""
        raise NotImplementedError

    def inner(self, dt: float) -> tuple[list[float], list[float]] | None:
        """A constant box (lo, hi) within :meth:`box` at every configuration the resolver
        accepts, or ``None``. Where each varying box limit has one, the resolver's closed
        form tries the tip task's motion against them first and evaluates the boxes at q
        only for a motion outside them."""
        return None

    def compute_qp_inequalities(self, q: Sequence[float], dt: float) -> Constraint:
        lo, hi = self.box([float(x) for x in q], dt)
        eye = np.eye(len(lo))
        return Constraint(np.vstack([eye, -eye]), np.array([*hi, *(-x for x in lo)]))


class VelocityLimit(BoxLimit):
    """Joint speeds ``|q̇_k| <= v_max,k``.

    Args:
        max_speed: v_max of each joint [rad/s or m/s], > 0.
    """

    name = "joint_speed"
    constant = True

    def __init__(self, max_speed: Sequence[float]):
        vmax = [float(v) for v in max_speed]
        if not all(math.isfinite(v) and v > 0.0 for v in vmax):
            raise InvalidInput(f"VelocityLimit needs finite speeds > 0, got {vmax}")
        self.max_speed = tuple(vmax)
        self._lo = [-v for v in vmax]
        self._hi = vmax

    def box(self, q: list[float], dt: float) -> tuple[list[float], list[float]]:
        return self._lo, self._hi

    def __repr__(self) -> str:
        return f"VelocityLimit({list(self.max_speed)})"


class ConfigurationLimit(BoxLimit):
    """Joint positions stay within ``[lower, upper]``: ``lower <= q + q̇ dt <= upper``.

    A joint already past a limit (by up to the resolver's tolerance) may only move back.
    The bound keeps ``margin`` from the limit, which covers the rounding of ``q + q̇ dt``.

    Args:
        lower, upper: Position limits [rad or m], ``lower < upper``.
        margin: Distance kept from a limit [rad or m], >= 0.
        weight_floor: Articulation weight at a limit, in (0, 1].
        weight_margin: Fraction of the range, from each limit, over which the weight falls
            from 1 to ``weight_floor`` (:func:`~craneassist.kinematics.weights.articulation_weight`).
    """

    name = "joint_position"

    def __init__(
        self,
        lower: Sequence[float],
        upper: Sequence[float],
        margin: float = 1e-10,
        weight_floor: float = 0.1,
        weight_margin: float = 0.15,
    ):
        lo = [float(x) for x in lower]
        up = [float(x) for x in upper]
        if not (len(lo) == len(up) == 4 and all(a < b for a, b in zip(lo, up))):
            raise InvalidInput(
                f"ConfigurationLimit needs 4 joints with lower < upper, got {lo}, {up}"
            )
        self.lower, self.upper = tuple(lo), tuple(up)
        self.margin = margin
        self.weight_floor = weight_floor
        self.weight_margin = weight_margin
        # (lower, upper, 1 / weight ramp) per joint
        self._joints = tuple((a, b, 1.0 / (weight_margin * (b - a))) for a, b in zip(lo, up))
        self._evaluators: dict[tuple, Callable] = {}

    def weights(self, q: list[float]) -> list[float]:
        """Articulation weights in [weight_floor, 1] at joint positions ``q`` [rad, m]."""
        return self.bounds(q, 1.0, _NO_BOX)[0]

    def box(self, q: list[float], dt: float) -> tuple[list[float], list[float]]:
        # the position bounds of evaluator(dt, _NO_BOX), the same arithmetic without the
        # weights
        inv_dt = 1.0 / dt
        eps = self.margin
        lo, hi = [], []
        for x, (a, b, _) in zip(q, self._joints):
            g = (a - x + eps) * inv_dt
            h = (b - x - eps) * inv_dt
            lo.append(g if g < 0.0 else 0.0)
            hi.append(h if h > 0.0 else 0.0)
        return lo, hi

    def bounds(
        self, q: list[float], dt: float, within: tuple[list[float], list[float]]
    ) -> tuple[list[float], list[float], list[float]]:
        """Weights, and the box intersected with the box ``within`` (lo, hi), at ``q``."""
        key = (dt, tuple(within[0]), tuple(within[1]))
        fn = self._evaluators.get(key)
        if fn is None:
            fn = self._evaluators[key] = self.evaluator(dt, within)
        return fn(q)

    def evaluator(
        self, dt: float, within: tuple[list[float], list[float]]
    ) -> Callable[[list[float]], tuple[list[float], list[float], list[float]]]:
        """The function q -> :meth:`bounds` ``(q, dt, within)``, with its constants bound.

        A joint well inside its range, where its weight is 1 and its position bound lies
        beyond ``within`` with room to spare, skips its arithmetic (the resolver calls this
        at every tick; most joints are there most of the time).
        """
        inv_dt = 1.0 / dt
        eps = self.margin
        floor = self.weight_floor
        rise = 1.0 - floor
        joints = []
        for (a, b, inv_m), cl, ch in zip(self._joints, *within):
            # free where d >= 1 (weight 1) and the position bounds lie beyond (cl, ch)
            pad = 1e-9 * (1.0 + abs(a) + abs(b))
            fa = max(a + 1.0 / inv_m, a + eps - cl * dt) + pad
            fb = min(b - 1.0 / inv_m, b - eps - ch * dt) - pad
            if not (math.isfinite(fa) and math.isfinite(fb) and fa < fb):
                fa, fb = math.inf, -math.inf
            joints.append((fa, fb, a, b, inv_m, cl, ch))

        def joint(x: float, j: tuple[float, ...]) -> tuple[float, float, float]:
            """(weight, lo, hi) of one joint at position x."""
            fa, fb, a, b, inv_m, cl, ch = j
            if fa < x < fb:
                return 1.0, cl, ch
            d = (x - a if x - a < b - x else b - x) * inv_m
            h = (b - x - eps) * inv_dt
            g = (a - x + eps) * inv_dt
            return (
                1.0
                if d >= 1.0
                else (floor if d <= 0.0 else floor + rise * d * d * (3.0 - 2.0 * d)),
                cl if g < cl else (g if g < 0.0 else 0.0),
                ch if h > ch else (h if h > 0.0 else 0.0),
            )

        j0, j1, j2, j3 = joints
        (a0, b0), (a1, b1), (a2, b2), (a3, b3) = ((j[0], j[1]) for j in joints)
        free0, free1, free2, free3 = ((1.0, j[5], j[6]) for j in joints)

        def bounds(q: list[float]) -> tuple[list[float], list[float], list[float]]:
            x0, x1, x2, x3 = q
            w0, l0, h0 = free0 if a0 < x0 < b0 else joint(x0, j0)
            w1, l1, h1 = free1 if a1 < x1 < b1 else joint(x1, j1)
            w2, l2, h2 = free2 if a2 < x2 < b2 else joint(x2, j2)
            w3, l3, h3 = free3 if a3 < x3 < b3 else joint(x3, j3)
            return [w0, w1, w2, w3], [l0, l1, l2, l3], [h0, h1, h2, h3]

        return bounds

    def __repr__(self) -> str:
        return f"ConfigurationLimit({list(self.lower)}, {list(self.upper)})"


def intersect(
    boxes: Sequence[tuple[list[float], list[float]]],
) -> tuple[list[float], list[float]]:
    """The joint-by-joint intersection of boxes (lo, hi) [rad/s or m/s]."""
    lo, hi = boxes[0]
    for lo2, hi2 in boxes[1:]:
        lo = [x if x > y else y for x, y in zip(lo, lo2)]
        hi = [x if x < y else y for x, y in zip(hi, hi2)]
    return lo, hi


class JointBounds:
    """Weights and the intersected box of a set of box limits, at a configuration.

    The resolver's per-tick call. Constant limits are intersected once, here; the first
    :class:`ConfigurationLimit` gives the weights (all 1 without one) and its box within
    the constant box in one pass (:meth:`ConfigurationLimit.evaluator`); any other
    q-dependent box is intersected at each call (:attr:`evaluate`), or, where each has an
    inner box, folded in as that (:attr:`inner`).

    Args:
        limits: The box limits.
        dt: Control period [s].
    """

    def __init__(self, limits: Sequence[BoxLimit], dt: float):
        self.dt = dt
        rest = [0.0, 0.0, 0.0, 0.0]
        within = intersect([_NO_BOX] + [lim.box(rest, dt) for lim in limits if lim.constant])
        config = next((lim for lim in limits if isinstance(lim, ConfigurationLimit)), None)
        self._varying = [lim for lim in limits if not lim.constant and lim is not config]
        self._bounds = self._constant(config, dt, within)
        boxes = [lim.inner(dt) for lim in self._varying]
        inners = [b for b in boxes if b is not None]
        #: The function q -> (weights, lo, hi) within the constant box and the inner boxes
        #: (:meth:`BoxLimit.inner`) of the varying ones, where each has one; else ``None``.
        self.inner: Callable[[list[float]], tuple[list[float], list[float], list[float]]] | None
        self.inner = None
        if self._varying and len(inners) == len(boxes):
            self.inner = self._constant(config, dt, intersect([within, *inners]))
        #: The function q -> (weights, lo, hi): :meth:`__call__`, or the configuration
        #: limit's evaluator itself where nothing else varies with q, or that with one
        #: other box in one pass.
        self.evaluate = self if self._varying else self._bounds
        if len(self._varying) == 1:
            self.evaluate = self._with(self._bounds, self._varying[0].box, dt)

    @staticmethod
    def _constant(
        config: ConfigurationLimit | None, dt: float, within: tuple[list[float], list[float]]
    ) -> Callable[[list[float]], tuple[list[float], list[float], list[float]]]:
        """q -> (weights, lo, hi) of the configuration limit within the box ``within``."""
        if config is not None:
            return config.evaluator(dt, within)
        lo, hi = within
        return lambda q: ([1.0, 1.0, 1.0, 1.0], lo, hi)

    @staticmethod
    def _with(
        bounds: Callable[[list[float]], tuple[list[float], list[float], list[float]]],
        box: Callable[[list[float], float], tuple[list[float], list[float]]],
        dt: float,
    ) -> Callable[[list[float]], tuple[list[float], list[float], list[float]]]:
        """:meth:`__call__` for one varying box ``box`` besides ``bounds``."""

        def evaluate(q: list[float]) -> tuple[list[float], list[float], list[float]]:
            w, (l0, l1, l2, l3), (h0, h1, h2, h3) = bounds(q)
            (m0, m1, m2, m3), (k0, k1, k2, k3) = box(q, dt)
            return (
                w,
                [
                    l0 if l0 > m0 else m0,
                    l1 if l1 > m1 else m1,
                    l2 if l2 > m2 else m2,
                    l3 if l3 > m3 else m3,
                ],
                [
                    h0 if h0 < k0 else k0,
                    h1 if h1 < k1 else k1,
                    h2 if h2 < k2 else k2,
                    h3 if h3 < k3 else k3,
                ],
            )

        return evaluate

    def __call__(self, q: list[float]) -> tuple[list[float], list[float], list[float]]:
        """(weights, lo, hi) at joint positions ``q`` [rad, m]; weights in (0, 1], bounds
        [rad/s or m/s]."""
        w, (l0, l1, l2, l3), (h0, h1, h2, h3) = self._bounds(q)
        dt = self.dt
        for lim in self._varying:
            (m0, m1, m2, m3), (k0, k1, k2, k3) = lim.box(q, dt)
            l0, l1, l2, l3 = (
                l0 if l0 > m0 else m0,
                l1 if l1 > m1 else m1,
                l2 if l2 > m2 else m2,
                l3 if l3 > m3 else m3,
            )
            h0, h1, h2, h3 = (
                h0 if h0 < k0 else k0,
                h1 if h1 < k1 else k1,
                h2 if h2 < k2 else k2,
                h3 if h3 < k3 else k3,
            )
        return w, [l0, l1, l2, l3], [h0, h1, h2, h3]
