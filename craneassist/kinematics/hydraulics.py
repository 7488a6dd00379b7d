"""Hydraulic limits of the crane: cylinder speeds and the pump's flow.

Each boom joint (b), (c) is driven by a cylinder between a point on its parent link and a
point on its own link, directly or through a rocker-and-link linkage (the usual outer-boom
linkage that gives a folding range beyond 180°); the telescope (d) by a cylinder along it;
the slew (a) by a hydraulic motor of a displacement per radian (motor displacement times
gear ratio over 2π). At joint positions q this gives

- each cylinder's length l(q) [m] and lever arm dl/dq [m/rad] (the telescope: 1 m/m);
- each joint's speed limit, the cylinder's top speed over its lever arm [rad/s, m/s];
- the flow a joint velocity needs [L/min]: the piston area times l̇ when the cylinder
  extends, the annulus (piston minus rod) area times -l̇ when it retracts, the slew
  motor's displacement times |q̇_a|; the pump delivers at most ``pump_max_flow``.

:meth:`HydraulicModel.limits` turns these into resolver limits (:mod:`.limits`):
:class:`CylinderSpeedLimit`, a box, and :class:`PumpFlowLimit`, whose rows are the flow
budget for every combination of motion directions (the flow is convex and piecewise
linear in q̇, so these 16 rows are exact). The resolver's closed form asks the pump in
plain floats instead (:attr:`~craneassist.kinematics.limits.Limit.scalar`): the flow of a
motion, and the few rows a plane of motions crosses. The lever arms, speed limits and flow
coefficients at a configuration are computed once per configuration, in scalar
arithmetic (:meth:`_BoomDrive.lever_function`).

Geometry: the points are given in the URDF's link frames [m]. A boom joint turns its link
about its axis ``a`` (horizontal, the crane's usual layout); everything lies in the plane
normal to ``a``, where the model works in 2-D coordinates (e1, e2 = a × e1) relative to
the joint's origin. See docs/hydraulics.md for the bundled crane's figures and the TOML
format of :meth:`HydraulicModel.from_file`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE, CraneModel, joint_axis
from craneassist.kinematics.limits import BoxLimit, Constraint, Limit

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: m³/s -> L/min
LITRES_PER_MINUTE = 60_000.0

Vec2 = tuple[float, float]


@dataclass(frozen=True)
class Linkage:
    """A rocker and a link between a boom cylinder and its joint's link.

    The cylinder's rod end and the rocker's free end meet at one pin C; the rocker turns
    about ``pivot`` on the parent link; the link joins C to the cylinder's ``end`` point,
    which then lies on the joint's link.

    Attributes:
        pivot: Rocker pivot in the parent link's frame [m], (x, y, z).
        rocker: Rocker length, pivot to C [m].
        link: Link length, C to the end point on the joint's link [m].
        elbow: Which of the two ways the linkage assembles: +1 or -1 (C to the left or the
            right of the line from the pivot to the end point, looking along -a).
    """

    pivot: tuple[float, float, float]
    rocker: float
    link: float
    elbow: int = 1


@dataclass(frozen=True)
class Cylinder:
    """A double-acting hydraulic cylinder.

    Attributes:
        bore: Piston diameter [m].
        rod: Rod diameter [m], < bore.
        stroke: Stroke [m]: the cylinder's length changes by at most this much.
        max_speed: Top piston speed [m/s].
        base: Boom cylinders: the cylinder's base on the parent link, in its frame [m].
        end: Boom cylinders: the rod end on the joint's link, in its frame [m] (with a
            linkage: where the link meets the joint's link).
        linkage: The linkage between rod and link, if any.
    """

    bore: float
    rod: float
    stroke: float
    max_speed: float
    base: tuple[float, float, float] | None = None
    end: tuple[float, float, float] | None = None
    linkage: Linkage | None = None

    @property
    def piston_area(self) -> float:
        """Area the flow acts on when extending [m²]."""
        return math.pi / 4.0 * self.bore * self.bore

    @property
    def annulus_area(self) -> float:
        """Area the flow acts on when retracting (piston minus rod) [m²]."""
        return math.pi / 4.0 * (self.bore * self.bore - self.rod * self.rod)


@dataclass(frozen=True)
class SlewMotor:
    """The slew drive.

    Attributes:
        displacement: Oil per radian of slew [m³/rad] (motor displacement times gear
            ratio over 2π).
        max_speed: Top slew speed [rad/s], or ``None`` (the flow and the joint's own
            limit bound it).
    """

    displacement: float
    max_speed: float | None = None


def _rot(q: float, p: Vec2) -> Vec2:
    c, s = math.cos(q), math.sin(q)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


def _perp(p: Vec2) -> Vec2:
    return (-p[1], p[0])


def _dot(a: Vec2, b: Vec2) -> float:
    return a[0] * b[0] + a[1] * b[1]


class _BoomDrive:
    """One boom cylinder in its joint's plane: length and lever arm at a joint angle."""

    def __init__(self, cyl: Cylinder, origin: np.ndarray, axis: np.ndarray, name: str):
        if cyl.base is None or cyl.end is None:
            raise InvalidInput(f"the {name} cylinder needs its base and end points")
        e1 = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)

        def parent(p: Sequence[float]) -> Vec2:  # parent frame, relative to the joint
            d = np.asarray(p, dtype=float) - origin
            return float(d @ e1), float(d @ e2)

        def child(p: Sequence[float]) -> Vec2:  # joint's frame, at q = 0
            d = np.asarray(p, dtype=float)
            return float(d @ e1), float(d @ e2)

        self.cyl = cyl
        self.base = parent(cyl.base)
        self.end = child(cyl.end)
        link = cyl.linkage
        self.linkage = (
            None if link is None else (parent(link.pivot), link.rocker, link.link, link.elbow)
        )

    def pin(self, q: float) -> tuple[Vec2, Vec2]:
        """(rod-end pin C [m], dC/dq [m/rad]) at joint angle ``q``; NaN where the linkage
        does not assemble."""
        E = _rot(q, self.end)
        dE = _perp(E)
        if self.linkage is None:
            return E, dE
        D, r, L, elbow = self.linkage
        u = (E[0] - D[0], E[1] - D[1])
        d = math.hypot(*u)
        a = (r * r - L * L + d * d) / (2.0 * d)
        h2 = r * r - a * a
        if h2 < 0.0:
            nan = (math.nan, math.nan)
            return nan, nan
        ux, uy = u[0] / d, u[1] / d
        h = elbow * math.sqrt(h2)
        C = (D[0] + a * ux - h * uy, D[1] + a * uy + h * ux)
        # C moves normal to the rocker, and keeps its distance to E: (C - E)·(Ċ - Ė) = 0
        rock = _perp((C[0] - D[0], C[1] - D[1]))
        w = (C[0] - E[0], C[1] - E[1])
        alpha = _dot(w, dE) / _dot(w, rock)
        return C, (alpha * rock[0], alpha * rock[1])

    def length_and_lever(self, q: float) -> tuple[float, float]:
        """Cylinder length l [m] and lever arm dl/dq [m/rad] at joint angle ``q``."""
        C, dC = self.pin(q)
        d = (C[0] - self.base[0], C[1] - self.base[1])
        length = math.hypot(*d)
        return length, _dot(d, dC) / length

    def lever_function(self) -> Callable[[float], float]:
        """The function q -> lever arm dl/dq [m/rad] of :meth:`length_and_lever`, in scalar
        arithmetic with the geometry bound (the resolver asks for it at every tick)."""
        cos, sin, sqrt = math.cos, math.sin, math.sqrt
        e0, e1 = self.end
        b0, b1 = self.base
        if self.linkage is None:

            def lever(q: float) -> float:
                c, s = cos(q), sin(q)
                E0, E1 = c * e0 - s * e1, s * e0 + c * e1
                d0, d1 = E0 - b0, E1 - b1
                return (b0 * E1 - b1 * E0) / sqrt(d0 * d0 + d1 * d1)  # d·perp(E) / |d|

            return lever
        (D0, D1), r, L, elbow = self.linkage
        k, r2 = r * r - L * L, r * r
        G0, G1 = D0 - b0, D1 - b1  # base to pivot
        nan = math.nan

        def lever_linkage(q: float) -> float:
            c, s = cos(q), sin(q)
            E0, E1 = c * e0 - s * e1, s * e0 + c * e1
            u0, u1 = E0 - D0, E1 - D1  # pivot to end point, length d
            d2 = u0 * u0 + u1 * u1
            inv = 1.0 / d2
            a = 0.5 * (k * inv + 1.0)  # along u to the foot of C, over d
            h2 = r2 * inv - a * a  # (C's distance from that line over d)²
            if h2 < 0.0:
                return nan
            h = elbow * sqrt(h2)
            C0, C1 = a * u0 - h * u1, a * u1 + h * u0  # C - pivot; the rocker turns about it
            # C moves along perp(C - pivot), keeping its distance to E: (C - E)·(Ċ - Ė) = 0,
            # Ċ = α perp(C - pivot) with α = (C - E) × E / ((C - E) × (C - pivot)), whose
            # denominator is h d²
            w0, w1 = C0 - u0, C1 - u1  # C - E
            g0, g1 = G0 + C0, G1 + C1  # C - base
            return (w1 * E0 - w0 * E1) * (g1 * C0 - g0 * C1) / (h * d2 * sqrt(g0 * g0 + g1 * g1))

        return lever_linkage


def _vec3(x: Any, name: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(v) for v in x)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be 3 numbers [m], got {x!r}") from exc
    if not all(map(math.isfinite, (a, b, c))):
        raise InvalidInput(f"{name} must be 3 finite numbers [m], got {x!r}")
    return a, b, c


class HydraulicModel:
    """The crane's cylinders, slew motor and pump, at a configuration.

    Args:
        main_boom, outer_boom: The boom cylinders (with base and end points; the outer
            one usually with a :class:`Linkage`).
        telescope: The telescope cylinder (along the telescope: lever arm 1).
        slew: The slew motor.
        pump_max_flow: Most flow the pump delivers to the crane [L/min].
        crane: The crane whose URDF the points refer to (default: the bundled crane).

    Raises:
        InvalidInput: a figure is not positive and finite, or over a boom joint's range
            the cylinder's length changes by more than its stroke, its lever arm changes
            sign or vanishes, or its linkage does not assemble.
    """

    def __init__(
        self,
        main_boom: Cylinder,
        outer_boom: Cylinder,
        telescope: Cylinder,
        slew: SlewMotor,
        pump_max_flow: float,
        crane: CraneModel | None = None,
    ):
        crane = crane if crane is not None else CraneModel.default()
        for name, cyl in (
            ("main_boom", main_boom),
            ("outer_boom", outer_boom),
            ("telescope", telescope),
        ):
            for field in ("bore", "rod", "stroke", "max_speed"):
                v = getattr(cyl, field)
                if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                    raise InvalidInput(f"{name}.{field} must be a positive number, got {v!r}")
            if cyl.rod >= cyl.bore:
                raise InvalidInput(f"{name}: the rod ({cyl.rod} m) must be thinner than the bore")
        if not (math.isfinite(slew.displacement) and slew.displacement > 0):
            raise InvalidInput(
                f"slew.displacement must be a positive number, got {slew.displacement!r}"
            )
        if not (math.isfinite(pump_max_flow) and pump_max_flow > 0):
            raise InvalidInput(
                f"pump_max_flow must be a positive number [L/min], got {pump_max_flow!r}"
            )
        self.main_boom, self.outer_boom, self.telescope = main_boom, outer_boom, telescope
        self.slew = slew
        self.pump_max_flow = float(pump_max_flow)
        self.crane = crane
        model = crane.model
        drives = []
        for k, (name, cyl) in enumerate((("main_boom", main_boom), ("outer_boom", outer_boom)), 1):
            jid = model.getJointId(crane.joint_names[k])
            origin = np.asarray(model.jointPlacements[jid].translation, dtype=float)
            kind_axis = joint_axis(model.joints[jid])
            if kind_axis is None or kind_axis[0] != "R":
                raise InvalidInput(f"the {name} joint must be revolute about one axis")
            axis = np.asarray(kind_axis[1], dtype=float)
            drives.append(_BoomDrive(cyl, origin, axis / np.linalg.norm(axis), name))
        self._drives = tuple(drives)
        self._check_ranges()
        #: (piston, annulus) area of each cylinder [L/min per m/s]
        self._areas = [
            (c.piston_area * LITRES_PER_MINUTE, c.annulus_area * LITRES_PER_MINUTE)
            for c in (main_boom, outer_boom, telescope)
        ]
        self._lever_b, self._lever_c = (d.lever_function() for d in self._drives)
        #: (q_b, q_c, lever arm b, lever arm c) of the last configuration asked about (the
        #: resolver asks several times per tick)
        self._last: list[Any] = [math.nan, math.nan, math.nan, math.nan]
        #: :meth:`flow` as a plain function (q, qdot) -> L/min, for a caller at every tick
        self.flow_function = self._flow_function()
        self._inner = self._inner_speeds()

    def _levers(self, q: Sequence[float]) -> tuple[float, float]:
        """The boom cylinders' lever arms at ``q`` [m/rad]."""
        last = self._last
        qb, qc = q[1], q[2]
        if qb != last[0] or qc != last[1]:
            last[:] = qb, qc, self._lever_b(float(qb)), self._lever_c(float(qc))
        return last[2], last[3]

    def _flow_function(self) -> Callable[[Sequence[float], Sequence[float]], float]:
        """:meth:`flow` as a function with the model's figures bound; on the usual layout
        (a direct main-boom cylinder, the outer boom's through a linkage) with both lever
        arms in its own arithmetic (:meth:`_BoomDrive.lever_function`'s, with no calls: the
        resolver asks for the flow at every tick)."""
        last, lever_b, lever_c = self._last, self._lever_b, self._lever_c
        disp = self.slew.displacement * LITRES_PER_MINUTE
        (pb, rb), (pc, rc), (pd, rd) = self._areas
        drive_b, drive_c = self._drives
        if drive_b.linkage is None and drive_c.linkage is not None:
            return self._usual_flow_function()

        def flow(q: Sequence[float], qdot: Sequence[float]) -> float:
            qb, qc = q[1], q[2]
            if qb != last[0] or qc != last[1]:
                last[:] = qb, qc, lever_b(qb), lever_c(qc)
            x0, x1, x2, x3 = qdot
            yb, yc = last[2] * x1, last[3] * x2  # piston speeds
            return (
                (disp * x0 if x0 > 0.0 else -disp * x0)
                + (pb * yb if yb > 0.0 else -rb * yb)
                + (pc * yc if yc > 0.0 else -rc * yc)
                + (pd * x3 if x3 > 0.0 else -rd * x3)
                + 0.0  # no -0.0 at rest
            )

        return flow

    def _usual_flow_function(self) -> Callable[[Sequence[float], Sequence[float]], float]:
        """:meth:`_flow_function` for a direct main-boom cylinder and an outer-boom one
        through a linkage: the two lever functions' arithmetic inline."""
        last = self._last
        disp = self.slew.displacement * LITRES_PER_MINUTE
        (pb, rb), (pc, rc), (pd, rd) = self._areas
        drive_b, drive_c = self._drives
        cos, sin, sqrt = math.cos, math.sin, math.sqrt
        nan = math.nan
        # main boom: with t = q + (angle of end - angle of base), base × E = K sin t and
        # |E - base|² = A - 2 K cos t
        eb0, eb1 = drive_b.end
        bb0, bb1 = drive_b.base
        Kb = math.hypot(eb0, eb1) * math.hypot(bb0, bb1)
        Ab = eb0 * eb0 + eb1 * eb1 + bb0 * bb0 + bb1 * bb1
        Bb = 2.0 * Kb
        tb = math.atan2(eb1, eb0) - math.atan2(bb1, bb0)
        ec0, ec1 = drive_c.end
        bc0, bc1 = drive_c.base
        assert drive_c.linkage is not None
        (D0, D1), r, L, elbow = drive_c.linkage
        k, r2 = r * r - L * L, r * r
        G0, G1 = D0 - bc0, D1 - bc1

        def flow(q: Sequence[float], qdot: Sequence[float]) -> float:
            qb, qc = q[1], q[2]
            if qb == last[0] and qc == last[1]:
                Lb, Lc = last[2], last[3]
            else:
                # the main boom's lever arm (lever_function, direct)
                t = qb + tb
                Lb = Kb * sin(t) / sqrt(Ab - Bb * cos(t))
                # the outer boom's (lever_function, through the linkage)
                c, s = cos(qc), sin(qc)
                E0, E1 = c * ec0 - s * ec1, s * ec0 + c * ec1
                u0, u1 = E0 - D0, E1 - D1
                d2 = u0 * u0 + u1 * u1
                inv = 1.0 / d2
                a = 0.5 * (k * inv + 1.0)
                h2 = r2 * inv - a * a
                if h2 < 0.0:
                    Lc = nan
                else:
                    h = elbow * sqrt(h2)
                    C0, C1 = a * u0 - h * u1, a * u1 + h * u0
                    w0, w1 = C0 - u0, C1 - u1
                    g0, g1 = G0 + C0, G1 + C1
                    Lc = (
                        (w1 * E0 - w0 * E1)
                        * (g1 * C0 - g0 * C1)
                        / (h * d2 * sqrt(g0 * g0 + g1 * g1))
                    )
                last[0] = qb
                last[1] = qc
                last[2] = Lb
                last[3] = Lc
            x0, x1, x2, x3 = qdot
            yb, yc = Lb * x1, Lc * x2  # piston speeds
            return (
                (disp * x0 if x0 > 0.0 else -disp * x0)
                + (pb * yb if yb > 0.0 else -rb * yb)
                + (pc * yc if yc > 0.0 else -rc * yc)
                + (pd * x3 if x3 > 0.0 else -rd * x3)
                + 0.0  # no -0.0 at rest
            )

        return flow

    def _inner_speeds(self) -> list[float]:
        """Speeds each joint may have at every configuration the resolver accepts (the
        limits and the tolerance past them) [rad/s, m/s]: the cylinders' over their largest
        lever arm on a fine grid, less 0.1 % (the lever arm is smooth: between grid points
        it exceeds the grid's largest by far less)."""
        lo, up = self.crane.lower, self.crane.upper
        out = [self.slew.max_speed if self.slew.max_speed is not None else math.inf]
        for k, lever, cyl in (
            (1, self._lever_b, self.main_boom),
            (2, self._lever_c, self.outer_boom),
        ):
            qs = np.linspace(lo[k] - LIMIT_TOLERANCE, up[k] + LIMIT_TOLERANCE, 4001)
            out.append(cyl.max_speed / (max(abs(lever(float(x))) for x in qs) * 1.001))
        out.append(self.telescope.max_speed)
        return out

    def _check_ranges(self) -> None:
        """Over each boom joint's range (and the drift past its limits the resolver
        accepts): the linkage assembles, the lever arm keeps its sign; within the range the
        travel fits the stroke."""
        lo, up = self.crane.lower, self.crane.upper
        for k, (name, drive) in enumerate(zip(("main_boom", "outer_boom"), self._drives), 1):
            qs = np.linspace(lo[k] - LIMIT_TOLERANCE, up[k] + LIMIT_TOLERANCE, 421)
            lengths, levers = np.array([drive.length_and_lever(float(q)) for q in qs]).T
            if not np.all(np.isfinite(lengths) & np.isfinite(levers)):
                raise InvalidInput(f"the {name} linkage does not assemble over the joint's range")
            if not (np.all(levers > 1e-3) or np.all(levers < -1e-3)):
                raise InvalidInput(
                    f"the {name} cylinder's lever arm changes sign or vanishes over the joint's "
                    f"range ({levers.min():.3g}..{levers.max():.3g} m/rad)"
                )
            nominal = [drive.length_and_lever(float(q))[0] for q in np.linspace(lo[k], up[k], 401)]
            travel = max(nominal) - min(nominal)
            if travel > drive.cyl.stroke + 1e-9:
                raise InvalidInput(
                    f"the {name} cylinder must travel {travel:.3f} m over the joint's range, "
                    f"more than its stroke {drive.cyl.stroke} m"
                )
        if up[3] - lo[3] > self.telescope.stroke + 1e-9:
            raise InvalidInput(
                f"the telescope's range {up[3] - lo[3]:.3f} m exceeds its cylinder's stroke"
            )

    # -- at a configuration -------------------------------------------------------------
    def cylinder_lengths(self, q: Sequence[float]) -> tuple[float, float, float]:
        """Lengths of the main-boom and outer-boom cylinders [m], and the telescope's
        extension q_d [m] (its cylinder's length less a constant)."""
        lb, _ = self._drives[0].length_and_lever(float(q[1]))
        lc, _ = self._drives[1].length_and_lever(float(q[2]))
        return lb, lc, float(q[3])

    def lever_arms(self, q: Sequence[float]) -> tuple[float, float, float]:
        """dl/dq of the main-boom, outer-boom [m/rad] and telescope [m/m] cylinders."""
        Lb, Lc = self._levers(q)
        return Lb, Lc, 1.0

    def joint_speed_limits(self, q: Sequence[float]) -> list[float]:
        """Each joint's top speed from its actuator [rad/s, rad/s, rad/s, m/s]: the
        cylinder's top speed over its lever arm (the slew's: its motor's, or inf)."""
        Lb, Lc = self._levers(q)
        slew, _, _, vd = self._inner
        return [slew, self.main_boom.max_speed / abs(Lb), self.outer_boom.max_speed / abs(Lc), vd]

    def flow_coefficients(self, q: Sequence[float]) -> tuple[list[float], list[float]]:
        """(a, b) [L/min per rad/s or m/s]: joint k needs max(a_k q̇_k, -b_k q̇_k) L/min."""
        disp = self.slew.displacement * LITRES_PER_MINUTE
        (pb, rb), (pc, rc), (pd, rd) = self._areas
        Lb, Lc = self._levers(q)
        # q̇ > 0 extends a cylinder of lever arm > 0 (piston side), retracts one of < 0
        ab, bb = (pb * Lb, rb * Lb) if Lb >= 0.0 else (-rb * Lb, -pb * Lb)
        ac, bc = (pc * Lc, rc * Lc) if Lc >= 0.0 else (-rc * Lc, -pc * Lc)
        return [disp, ab, ac, pd], [disp, bb, bc, rd]

    def flows(self, q: Sequence[float], qdot: Sequence[float]) -> list[float]:
        """Flow each actuator needs for joint velocities ``qdot`` [L/min]: slew motor,
        main-boom, outer-boom and telescope cylinders."""
        a, b = self.flow_coefficients(q)
        return [max(ak * x, -bk * x) for ak, bk, x in zip(a, b, qdot)]

    def flow(self, q: Sequence[float], qdot: Sequence[float]) -> float:
        """Total flow the pump must deliver for joint velocities ``qdot`` [L/min]: the
        piston area times an extending cylinder's speed, the annulus area times a
        retracting one's, the slew motor's displacement times its speed
        (:attr:`flow_function` is the same as a plain function, for a caller at every
        tick)."""
        return self.flow_function(q, qdot)

    def cylinder_speeds(
        self, q: Sequence[float], qdot: Sequence[float]
    ) -> tuple[float, float, float]:
        """Piston speeds l̇ of the main-boom, outer-boom and telescope cylinders [m/s]."""
        Lb, Lc, Ld = self.lever_arms(q)
        return Lb * float(qdot[1]), Lc * float(qdot[2]), Ld * float(qdot[3])

    def limits(self) -> tuple[Limit, ...]:
        """The resolver limits of this model: cylinder speeds and the pump's flow."""
        return CylinderSpeedLimit(self), PumpFlowLimit(self)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_dict(cls, spec: dict[str, Any], crane: CraneModel | None = None) -> HydraulicModel:
        """A model from the tables of its TOML form (docs/hydraulics.md)."""
        try:
            return cls(
                main_boom=_cylinder(spec["main_boom"], "main_boom"),
                outer_boom=_cylinder(spec["outer_boom"], "outer_boom"),
                telescope=_cylinder(spec["telescope"], "telescope"),
                slew=SlewMotor(
                    float(spec["slew"]["displacement_l_rad"]) / 1000.0,
                    None
                    if spec["slew"].get("max_speed_rad_s") is None
                    else float(spec["slew"]["max_speed_rad_s"]),
                ),
                pump_max_flow=float(spec["pump"]["max_flow_l_min"]),
                crane=crane,
            )
        except KeyError as exc:
            raise InvalidInput(f"hydraulic model lacks {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InvalidInput):
                raise
            raise InvalidInput(f"hydraulic model: {exc}") from exc

    @classmethod
    def from_file(cls, path: str | Path, crane: CraneModel | None = None) -> HydraulicModel:
        """A model from a TOML file (docs/hydraulics.md); ``crane``: the crane its points
        refer to (default: the bundled crane)."""
        path = Path(path)
        try:
            spec = tomllib.loads(path.read_text())
        except OSError as exc:
            raise InvalidInput(f"cannot read hydraulic model {path}: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise InvalidInput(f"hydraulic model {path} is not valid TOML: {exc}") from exc
        return cls.from_dict(spec, crane)

    @classmethod
    def default(cls) -> HydraulicModel:
        """The bundled crane's hydraulics (figures and their sources: docs/hydraulics.md)."""
        from importlib import resources

        text = (
            resources.files("craneassist.kinematics") / "data" / "fc12_xt28_hydraulics.toml"
        ).read_text()
        return cls.from_dict(tomllib.loads(text))

    def __repr__(self) -> str:
        return f"HydraulicModel(pump_max_flow={self.pump_max_flow:g} L/min, crane={self.crane!r})"


def _cylinder(t: dict[str, Any], name: str) -> Cylinder:
    link = t.get("linkage")
    linkage = None
    if link is not None:
        linkage = Linkage(
            pivot=_vec3(link["pivot_m"], f"{name}.linkage.pivot_m"),
            rocker=float(link["rocker_m"]),
            link=float(link["link_m"]),
            elbow=1 if int(link.get("elbow", 1)) >= 0 else -1,
        )
    return Cylinder(
        bore=float(t["bore_mm"]) / 1000.0,
        rod=float(t["rod_mm"]) / 1000.0,
        stroke=float(t["stroke_m"]),
        max_speed=float(t["max_speed_m_s"]),
        base=None if "base_m" not in t else _vec3(t["base_m"], f"{name}.base_m"),
        end=None if "end_m" not in t else _vec3(t["end_m"], f"{name}.end_m"),
        linkage=linkage,
    )


class CylinderSpeedLimit(BoxLimit):
    """Each joint within the speed its actuator allows at q (:meth:`HydraulicModel.joint_speed_limits`)."""

    name = "cylinder_speed"

    def __init__(self, model: HydraulicModel):
        self.model = model

    def box(self, q: list[float], dt: float) -> tuple[list[float], list[float]]:
        hi = self.model.joint_speed_limits(q)
        return [-x for x in hi], hi

    def inner(self, dt: float) -> tuple[list[float], list[float]]:
        hi = list(self.model._inner)
        return [-x for x in hi], hi


class PumpFlowLimit(Limit):
    """The flow all joints need together within the pump's (:meth:`HydraulicModel.flow`):
    ``Σ_k max(a_k q̇_k, -b_k q̇_k) <= Q``, as one row per sign pattern of q̇ [L/min].

    The flow is evaluated in scalar arithmetic (:attr:`Limit.scalar`): the resolver checks
    the tip task's motion against it directly, and its 2-variable problem takes only the
    rows of the sign patterns the plane of motions crosses (at most 5 of the 16).
    """

    name = "pump_flow"
    scalar = True

    def __init__(self, model: HydraulicModel):
        self.model = model
        self._flow = model.flow_function
        self._Q = model.pump_max_flow

    #: Row m, joint k: moving backwards (-b_k) where bit k of m is set, else forwards (a_k).
    _BACK = np.array([[(m >> k) & 1 == 1 for k in range(4)] for m in range(16)])

    def compute_qp_inequalities(self, q: Sequence[float], dt: float) -> Constraint:
        a, b = self.model.flow_coefficients(q)
        G = np.where(self._BACK, -np.array(b), np.array(a))
        return Constraint(G, np.full(16, self.model.pump_max_flow))

    def scale(self, q: list[float], qdot: list[float], dt: float) -> float:
        f = self._flow(q, qdot)
        Q = self._Q
        return 1.0 if f <= Q else Q / f  # the flow is positively homogeneous in q̇

    def binds(self, q: list[float], qdot: list[float], dt: float) -> bool:
        Q = self._Q
        return self._flow(q, qdot) >= Q - 1e-9 * (1.0 + Q)

    def plane_rows(
        self, q: list[float], n: list[float], p: list[float], dt: float
    ) -> list[tuple[float, float, float]]:
        # Over s > 0, q̇ = s (t n + p) with t = u / s: joint k changes direction where
        # t n_k + p_k = 0. Between those (at most 4) values of t the sign pattern is fixed
        # and its row is the flow there; the rays s = 0 are the ends t -> ±inf. From
        # t = -inf, each joint's turn adds (a_k + b_k) |n_k| (1, p_k / n_k) to the row.
        a, b = self.model.flow_coefficients(q)
        cu = cs = 0.0
        turns = []
        for ak, bk, nk, pk in zip(a, b, n, p):
            if nk > 0.0:  # backwards at t = -inf
                cu -= bk * nk
                cs -= bk * pk
                turns.append((-pk / nk, (ak + bk) * nk, (ak + bk) * pk))
            elif nk < 0.0:  # forwards at t = -inf
                cu += ak * nk
                cs += ak * pk
                turns.append((-pk / nk, -(ak + bk) * nk, -(ak + bk) * pk))
            else:
                cs += ak * pk if pk > 0.0 else -bk * pk
        Q = self._Q
        rows = [(cu, cs, Q)]
        turns.sort()
        for _, du, ds in turns:
            cu += du
            cs += ds
            rows.append((cu, cs, Q))
        return rows
