r"""The fence around the whole crane: the grapple (with its swing) and the boom links kept
out of every keep-out volume, inside the reach and clear of the terrain under them.

The crane's parts are balls (:mod:`craneassist.bridge.bodies`): the grapple's ball of
radius L around the tip (near a keep-out or the reach, with the grapple measured, its swing
bound, :meth:`CraneFence.grapple_ball`, and the tip's acceleration capped), and balls
covering each boom link's capsule. For ball k with
centre :math:`c_k(q)`, radius :math:`\rho_k` and Jacobian :math:`J_k`, and each zone, the
barrier value h [m] (positive where allowed) is

- keep-out: the centre's signed distance to the volume, less ρ and the zone file's margin;
- reach: the maximum reach less the centre's horizontal distance from the slew axis and ρ;
- ground: the centre's height less ρ, the clearance and an upper bound of the terrain
  under the ball and as far as it can travel in one horizon
  (:meth:`~craneassist.bridge.heightmap.HeightMap.envelope`),

and its joint-space gradient :math:`G = \nabla h^\top J_k` (4,) gives :math:`\dot h = G\,\dot q`.

**Reserve.** A command acts over the horizon T = tick + delay after the state it was
computed from (delay 0 on the crane itself, one tick plus transport at the mixer), and the
drives cannot stop at once. Per row and joint j, with :math:`u_j` the joint's speed
towards the boundary (measured, positive approaching), :math:`a_j` the deceleration its
drive can give (effort less gravity, over the joint's inertia with the measured load, from
the URDF by Pinocchio) and :math:`\delta_j` its tracking band (how far a drive may run past
its integrated commands), the worst it can still travel towards the boundary, accelerating
towards it for T (up to its speed limit :math:`\bar v_j`) and then braking, is

.. math::  D_j = \Big(\int_0^T v_j\,dt\Big)_+ + \frac{v_j(T)_+^2}{2 a_j} + \delta_j,
           \quad v_j(t) = \min(u_j + a_j t,\ \max(\bar v_j, u_j))

and the row's reserve is :math:`S = \sum_j |G_j| D_j + e`, with e the second-order term
of the ball's curved path over T. The barrier works on h' = h − S:

.. math::  G\,\dot q \ge -\gamma \max(h', 0)

so a boundary is approached no faster than γh', never once the reserve is used up, and
where the reserve exceeds h the command may not approach at all (the drives brake).

**Where it acts.** :meth:`CraneFence.at_state` gives the rows at a state: in tip space
(``A v_tip <= b``, through the resolver's weighted pseudo-inverse at q; the mixer
projects commands onto them with a QP, as the tip-only fence does) and in joint space
(``G q̇ <= h``): :meth:`CraneFence.limit` is a resolver limit with these rows, so on the
crane every joint velocity the resolver sends keeps them exactly, whatever it does with
the crane's redundancy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from craneassist.bridge.bodies import GRAPPLE, CraneBodies, swing_ball
from craneassist.bridge.config import CraneFenceConfig
from craneassist.bridge.geofence import FenceAt, GeoFence
from craneassist.bridge.heightmap import HeightMap
from craneassist.bridge.zones import Box, KeepOut
from craneassist.errors import InvalidInput
from craneassist.kinematics.limits import Constraint, Limit
from craneassist.kinematics.types import as_vector

if TYPE_CHECKING:
    from craneassist.kinematics.crane_model import CraneModel
    from craneassist.kinematics.resolver import CartesianResolver

GRAVITY = 9.81  # [m/s^2]
#: The slowest deceleration a drive is credited with [rad/s^2 or m/s^2] (one that cannot
#: hold its load gets this, and a reserve to match).
MIN_DECELERATION = 1e-3


@dataclass(frozen=True)
class FenceRows:
    """The fence's barrier rows at one state (see the module docstring).

    Attributes:
        names: ``"<ball>:<zone>"`` per row, e.g. ``"grapple:person"``, ``"main_boom[4]:cab"``.
        h: barrier values [m]; reserve: their reserves S [m].
        G: (m, 4) joint-space gradients dh/dq.
        cap: near a zone with the grapple's swing bound in use, the bound on each tip
            velocity component [m/s] the command must keep (else None).
    """

    names: tuple[str, ...]
    h: np.ndarray
    reserve: np.ndarray
    G: np.ndarray
    cap: np.ndarray | None = None


class CraneFenceAt(FenceAt):
    """The whole-crane fence's constraints at one state: the tip-space rows ``A v <= b``
    (filtered like :class:`~craneassist.bridge.geofence.FenceAt`) and the joint-space rows
    ``G q̇ <= hq`` [m/s] the resolver keeps (:class:`FenceLimit`)."""

    def __init__(self, fence: CraneFence, q, rows: FenceRows, A, b, G, hq):
        super().__init__(fence.zones, rows.names, A, b)
        self.q = np.array(q, dtype=float)
        self.rows = rows
        self.G, self.hq = G, hq


class FenceLimit(Limit):
    """The fence as a resolver limit (:mod:`craneassist.kinematics.limits`): the rows of the
    newest :meth:`CraneFence.at_state` given to :meth:`use`, or computed at q from rest."""

    name = "geofence"

    def __init__(self, fence: CraneFence):
        self.fence = fence
        self.at: CraneFenceAt | None = None

    def use(self, at: CraneFenceAt) -> None:
        """The rows to give the resolver while it solves at ``at.q``."""
        self.at = at

    def compute_qp_inequalities(self, q, dt: float) -> Constraint:
        at = self.at
        if at is None or not np.allclose(at.q, np.asarray(q, dtype=float), atol=1e-9):
            at = self.at = self.fence.at_state(q)
        return Constraint(at.G, at.hq)


class CraneFence:
    """Keep-out volumes, reach and terrain clearance for the grapple and the boom links.

    Args:
        zones: the zones (a :class:`~craneassist.bridge.geofence.GeoFence`: keep-outs,
            reach, ground clearance, barrier rate γ and margin).
        crane: the crane model (default: the bundled crane).
        terrain: the ground (default: level at 0 m, or what the zone file says).
        config: timing, drives and ball spacing.
        delay: age of the state when the command starts to act [s]: 0 on the crane, one
            tick plus transport at the mixer (:meth:`for_mixer`).
    """

    def __init__(
        self,
        zones: GeoFence,
        crane: CraneModel | None = None,
        terrain: HeightMap | None = None,
        config: CraneFenceConfig | None = None,
        delay: float = 0.0,
    ):
        import pinocchio as pin

        from craneassist.kinematics.crane_model import CraneModel
        from craneassist.kinematics.resolver import ResolverConfig, default_limits

        if not isinstance(zones, GeoFence):
            raise InvalidInput(f"zones must be a GeoFence, got {type(zones).__name__}")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise InvalidInput(f"delay must be a finite number >= 0 s, got {delay!r}")
        self.zones = zones
        self.config = cfg = config or CraneFenceConfig()
        self.delay = float(delay)
        self.crane = crane or CraneModel.default()
        self.bodies = CraneBodies(self.crane, cfg.spacing)
        self.terrain = terrain if terrain is not None else HeightMap.flat(zones.ground_height)
        self._pin = pin
        self._data = self.crane.model.createData()
        vmax = np.minimum(cfg.max_joint_speed, self.crane.max_velocity)
        self.max_speed = np.where(np.isfinite(vmax) & (vmax > 0), vmax, cfg.max_joint_speed)
        self.effort = np.asarray(self.crane.effort, dtype=float)
        rc = ResolverConfig(dt=cfg.tick, max_joint_speed=cfg.max_joint_speed)
        self._weights = default_limits(self.crane, rc)[0].weights
        m = self.crane.model
        self._idx_q = [m.joints[m.getJointId(j)].idx_q for j in self.crane.joint_names]
        self._revolute = np.array(
            [
                m.joints[m.getJointId(j)].shortname().startswith("JointModelR")
                for j in self.crane.joint_names
            ]
        )
        self._revolute_ids = [
            m.getJointId(j) for j, r in zip(self.crane.joint_names, self._revolute) if r
        ]
        self._qfull = np.zeros(m.nq)

    @property
    def horizon(self) -> float:
        """T = tick + delay [s]: how long after its state a command may still act."""
        return self.config.tick + self.delay

    @classmethod
    def from_file(
        cls,
        path: str | Path,
        crane: CraneModel | None = None,
        config: CraneFenceConfig | None = None,
        delay: float = 0.0,
    ) -> CraneFence:
        """The fence of a zone file (see docs/bridge.md) on ``crane``; ``config`` None: the
        defaults with the file's ``[crane]`` settings."""
        zones = GeoFence.from_file(path)
        if config is None:
            config = CraneFenceConfig(**{k: float(v) for k, v in zones.crane.items()})
        return cls(zones, crane, config=config, delay=delay)

    def for_mixer(self) -> CraneFence:
        """The same fence acting on states one tick plus transport old (the mixer's)."""
        cfg = self.config
        return CraneFence(self.zones, self.crane, self.terrain, cfg, cfg.tick + cfg.transport)

    def with_terrain(self, terrain: HeightMap) -> CraneFence:
        """The same fence on other ground (the bodies and dynamics are shared)."""
        other = object.__new__(CraneFence)
        other.__dict__.update(self.__dict__)
        other.terrain = terrain
        return other

    def warm_up(self) -> None:
        """Solve one projection QP (imports and first-call costs at start-up)."""
        self.zones.warm_up()

    # -- dynamics -------------------------------------------------------------------------------
    def decelerations(self, q, load: float = 0.0) -> np.ndarray:
        """The deceleration each drive (a)-(d) can give at ``q`` [rad/s², m/s²]: its effort
        less the gravity load, over the joint's inertia, with ``load`` (the load cell's
        reading, a fraction of the hanging mass, at most the rated load) as a point mass at
        the tip."""
        pin, model, data = self._pin, self.crane.model, self._data
        self._qfull[self._idx_q] = np.asarray(q, dtype=float)
        M = pin.crba(model, data, self._qfull)
        g = pin.computeGeneralizedGravity(model, data, self._qfull)
        diag = np.array([M[i, i] for i in self._idx_q])
        grav = np.abs(np.asarray(g)[self._idx_q])
        cfg = self.config
        mass = min(max(0.0, float(load)) * cfg.hanging_mass, cfg.rated_load)
        if mass > 0.0:
            J = self.crane.tip_jacobian(q)
            diag = diag + mass * np.sum(J * J, axis=0)
            grav = grav + mass * GRAVITY * np.abs(J[2])
        return np.maximum((self.effort - grav) / diag, MIN_DECELERATION)

    # -- the rows ---------------------------------------------------------------------------------
    def _barriers(self, P, J, rad, labels, qd, a, pivots) -> FenceRows:
        """The rows of balls (centres P (m, 3), Jacobians J (m, 3, 4), radii, labels) at
        joint speeds ``qd`` with drive decelerations ``a`` and the revolute joints at
        ``pivots`` (r, 3) [m]."""
        z = self.zones
        names: list[str] = []
        hs: list[np.ndarray] = []
        grads: list[np.ndarray] = []  # world-frame gradients (m, 3) of h at each centre
        for k in z.keepouts:
            d, g = distances(k, P)
            names += [f"{n}:{k.name}" for n in labels]
            hs.append(d - rad - z.config.margin)
            grads.append(g)
        if z.max_reach is not None:
            dxy = P[:, :2] - np.asarray(z.axis)
            rho = np.hypot(dxy[:, 0], dxy[:, 1])
            er = dxy / np.maximum(rho, 1e-12)[:, None]
            names += [f"{n}:reach" for n in labels]
            hs.append(z.max_reach - rho - rad)
            grads.append(np.column_stack([-er, np.zeros(len(P))]))
        T = self.horizon
        if z.ground_clearance is not None:
            # how far each ball can travel horizontally in T at its joints' speeds
            vT = np.minimum(np.abs(qd) + a * T, self.max_speed)
            look = T * np.sum(np.linalg.norm(J[:, :2, :], axis=1) * vT, axis=1)
            zbar, gxy = self.terrain.envelope(P[:, 0], P[:, 1], rad + look)
            names += [f"{n}:ground" for n in labels]
            hs.append(P[:, 2] - rad - z.ground_clearance - zbar)
            grads.append(np.column_stack([-gxy, np.ones(len(P))]))
        if not names:
            return FenceRows((), np.zeros(0), np.zeros(0), np.zeros((0, 4)))
        h = np.concatenate(hs)
        ball = np.tile(np.arange(len(P)), len(hs))
        G = np.einsum("mi,mij->mj", np.concatenate(grads), J[ball])
        # the reserve: per joint, the worst travel towards the boundary (module docstring)
        D = approach_reserve(-np.sign(G) * qd[None, :], a, self.max_speed, T)
        D = D + self.config.tracking
        # the second-order term of each ball's path over T: centripetal and Coriolis, with
        # the revolute joints' speeds summed and R the ball's distance from their axes
        vT = np.minimum(np.abs(qd) + a * T, self.max_speed + np.abs(qd))
        omega = float(np.sum(vT[self._revolute]))
        ext = float(np.sum(vT[~self._revolute]))
        R = np.max(np.linalg.norm(P[:, None, :] - pivots[None], axis=2), axis=1)
        curve = 0.5 * T * T * (omega * omega * R + 2.0 * omega * ext)
        reserve = np.sum(np.abs(G) * D, axis=1) + curve[ball]
        return FenceRows(tuple(names), h, reserve, G)

    def rows(self, q, qdot=None, load: float = 0.0, grapple=None, grapple_vel=None) -> FenceRows:
        """Every barrier row at joint positions ``q`` [rad, m] and speeds ``qdot`` (default
        at rest) with ``load`` (see :meth:`decelerations`); ``grapple`` and ``grapple_vel``,
        the measured grapple point [m] and its velocity [m/s], shrink the grapple's ball
        near the zones (:meth:`grapple_ball`), where the tip's acceleration is then capped
        (:attr:`FenceRows.cap`)."""
        # a joint pressed past its limit (the physics gives a little) counts as at the limit,
        # as the crane's resolver takes it
        q = np.clip(as_vector(q, 4, "q"), self.crane.lower, self.crane.upper)
        qd = np.zeros(4) if qdot is None else np.asarray(qdot, dtype=float).reshape(4)
        if not np.all(np.isfinite(qd)):
            raise InvalidInput("qdot must be 4 finite numbers")
        P, J = self.bodies.points(q)
        a = self.decelerations(q, load)
        pivots = self._pivots(q)
        rows = self._barriers(P, J, self.bodies.radius, self.bodies.names, qd, a, pivots)
        if grapple is None or grapple_vel is None:
            return rows
        # near a keep-out or the reach, the grapple's ball from its swing and a capped tip
        # acceleration (on the ground the ball of radius L is as tight: its lowest point is
        # where the grapple hangs)
        first = np.array(
            [n.startswith(GRAPPLE + ":") and not n.endswith(":ground") for n in rows.names]
        )
        # the ball of radius L holds the grapple whatever its swing; where it keeps more than
        # a tick's travel from every keep-out and the reach, nothing more is needed
        h_full = (rows.h - rows.reserve)[first]
        tick_travel = self.config.tick * np.sum(np.abs(rows.G[first]) * self.max_speed, axis=1)
        if not np.any(h_full <= tick_travel):
            return rows
        c, r = self.grapple_ball(J[0], P[0], qd, a, grapple, grapple_vel)
        tight = self._barriers(c[None, :], J[:1], np.array([r]), (GRAPPLE,), qd, a, pivots)
        mine = np.array([not n.endswith(":ground") for n in tight.names])
        tight = FenceRows(
            tuple(n for n, k in zip(tight.names, mine) if k),
            tight.h[mine],
            tight.reserve[mine],
            tight.G[mine],
        )
        keep = ~first
        v_tip = J[0] @ qd
        cap = np.abs(v_tip) + self.config.acceleration * self.config.tick
        return FenceRows(
            tight.names + tuple(n for n, k in zip(rows.names, keep) if k),
            np.concatenate([tight.h, rows.h[keep]]),
            np.concatenate([tight.reserve, rows.reserve[keep]]),
            np.vstack([tight.G, rows.G[keep]]),
            cap,
        )

    def grapple_ball(self, J_tip, tip, qd, a, grapple, grapple_vel) -> tuple[np.ndarray, float]:
        """The grapple's ball (centre [m], radius [m]) at a state near a zone, where the
        tip's acceleration is capped at ``config.acceleration`` per axis: the swing bound of
        :func:`~craneassist.bridge.bodies.swing_ball` with the speed the tip can still gain
        over the horizon (capped) and shed when it stops (its joints' speeds through the
        tip Jacobian's columns, summed)."""
        T = self.horizon
        gain = math.sqrt(3.0) * self.config.acceleration * T
        shed = float(np.sum(np.linalg.norm(J_tip, axis=0) * np.abs(qd)))
        v_rel = np.asarray(grapple_vel, dtype=float) - J_tip @ qd
        lmin, lmax = self.bodies.grapple_reach
        return swing_ball(tip, grapple, v_rel, shed + 2.0 * gain, lmin, lmax)

    def _pivots(self, q) -> np.ndarray:
        """(r, 3) world positions of the revolute joints at ``q`` [m]."""
        pin, model, data = self._pin, self.crane.model, self._data
        self._qfull[self._idx_q] = np.asarray(q, dtype=float)
        pin.forwardKinematics(model, data, self._qfull)
        return np.array([data.oMi[j].translation for j in self._revolute_ids])

    def tip_map(self, q) -> np.ndarray:
        """(4, 3) the resolver's weighted pseudo-inverse at ``q``: the joint velocity
        [rad/s, m/s] it gives a tip velocity [m/s] where no limit binds."""
        q = np.asarray(q, dtype=float)
        J = self.crane.tip_jacobian(q)
        W = np.diag(self._weights(q.tolist()))
        return W @ J.T @ np.linalg.inv(J @ W @ J.T + 1e-9 * np.eye(3))

    def at_state(
        self, q, qdot=None, load: float = 0.0, grapple=None, grapple_vel=None
    ) -> CraneFenceAt:
        """The constraints at a state (see :meth:`rows` and :class:`CraneFenceAt`); rows
        that no joint velocity within the speed limits can bind are left out."""
        q = np.clip(as_vector(q, 4, "q"), self.crane.lower, self.crane.upper)
        rows = self.rows(q, qdot, load, grapple, grapple_vel)
        gamma = self.zones.config.gamma
        hq = gamma * np.maximum(rows.h - rows.reserve, 0.0)
        reach = np.sum(np.abs(rows.G) * self.max_speed, axis=1)
        keep = hq <= reach
        G = -rows.G[keep]
        sel = FenceRows(
            tuple(n for n, k in zip(rows.names, keep) if k),
            rows.h[keep],
            rows.reserve[keep],
            rows.G[keep],
        )
        A = G @ self.tip_map(q) if len(G) else np.zeros((0, 3))
        b = hq[keep]
        if rows.cap is not None:  # |v_i| <= cap_i: the tip gains no more speed than that
            A = np.vstack([A, np.eye(3), -np.eye(3)])
            b = np.concatenate([b, rows.cap, rows.cap])
            sel = FenceRows(sel.names + ("grapple:acceleration",) * 6, sel.h, sel.reserve, sel.G)
        return CraneFenceAt(self, q, sel, A, b, G, hq[keep])

    def limit(self) -> FenceLimit:
        """A resolver limit with this fence's joint-space rows (see :class:`FenceLimit`)."""
        return FenceLimit(self)


def approach_reserve(u, a, vmax, T: float) -> np.ndarray:
    """The farthest a joint can still travel towards a boundary [rad or m]: moving towards it
    at ``u`` now (negative: away) [rad/s or m/s], it may speed up towards it at its drive's
    ``a`` [rad/s² or m/s²] up to ``vmax`` for ``T`` [s], then brakes at ``a`` to a stop
    (arrays broadcast)."""
    u = np.asarray(u, dtype=float)
    a = np.broadcast_to(np.asarray(a, dtype=float), u.shape)
    vmax = np.broadcast_to(np.asarray(vmax, dtype=float), u.shape)
    top = np.maximum(vmax, u)  # a joint already past its bound does not speed up further
    t1 = np.clip((top - u) / a, 0.0, T)  # time to reach the bound
    travel = u * t1 + 0.5 * a * t1 * t1 + top * (T - t1)
    # moving away first, the worst is the later end (position is convex in t): clip at 0
    end_speed = u + a * t1
    return np.maximum(travel, 0.0) + np.maximum(end_speed, 0.0) ** 2 / (2.0 * a)


def distances(k: KeepOut, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances (m,) [m] of points ``P`` (m, 3) to keep-out ``k`` (negative inside)
    and their unit gradients (m, 3): ``k.signed_distance`` for many points at once."""
    P = np.asarray(P, dtype=float)
    if isinstance(k, Box):
        c, half = 0.5 * (k.min + k.max), 0.5 * (k.max - k.min)
        d = P - c
        qv = np.abs(d) - half
        out = np.maximum(qv, 0.0)
        n = np.linalg.norm(out, axis=1)
        inside = n <= 0.0
        g = np.sign(d) * out / np.maximum(n, 1e-300)[:, None]
        i = np.argmax(qv, axis=1)
        gi = np.zeros_like(P)
        gi[np.arange(len(P)), i] = np.where(d[np.arange(len(P)), i] >= 0.0, 1.0, -1.0)
        dist = np.where(inside, qv[np.arange(len(P)), i], n)
        return dist, np.where(inside[:, None], gi, g)
    dxy = P[:, :2] - k.center
    rho = np.hypot(dxy[:, 0], dxy[:, 1])
    radial = rho - k.radius
    zc = 0.5 * (k.z[0] + k.z[1])
    vert = np.abs(P[:, 2] - zc) - 0.5 * (k.z[1] - k.z[0])
    er = np.where(rho[:, None] > 1e-12, dxy / np.maximum(rho, 1e-300)[:, None], [1.0, 0.0])
    ez = np.where(P[:, 2] >= zc, 1.0, -1.0)
    a, b = np.maximum(radial, 0.0), np.maximum(vert, 0.0)
    n = np.hypot(a, b)
    outside = n > 0.0
    nn = np.maximum(n, 1e-300)
    g_out = np.column_stack([er[:, 0] * a / nn, er[:, 1] * a / nn, ez * b / nn])
    side = radial >= vert
    g_in = np.where(
        side[:, None],
        np.column_stack([er, np.zeros(len(P))]),
        np.column_stack([np.zeros((len(P), 2)), ez]),
    )
    dist = np.where(outside, n, np.maximum(radial, vert))
    return dist, np.where(outside[:, None], g_out, g_in)


def with_limit(resolver: CartesianResolver, limit: Limit) -> CartesianResolver:
    """A resolver like ``resolver`` (crane, backend, config, limits, hydraulics) that also
    keeps ``limit``."""
    from craneassist.kinematics.resolver import CartesianResolver

    hyd = getattr(resolver, "hydraulics", None)
    base = tuple(resolver.limits)
    kwargs = {}
    if hyd is not None:  # the resolver appends its hydraulics' limits to those it is given
        base = base[: len(base) - len(hyd.limits())]
        kwargs["hydraulics"] = hyd
    return CartesianResolver(
        resolver.crane, resolver.solver, resolver.config, limits=(*base, limit), **kwargs
    )


__all__ = [
    "GRAPPLE",
    "CraneFence",
    "CraneFenceAt",
    "FenceLimit",
    "FenceRows",
    "approach_reserve",
    "distances",
    "with_limit",
]
