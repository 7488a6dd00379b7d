"""The Cartesian velocity resolver: desired crane-tip velocity -> joint velocities (a)-(d).

The paper resolves the 3 tip components over 4 joints with a weighted pseudo-inverse,
q̇ = W Jᵀ (J W Jᵀ)⁻¹ v, with articulation weights W (:mod:`.weights`). Here that is posed
as a QP over (q̇, s), s in [0, 1] the fraction of the command achieved (:mod:`.qp`): the
tip moves along the command or slower along it, never elsewhere, and every limit
(:mod:`.limits`) holds. One solve, for every backend:

1. read q and v_tip (checked; errors name what is wrong);
2. the limits at q: articulation weights, the box ``lo <= q̇ <= hi`` of the box limits,
   the rows ``G q̇ <= h`` of the others (for the closed form, where every other limit is
   :attr:`~.limits.Limit.scalar`, no rows: each is asked about the motions it meets);
3. the tip task (:mod:`.tip`): the weighted, damped pseudo-inverse p of v_tip;
4. the QP: in closed form (``"analytic"``: q̇ = p where that is within the limits, else
   the 2-variable problem: :func:`.qp.solve_plane` for the box alone,
   :func:`.qp.solve_plane_dual` with the other limits' half-planes) or by a QP solver
   (:mod:`.qp_backends`) on :meth:`CartesianResolver.build_qp`'s problem;
5. the :class:`Resolution`.

The first case of the closed form, q̇ = p within the limits, is most ticks; on a crane of
the usual layout it computes p in closed form (:class:`.tip.ChainTip`, no Pinocchio call),
and checks p against the scalar limits (the hydraulic model's pump: p's flow, four
products) in plain floats. Everything else works from Pinocchio's Jacobian
(:class:`.tip.PinocchioTip`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics import qp as _qp
from craneassist.kinematics.config import ResolverConfig, default_limits
from craneassist.kinematics.crane_model import CraneModel
from craneassist.kinematics.limits import BoxLimit, JointBounds, Limit
from craneassist.kinematics.qp import ResolverQP, TipConstraints
from craneassist.kinematics.qp_backends import ANALYTIC, known_solvers, make_backend
from craneassist.kinematics.tip import ChainTip, PinocchioTip, TipStep
from craneassist.kinematics.types import as_vector

if TYPE_CHECKING:
    from craneassist.kinematics.hydraulics import HydraulicModel

#: Default backend: the closed form, exact for every active set and the fastest
#: (``craneassist bench resolver``).
DEFAULT_SOLVER = ANALYTIC

_F64 = np.dtype(np.float64)
_BOOL = np.dtype(bool)
_array, _zeros, _ndarray = np.array, np.zeros, np.ndarray
_NO_ROWS: tuple[np.ndarray | None, np.ndarray | None, list[str]] = (None, None, [])


class _Tick(NamedTuple):
    """What one solve derives from (q, v_tip): the tip task and the limits at q."""

    q: list[float]
    p: list[float]
    v: list[float]
    damped: bool
    terms: Any
    w: list[float]
    lo: list[float]
    hi: list[float]
    G: np.ndarray | None  # the rows G q̇ <= h of the limits that are not boxes
    h: np.ndarray | None
    row_limits: list[str]  # the name of each row's limit
    tips: TipConstraints | None
    scalars: tuple[Limit, ...]  # the limits that are not boxes where they are not rows


class Resolution(NamedTuple):
    """The answer of :meth:`CartesianResolver.solve`.

    Attributes:
        qdot: Joint velocity targets (a)-(d) [rad/s, rad/s, rad/s, m/s], within the limits.
        v_tip: Tip velocity these give, J q̇ [m/s], world frame.
        weights: Articulation weights used, in [weight_floor, 1].
        saturated: Which joints sit on a bound of the box limits, bool (4,).
        scale: Fraction of the (damped) command achieved, s in [0, 1].
        status: ``"tracked"`` (s = 1), ``"scaled"`` (0 < s < 1: slowed along v),
            ``"blocked"`` (no motion along v possible: stopped), ``"infeasible"`` (the tip
            constraints exclude even stopping: stopped), ``"failed"`` (a backend found no
            optimum: stopped).
        damped: True where singularity damping changed the command.
        solver: Backend that produced the answer.
        flow: Pump flow the answer needs [L/min] (with a hydraulic model; else ``None``).
        binding: Names of the limits (:attr:`Limit.name <.limits.Limit.name>`, or
            ``"tip_constraints"``) that hold the answer back where it is not ``"tracked"``;
            empty where the command is met.

    Immutable (a named tuple: cheap to build at every tick).
    """

    qdot: np.ndarray
    v_tip: np.ndarray
    weights: np.ndarray
    saturated: np.ndarray
    scale: float
    status: str
    damped: bool
    solver: str
    flow: float | None = None
    binding: tuple[str, ...] = ()


def _vector(x: Any, n: int, name: str) -> tuple[np.ndarray, list[float]]:
    """(array, list) of a finite (n,) float vector; fast for float64 ndarrays."""
    if type(x) is np.ndarray and x.dtype == _F64 and x.shape == (n,):
        xs = x.tolist()
        t = sum(xs)
        if t - t == 0.0:
            return x, xs
    arr = as_vector(x, n, name)  # raises with the precise complaint
    return arr, arr.tolist()


class CartesianResolver:
    """Turns a desired crane-tip velocity into joint velocity targets for joints (a)-(d).

    Args:
        crane: The crane model (Jacobian, limits).
        solver: ``"analytic"`` (default, closed form) or a qpsolvers name (``"osqp"``,
            ``"daqp"``, ``"proxqp"``, ...); see :func:`known_solvers`.
        config: Resolver parameters.
        limits: The limits the answer respects (:mod:`.limits`); by default
            :func:`default_limits`. The articulation weights come from the first
            :class:`ConfigurationLimit` among them (all 1 without one).
        hydraulics: A :class:`~craneassist.kinematics.hydraulics.HydraulicModel`: its
            cylinder-speed and pump-flow limits join the others, and each answer reports
            its flow.

    Raises:
        UnknownName: ``solver`` is not known; the message lists the known ones.
        InvalidInput: ``crane`` is not a :class:`CraneModel`, or a limit is not a :class:`Limit`.
    """

    def __init__(
        self,
        crane: CraneModel,
        solver: str = DEFAULT_SOLVER,
        config: ResolverConfig | None = None,
        limits: Sequence[Limit] | None = None,
        hydraulics: HydraulicModel | None = None,
    ):
        if not isinstance(crane, CraneModel):
            raise InvalidInput(f"crane must be a CraneModel, got {type(crane).__name__}")
        self.crane = crane
        self.config = cfg = config or ResolverConfig()
        self._backend = make_backend(solver, cfg.solver_settings)
        self.solver: str = solver
        self.limits: tuple[Limit, ...] = (
            default_limits(crane, cfg) if limits is None else tuple(limits)
        )
        self.hydraulics = hydraulics
        hydraulic_limits: tuple[Limit, ...] = ()
        if hydraulics is not None:
            hydraulic_limits = hydraulics.limits()
            self.limits += hydraulic_limits
        #: Where a command cannot be met: the largest fraction of it the limits allow
        #: (:attr:`ResolverConfig.fastest`; by default with a hydraulic model), else the
        #: trade-off of speed against joint cost with κ = ``config.scale_reward``.
        self.fastest: bool = hydraulics is not None if cfg.fastest is None else cfg.fastest
        for lim in self.limits:
            if not isinstance(lim, Limit):
                raise InvalidInput(f"limits must be Limit objects, got {type(lim).__name__}")
        self._box_limits = [lim for lim in self.limits if isinstance(lim, BoxLimit)]
        bounds = JointBounds(self._box_limits, cfg.dt)
        self._bounds = bounds.evaluate
        # the closed form's first try: within the inner boxes of the varying box limits
        # where each has one (the exact boxes only for a motion outside them)
        self._first_bounds = bounds.inner or bounds.evaluate
        self._others = [lim for lim in self.limits if not isinstance(lim, BoxLimit)]
        # The closed form asks limits that are not boxes in scalar arithmetic where each
        # can answer so (Limit.scalar), instead of building their rows.
        self._scalars: tuple[Limit, ...] = ()
        if self._backend is None and self._others and all(lim.scalar for lim in self._others):
            self._scalars = tuple(self._others)
        self._dt = cfg.dt
        self._flow = None if hydraulics is None else hydraulics.flow_function
        # The model's pump on the first case: the flow of p against the budget, the same
        # flow the answer reports (computed once; its scale() would compute it again).
        self._pump_max: float | None = None
        checked = self._scalars
        if self._flow is not None and hydraulics is not None:
            pumps = [lim for lim in hydraulic_limits if lim.name == "pump_flow"]
            if pumps and pumps[0] in checked:
                self._pump_max = hydraulics.pump_max_flow
                checked = tuple(lim for lim in checked if lim is not pumps[0])
        self._checks = tuple(lim.scale for lim in checked)
        self._tip = PinocchioTip(crane, cfg.singular_value, cfg.damping)
        self._step = self._tip.step
        # the closed form of the first case, on the usual crane layout, where the limits
        # that are not boxes (if any) are asked in scalar arithmetic
        self._first = None
        if (
            crane.chain is not None
            and self._backend is None
            and (not self._others or self._scalars)
        ):
            chain = ChainTip(crane.chain, cfg.singular_value, cfg.damping)
            self._first = chain.step
            self._chain_jacobian = chain.jacobian_rows
        tol = cfg.limit_tolerance
        self._accept = tuple(
            x
            for lo, up in zip(crane.lower.tolist(), crane.upper.tolist())
            for x in (lo - tol, up + tol)
        )

    @property
    def closed_form(self) -> bool:
        """True where commands within the limits are resolved in closed form (the crane has
        the usual layout, the backend is ``"analytic"`` and every limit is a box or
        :attr:`~.limits.Limit.scalar`)."""
        return self._first is not None

    # -- one tick ---------------------------------------------------------------------
    def _read(self, q: Any, v_tip: Any) -> tuple[list[float], list[float]]:
        """q and v_tip as lists of floats, or the error that names what is wrong with them."""
        qa, ql = _vector(q, 4, "q")
        _, vl = _vector(v_tip, 3, "v_tip")
        self.crane.check_configuration(qa, self.config.limit_tolerance)  # raises, naming the joint
        return ql, vl

    def _rows(self, q: list[float]) -> tuple[np.ndarray | None, np.ndarray | None, list[str]]:
        """G, h of the limits that are not boxes at q, and the name of each row's limit."""
        if not self._others:
            return _NO_ROWS
        parts = [lim.compute_qp_inequalities(q, self.config.dt) for lim in self._others]
        names = [lim.name for lim, c in zip(self._others, parts) for _ in range(len(c.h))]
        if len(parts) == 1:
            return parts[0].G, parts[0].h, names
        return np.vstack([c.G for c in parts]), np.concatenate([c.h for c in parts]), names

    def solve(self, q: Any, v_tip: Any, A: Any = None, b: Any = None) -> Resolution:
        """Joint velocity targets that move the crane tip at ``v_tip``, or slower along it.

        Args:
            q: Joint positions (a)-(d) [rad, rad, rad, m], shape (4,); may lie up to
                ``config.limit_tolerance`` past a limit (that joint then only moves inward).
            v_tip: Desired tip velocity [m/s], world frame, shape (3,).
            A, b: Optional tip-velocity constraints ``A @ v_tip <= b``, shapes (m, 3), (m,)
                [-, m/s], e.g. from a geo-fence; the tip slows down along v to meet them.

        Returns:
            A :class:`Resolution`; ``qdot`` satisfies every limit, by default
            ``|qdot| <= max_joint_speed`` and ``lower <= q + qdot * dt <= upper`` (a joint
            already past a limit: no further out).

        Raises:
            InvalidInput: a wrong shape or a non-finite value in q, v_tip, A or b.
            NotWithinConfigurationLimits: q lies further than the tolerance outside a limit.
        """
        # q and v_tip as lists: at once for float64 arrays within the limits (a wrong shape
        # fails the unpacking or, where rows unpack, the comparisons), else through _read,
        # which names what is wrong
        ql: Any = None
        if (
            type(q) is _ndarray
            and type(v_tip) is _ndarray
            and q.dtype is _F64
            and v_tip.dtype is _F64
        ):
            try:
                ql, vl = q.tolist(), v_tip.tolist()
                x0, x1, x2, x3 = ql
                v0, v1, v2 = vl
                t = v0 + v1 + v2
                L0, U0, L1, U1, L2, U2, L3, U3 = self._accept
                if not (
                    t - t == 0.0  # v finite; q finite and within tolerance of its limits
                    and L0 <= x0 <= U0
                    and L1 <= x1 <= U1
                    and L2 <= x2 <= U2
                    and L3 <= x3 <= U3
                ):
                    ql = None
            except (TypeError, ValueError):
                ql = None
        if ql is None:
            ql, vl = self._read(q, v_tip)
        if A is not None or b is not None or self._first is None:
            w, lo, hi = self._bounds(ql)
            step = self._step(ql, w, vl)
            return self._solve(self._tick(ql, w, lo, hi, step, A, b, not self._scalars))
        # The closed form's first case, most ticks: q̇ = p, s = 1 where p lies within the
        # box and the scalar limits (the tip task in closed form). A command they cut off
        # goes on to the QP proper, which works from Pinocchio's Jacobian.
        bounds = self._first_bounds  # the box, or the inner box (first try)
        w, lo, hi = bounds(ql)
        p, v, damped, v_p, _ = self._first(ql, w, vl)
        p0, p1, p2, p3 = p
        l0, l1, l2, l3 = lo
        h0, h1, h2, h3 = hi
        sat = None
        if (
            l0 + 1e-9 < p0 < h0 - 1e-9
            and l1 + 1e-9 < p1 < h1 - 1e-9
            and l2 + 1e-9 < p2 < h2 - 1e-9
            and l3 + 1e-9 < p3 < h3 - 1e-9
        ):
            sat = _zeros(4, _BOOL)  # no joint on a bound
        else:
            if bounds is not self._bounds:  # outside the inner box: the box decides
                bounds = self._bounds
                w, lo, hi = bounds(ql)
                l0, l1, l2, l3 = lo
                h0, h1, h2, h3 = hi
                if (
                    l0 + 1e-9 < p0 < h0 - 1e-9
                    and l1 + 1e-9 < p1 < h1 - 1e-9
                    and l2 + 1e-9 < p2 < h2 - 1e-9
                    and l3 + 1e-9 < p3 < h3 - 1e-9
                ):
                    sat = _zeros(4, _BOOL)
            if sat is None and (
                l0 <= p0 <= h0 and l1 <= p1 <= h1 and l2 <= p2 <= h2 and l3 <= p3 <= h3
            ):
                sat = _array(
                    [
                        p0 >= h0 - 1e-9 or p0 <= l0 + 1e-9,
                        p1 >= h1 - 1e-9 or p1 <= l1 + 1e-9,
                        p2 >= h2 - 1e-9 or p2 <= l2 + 1e-9,
                        p3 >= h3 - 1e-9 or p3 <= l3 + 1e-9,
                    ]
                )
        if sat is not None and self._checks:  # and within the other limits
            dt = self._dt
            for check in self._checks:
                if check(ql, p, dt) < 1.0:
                    sat = None
                    break
        f = None
        if sat is not None and self._flow is not None:  # p's flow, within the pump's
            f = self._flow(ql, p)
            if self._pump_max is not None and f > self._pump_max:
                sat = None
        if sat is not None:
            return tuple.__new__(
                Resolution,
                (
                    _array(p),
                    _array(v_p),
                    _array(w),
                    sat,
                    1.0,
                    "tracked",
                    damped,
                    self.solver,
                    f,
                    (),
                ),
            )
        if bounds is not self._bounds:
            w, lo, hi = self._bounds(ql)
        if self._scalars:  # the tip task as the closed form found it, with J from the chain
            return self._solve(
                self._tick(
                    ql, w, lo, hi, (p, v, damped, v_p, self._chain_jacobian(ql)), A, b, False
                )
            )
        return self._solve(self._tick(ql, w, lo, hi, self._step(ql, w, vl), A, b))

    def _tick(
        self,
        ql: list[float],
        w: list[float],
        lo: list[float],
        hi: list[float],
        step: TipStep,
        A: Any,
        b: Any,
        rows: bool = True,
    ) -> _Tick:
        """The tick of the QP proper: the tip task, the limits' rows (``rows``; else the
        limits asked in scalar arithmetic), the tip constraints."""
        p, v, damped, _, terms = step
        tips = None if A is None and b is None else TipConstraints(A, b, v)
        if rows:
            return _Tick(ql, p, v, damped, terms, w, lo, hi, *self._rows(ql), tips, ())
        return _Tick(ql, p, v, damped, terms, w, lo, hi, *_NO_ROWS, tips, self._scalars)

    def _solve(self, t: _Tick) -> Resolution:
        tips = t.tips
        if tips is not None and tips.infeasible:
            return self._finish(t, [0.0, 0.0, 0.0, 0.0], 0.0, "infeasible")
        v0, v1, v2 = t.v
        if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
            return self._finish(t, [0.0, 0.0, 0.0, 0.0], 1.0)
        if self._backend is not None:
            z = self._backend.solve(self._build(t))
            if z is None or not np.all(np.isfinite(z)):
                return self._finish(t, [0.0, 0.0, 0.0, 0.0], 0.0, "failed")
            zl = z.tolist()
            return self._finish(t, zl[:4], min(max(zl[4], 0.0), 1.0))
        # The closed form: the unconstrained optimum u = 0, s = κ, within the s interval ...
        p, w, lo, hi, G, h = t.p, t.w, t.lo, t.hi, t.G, t.h
        s_lo, s_hi = (0.0, 1.0) if tips is None else (tips.s_lo, tips.s_hi)
        kappa = self.config.scale_reward
        if self.fastest:  # κ -> ∞
            s = s_hi
        else:
            s = s_hi if kappa > s_hi else (s_lo if kappa < s_lo else kappa)
        qdot = [s * pk for pk in p]
        dt = self.config.dt
        if (
            all(lk <= x <= hk for x, lk, hk in zip(qdot, lo, hi))
            and (G is None or h is None or bool(np.all(G @ qdot <= h)))
            and all(lim.scale(t.q, qdot, dt) >= 1.0 for lim in t.scalars)
        ):
            return self._finish(t, qdot, s)
        # ... and where the limits cut it off, the 2-variable problem over the polygon.
        n = _qp.null_vector(self._tip.jacobian(t.terms))
        beta = _qp.speed_cost(p, w, self.config.scale_cost)
        rows = (
            []
            if G is None or h is None
            else list(zip((G @ n).tolist(), (G @ p).tolist(), h.tolist()))
        )
        for lim in t.scalars:
            rows += lim.plane_rows(t.q, n, p, dt)
        # (the fastest: lexicographically; else, the box alone: by enumeration; with the other
        # limits' rows: the dual method, whose work grows linearly with the rows)
        if self.fastest:
            us = _qp.solve_plane_fastest(n, p, w, lo, hi, rows, s_lo, s_hi)
        else:
            solve = _qp.solve_plane_dual if rows else _qp.solve_plane
            us = solve(n, p, w, lo, hi, rows, s_lo, s_hi, kappa, beta)
        if us is None:
            return self._finish(t, [0.0, 0.0, 0.0, 0.0], 0.0, "infeasible")
        u, s = us
        return self._finish(t, [u * nk + s * pk for nk, pk in zip(n, p)], min(max(s, 0.0), 1.0))

    def _build(self, t: _Tick) -> ResolverQP:
        cfg = self.config
        kappa = _qp.FASTEST_REWARD if self.fastest else cfg.scale_reward
        gamma = kappa * _qp.speed_cost(t.p, t.w, cfg.scale_cost)
        J = self._tip.jacobian(t.terms)
        return _qp.build(J, t.w, t.v, t.damped, gamma, cfg.scale_cost, t.lo, t.hi, t.G, t.h, t.tips)

    def _finish(
        self, t: _Tick, qdot: list[float], s: float, status: str | None = None
    ) -> Resolution:
        lo, hi = t.lo, t.hi
        sat = [x >= hk - 1e-9 or x <= lk + 1e-9 for x, lk, hk in zip(qdot, lo, hi)]
        if True in sat:  # clip: removes solver tolerance (~1e-9) only; the bounds are the law
            qdot = [lk if x < lk else (hk if x > hk else x) for x, lk, hk in zip(qdot, lo, hi)]
        if t.G is not None and t.h is not None:  # scale into the rows (standing still meets
            over = t.G @ qdot  # them): removes tolerance only
            big = over > t.h
            if big.any():
                worst = float(np.min(np.maximum(t.h[big], 0.0) / over[big]))
                qdot = [worst * x for x in qdot]
                s *= worst
        for lim in t.scalars:  # the same for the limits asked in scalar arithmetic
            worst = lim.scale(t.q, qdot, self.config.dt)
            if worst < 1.0:
                qdot = [worst * x for x in qdot]
                s *= worst
        if status is None:
            v0, v1, v2 = t.v
            if s >= 1.0 - 1e-9 or (v0 == 0.0 and v1 == 0.0 and v2 == 0.0):
                status = "tracked"
            elif s <= 1e-9:
                status = "blocked"
            else:
                status = "scaled"
        flow = self._flow
        return tuple.__new__(
            Resolution,
            (
                _array(qdot),
                _array(self._tip.velocity(t.terms, qdot)),
                _array(t.w),
                _array(sat),
                s,
                status,
                t.damped,
                self.solver,
                None if flow is None else flow(t.q, qdot),
                () if status == "tracked" else self._binding(t, qdot, s),
            ),
        )

    def _binding(self, t: _Tick, qdot: list[float], s: float) -> tuple[str, ...]:
        """The limits whose constraints are active at the answer, in the order given."""
        names = []
        at = [
            k for k, (x, L, H) in enumerate(zip(qdot, t.lo, t.hi)) if x >= H - 1e-9 or x <= L + 1e-9
        ]
        for lim in self._box_limits if at else ():  # those that set a bound a joint is on
            lo, hi = lim.box(t.q, self.config.dt)
            for k in at:
                x, L, H = qdot[k], t.lo[k], t.hi[k]
                if (x >= H - 1e-9 and hi[k] <= H + 1e-12) or (x <= L + 1e-9 and lo[k] >= L - 1e-12):
                    names.append(lim.name)
                    break
        if t.G is not None and t.h is not None:
            active = t.G @ qdot >= t.h - 1e-9 * (1.0 + np.abs(t.h))
            for name in (t.row_limits[k] for k in np.flatnonzero(active)):
                if name not in names:
                    names.append(name)
        for other in t.scalars:
            if other.binds(t.q, qdot, self.config.dt) and other.name not in names:
                names.append(other.name)
        tips = t.tips
        if tips is not None and (
            tips.infeasible
            or any(
                a * s >= bj - 1e-9 * (1 + abs(bj))
                for a, bj in zip(tips.av.tolist(), tips.b.tolist())
            )
        ):
            names.append("tip_constraints")
        return tuple(names)

    # -- public -------------------------------------------------------------------------
    def build_qp(self, q: Any, v_tip: Any, A: Any = None, b: Any = None) -> ResolverQP:
        """The QP :meth:`solve` solves for this (q, v_tip) (see :mod:`.qp`).

        Args, Raises: as :meth:`solve`.
        """
        ql, vl = self._read(q, v_tip)
        w, lo, hi = self._bounds(ql)
        return self._build(self._tick(ql, w, lo, hi, self._step(ql, w, vl), A, b))

    def __repr__(self) -> str:
        return f"CartesianResolver({self.crane!r}, solver={self.solver!r})"


def build_qp(
    resolver: CartesianResolver, q: Any, v_tip: Any, A: Any = None, b: Any = None
) -> ResolverQP:
    """The QP ``resolver.solve(q, v_tip, A, b)`` solves; see :meth:`CartesianResolver.build_qp`."""
    return resolver.build_qp(q, v_tip, A, b)


__all__ = [
    "CartesianResolver",
    "DEFAULT_SOLVER",
    "Resolution",
    "ResolverConfig",
    "ResolverQP",
    "build_qp",
    "default_limits",
    "known_solvers",
]
