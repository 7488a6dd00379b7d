"""The Cartesian velocity resolver: desired crane-tip velocity -> joint velocities (a)-(d).

The paper resolves the 3 tip components over 4 joints with a weighted pseudo-inverse,
q̇ = W Jᵀ (J W Jᵀ)⁻¹ v, with articulation weights W (:mod:`.weights`). Here that is posed
as a QP over z = (q̇, s), where s in [0, 1] is the fraction of the command achieved::

    minimise    ½ q̇ᵀ W⁻¹ q̇ + ½ ε s² − γ s
    subject to  J q̇ = s v                       tip moves along v, never elsewhere
                lo ≤ q̇ ≤ hi                     lo = max(-q̇_max, (q_min - q)/dt), hi likewise
                0 ≤ s ≤ 1
                s A_tip v ≤ b                   optional tip-velocity constraints A_tip J q̇ ≤ b

γ = κ (pᵀ W⁻¹ p + ε), with p the weighted pseudo-inverse of v and κ > 1, rewards speed
relative to what the full command costs, so the unconstrained optimum is s = κ > 1 and
the problem stays well scaled whatever |v| (iterative solvers need that): where v can be
met, s = 1 and the answer is exactly the weighted pseudo-inverse (W⁻¹ is the
minimum-norm metric). Where it cannot, s drops and the tip
slows down along v instead of turning (as MoveIt Servo does); where no motion along v is
possible at all, s = 0 and the tip stops (``status == "blocked"``).

Damping: near a singularity of J W^½ (smallest singular value below ``singular_value``,
e.g. the tip on the slew axis) v is replaced by the damped-least-squares tip velocity
v_λ = J W Jᵀ (J W Jᵀ + λ² I)⁻¹ v, with λ² rising smoothly from 0 to ``damping``² as the
singular value falls to 0 (Nakamura & Hanafusa). Away from singularities λ = 0, so
tracking is exact; near them joint speeds stay bounded by the box and nothing is NaN.

The ``"analytic"`` backend solves this QP in closed form: q̇ = u n + s p, with p the
weighted pseudo-inverse of v_λ and n the null vector of J, leaves a 2-variable problem
with a diagonal Hessian (n and p are W⁻¹-orthogonal) over a polygon; its optimum is the
unconstrained point, or the best feasible projection onto an edge, or a vertex. Its common
case, no tip constraints on a crane of the usual layout (:class:`SlewBoomChain`), runs as
one closure (``_analytic_solver``) in the crane's own frame, without a Pinocchio call; a
command the bounds cut off goes the general way, so saturated answers are the general
path's to the bit, tracked ones to rounding (~1e-12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE, CraneModel, SlewBoomChain
from craneassist.kinematics.qp_backends import (
    ANALYTIC,
    BackendSettings,
    known_solvers,
    make_backend,
)
from craneassist.kinematics.types import as_vector

#: Default backend: the fastest one that meets exactness (``craneassist bench resolver``).
#: The closed form is exact for every active set (it matches DAQP to 1e-12 on saturated
#: commands too) and, measured on the shared 2-core dev machine over 10,000 random pairs,
#: p50 ~19 us against DAQP 61 us, OSQP 128 us, ProxQP 179 us (pink + DAQP: 159 us); with
#: the fast path for unconstrained commands (``_analytic_solver``), p50 ~8-9 us (loaded machine).
DEFAULT_SOLVER = ANALYTIC

_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class ResolverConfig:
    """Parameters of :class:`CartesianResolver` (paper values as defaults).

    Attributes:
        dt: Control period [s]: no joint may pass a position limit within it (20 Hz).
        max_joint_speed: Bound on every joint speed [rad/s or m/s] (paper: clipped to ±1).
        weight_floor: Articulation weight at a range limit (paper: 10 %).
        weight_margin: Fraction of each joint's range, from each limit, over which its
            weight falls from 1 to ``weight_floor``.
        singular_value: Smallest singular value of J W^½ [m/rad] below which damping starts.
        damping: λ at an exact singularity [m/rad].
        scale_reward: κ, the reward for achieving the command relative to its joint cost
            (γ = κ (pᵀ W⁻¹ p + ε)); > 1, larger trades joint effort for speed when saturated.
        scale_cost: ε, curvature on s [(rad/s)²] (keeps the QP strictly convex).
        limit_tolerance: Accepted drift of q past a limit [rad or m]; beyond it the
            configuration is rejected.
        limit_margin: Distance kept from a limit when bounding the step [rad or m]; covers
            floating-point rounding of q + q̇ dt.
        solver_settings: Tolerances of the iterative backends.
    """

    dt: float = 0.05
    max_joint_speed: float = 1.0
    weight_floor: float = 0.1
    weight_margin: float = 0.15
    singular_value: float = 0.05
    damping: float = 0.05
    scale_reward: float = 10.0
    scale_cost: float = 1e-3
    limit_tolerance: float = LIMIT_TOLERANCE
    limit_margin: float = 1e-10
    solver_settings: BackendSettings = field(default_factory=BackendSettings)

    def __post_init__(self) -> None:
        for name in ("dt", "max_joint_speed", "weight_margin", "scale_reward", "scale_cost"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInput(f"ResolverConfig.{name} must be a positive number, got {v!r}")
        if self.scale_reward <= 1.0:
            raise InvalidInput(
                f"ResolverConfig.scale_reward must exceed 1, got {self.scale_reward!r}"
            )
        if not 0.0 < self.weight_floor <= 1.0:
            raise InvalidInput(
                f"ResolverConfig.weight_floor must be in (0, 1], got {self.weight_floor!r}"
            )
        for name in ("singular_value", "damping", "limit_tolerance", "limit_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInput(f"ResolverConfig.{name} must be a number >= 0, got {v!r}")


class Resolution(NamedTuple):
    """The answer of :meth:`CartesianResolver.solve`.

    Attributes:
        qdot: Joint velocity targets (a)-(d) [rad/s, rad/s, rad/s, m/s], within the bounds.
        v_tip: Tip velocity these give, J q̇ [m/s], world frame.
        weights: Articulation weights used, in [weight_floor, 1].
        saturated: Which joints sit on a bound (speed or position step), bool (4,).
        scale: Fraction of the (damped) command achieved, s in [0, 1].
        status: ``"tracked"`` (s = 1), ``"scaled"`` (0 < s < 1: slowed along v),
            ``"blocked"`` (no motion along v possible: stopped), ``"infeasible"`` (the tip
            constraints exclude even stopping: stopped), ``"failed"`` (a backend found no
            optimum: stopped).
        damped: True where singularity damping changed the command.
        solver: Backend that produced the answer.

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


@dataclass(frozen=True)
class ResolverQP:
    """The QP the resolver solves at one tick, over z = (q̇_a, q̇_b, q̇_c, q̇_d, s).

    ``minimise ½ zᵀ P z + qᵀ z  s.t.  G z ≤ h,  A z = b,  lb ≤ z ≤ ub`` (qpsolvers' names),
    so ``qpsolvers.solve_qp(qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub, solver=...)``
    solves it. ``J``, ``weights`` and ``v_target`` (the damped command) are what it was built from.
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray | None
    h: np.ndarray | None
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    J: np.ndarray
    weights: np.ndarray
    v_target: np.ndarray
    damped: bool

    def to_problem(self):
        """The same problem as a ``qpsolvers.Problem``."""
        import qpsolvers

        return qpsolvers.Problem(self.P, self.q, self.G, self.h, self.A, self.b, self.lb, self.ub)


def _vector(x, n: int, name: str) -> tuple[np.ndarray, list[float]]:
    """(array, list) of a finite (n,) float vector; fast for float64 ndarrays."""
    if type(x) is np.ndarray and x.dtype == _F64 and x.shape == (n,):
        xs = x.tolist()
        t = sum(xs)
        if t - t == 0.0:
            return x, xs
    arr = as_vector(x, n, name)  # raises with the precise complaint
    return arr, arr.tolist()


class _Tick:
    """Everything one solve derives from (q, v): kept in Python floats for speed."""

    __slots__ = (
        "J",
        "w",
        "lo",
        "hi",
        "p",
        "v",
        "damped",
        "s_lo",
        "s_hi",
        "infeasible",
        "G",
        "h",
        "beta",
        "gamma",
    )


class CartesianResolver:
    """Turns a desired crane-tip velocity into joint velocity targets for joints (a)-(d).

    Args:
        crane: The crane model (Jacobian, limits).
        solver: ``"analytic"`` (default, closed form) or a qpsolvers name (``"osqp"``,
            ``"daqp"``, ``"proxqp"``, ...); see :func:`known_solvers`.
        config: Resolver parameters.

    Raises:
        UnknownName: ``solver`` is not known; the message lists the known ones.
        InvalidInput: ``crane`` is not a :class:`CraneModel`.
    """

    def __init__(
        self, crane: CraneModel, solver: str = DEFAULT_SOLVER, config: ResolverConfig | None = None
    ):
        if not isinstance(crane, CraneModel):
            raise InvalidInput(f"crane must be a CraneModel, got {type(crane).__name__}")
        import pinocchio as pin

        self.crane = crane
        self.config = cfg = config or ResolverConfig()
        self._backend = make_backend(solver, cfg.solver_settings)
        self.solver: str = solver
        model = crane.model
        self._model = model
        self._data = model.createData()
        self._frame = model.getFrameId(crane.roles.tip_frame)
        self._cfj = pin.computeFrameJacobian
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        perm = [model.joints[model.getJointId(j)].idx_q for j in crane.joint_names]
        self._perm = None if perm == [0, 1, 2, 3] else np.array(perm)
        self._qbuf = np.zeros(model.nq)
        self._lower = crane.lower.tolist()
        self._upper = crane.upper.tolist()
        urdf_v = crane.max_velocity.tolist()
        self._vmax = [
            min(cfg.max_joint_speed, v) if (math.isfinite(v) and v > 0) else cfg.max_joint_speed
            for v in urdf_v
        ]
        self._joints = tuple(
            (lo, up, vm, 1.0 / (cfg.weight_margin * (up - lo)))
            for lo, up, vm in zip(self._lower, self._upper, self._vmax)
        )
        # The analytic backend's common case (no tip constraints), on the usual crane layout.
        fast = self._backend is None and crane.chain is not None
        self._fast = _analytic_solver(self, crane.chain) if fast else None

    # -- the per-tick problem -------------------------------------------------------------
    def _jacobian(self, qa: np.ndarray) -> list[list[float]]:
        if self._perm is None:
            J6 = self._cfj(self._model, self._data, qa, self._frame, self._lwa)
            return J6[:3].tolist()
        self._qbuf[self._perm] = qa
        J6 = self._cfj(self._model, self._data, self._qbuf, self._frame, self._lwa)
        return J6[:3, self._perm].tolist()

    def _tick(self, q, v_tip, A, b) -> _Tick:
        cfg = self.config
        qa, ql = _vector(q, 4, "q")
        _, v = _vector(v_tip, 3, "v_tip")
        tol = cfg.limit_tolerance
        t = _Tick()
        t.v = v
        inv_dt = 1.0 / cfg.dt
        eps = cfg.limit_margin
        floor = cfg.weight_floor
        w = []
        lo = []
        hi = []
        # One pass per joint: limit check, articulation weight (weights.articulation_weight,
        # inlined: the hot path), and the step bounds.
        for qi, (lo_i, up_i, vmax, inv_m) in zip(ql, self._joints):
            if qi < lo_i - tol or qi > up_i + tol:
                self.crane.check_configuration(qa, tol)  # raises, naming the joint
            d = (qi - lo_i if qi - lo_i < up_i - qi else up_i - qi) * inv_m
            w.append(
                1.0
                if d >= 1.0
                else (floor if d <= 0.0 else floor + (1.0 - floor) * d * d * (3.0 - 2.0 * d))
            )
            h_ = (up_i - qi - eps) * inv_dt
            lo_ = (lo_i - qi + eps) * inv_dt
            hi.append(vmax if h_ > vmax else (h_ if h_ > 0.0 else 0.0))
            lo.append(-vmax if lo_ < -vmax else (lo_ if lo_ < 0.0 else 0.0))
        t.J = J = self._jacobian(qa)
        t.w, t.lo, t.hi = w, lo, hi

        # M = J W Jᵀ (symmetric 3x3), in plain floats: numpy's per-call cost dominates here.
        a0, a1, a2, a3 = J[0]
        b0, b1, b2, b3 = J[1]
        c0, c1, c2, c3 = J[2]
        w0, w1, w2, w3 = w
        aw0, aw1, aw2, aw3 = a0 * w0, a1 * w1, a2 * w2, a3 * w3
        bw0, bw1, bw2, bw3 = b0 * w0, b1 * w1, b2 * w2, b3 * w3
        cw0, cw1, cw2, cw3 = c0 * w0, c1 * w1, c2 * w2, c3 * w3
        m00 = a0 * aw0 + a1 * aw1 + a2 * aw2 + a3 * aw3
        m01 = b0 * aw0 + b1 * aw1 + b2 * aw2 + b3 * aw3
        m02 = c0 * aw0 + c1 * aw1 + c2 * aw2 + c3 * aw3
        m11 = b0 * bw0 + b1 * bw1 + b2 * bw2 + b3 * bw3
        m12 = c0 * bw0 + c1 * bw1 + c2 * bw2 + c3 * bw3
        m22 = c0 * cw0 + c1 * cw1 + c2 * cw2 + c3 * cw3
        # Damping only below the singular-value threshold: Sylvester's test on M - σ0² I.
        s0 = cfg.singular_value * cfg.singular_value
        d00, d11, d22 = m00 - s0, m11 - s0, m22 - s0
        t.damped = False
        if not (
            d00 > 0.0
            and d00 * d11 - m01 * m01 > 0.0
            and d00 * (d11 * d22 - m12 * m12)
            - m01 * (m01 * d22 - m12 * m02)
            + m02 * (m01 * m12 - d11 * m02)
            > 0.0
        ):
            M = np.array([[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]])
            sig2 = max(float(np.linalg.eigvalsh(M)[0]), 0.0)
            lam2 = cfg.damping * cfg.damping * (1.0 - sig2 / s0) if s0 > 0 else 0.0
            if lam2 > 0.0:
                t.damped = True
                m00 += lam2
                m11 += lam2
                m22 += lam2
        # y = M⁻¹ v by cofactors (M is SPD with smallest eigenvalue >= σ0² or damped).
        k00 = m11 * m22 - m12 * m12
        k01 = m02 * m12 - m01 * m22
        k02 = m01 * m12 - m02 * m11
        k11 = m00 * m22 - m02 * m02
        k12 = m01 * m02 - m00 * m12
        k22 = m00 * m11 - m01 * m01
        det = m00 * k00 + m01 * k01 + m02 * k02
        v0, v1, v2 = v
        if det > 0.0:
            y0 = (k00 * v0 + k01 * v1 + k02 * v2) / det
            y1 = (k01 * v0 + k11 * v1 + k12 * v2) / det
            y2 = (k02 * v0 + k12 * v1 + k22 * v2) / det
        else:  # J == 0 (cannot happen with a sane URDF) or damping switched off at a singularity
            y0 = y1 = y2 = 0.0
        p = [
            aw0 * y0 + bw0 * y1 + cw0 * y2,
            aw1 * y0 + bw1 * y1 + cw1 * y2,
            aw2 * y0 + bw2 * y1 + cw2 * y2,
            aw3 * y0 + bw3 * y1 + cw3 * y2,
        ]
        t.p = p
        # β: curvature of the objective along s (q̇ = s p); γ = κ β: the reward for speed.
        t.beta = beta = (
            p[0] * p[0] / w0
            + p[1] * p[1] / w1
            + p[2] * p[2] / w2
            + p[3] * p[3] / w3
            + cfg.scale_cost
        )
        t.gamma = cfg.scale_reward * beta
        if t.damped:  # the tip velocity the damped pseudo-inverse gives
            t.v = [
                a0 * p[0] + a1 * p[1] + a2 * p[2] + a3 * p[3],
                b0 * p[0] + b1 * p[1] + b2 * p[2] + b3 * p[3],
                c0 * p[0] + c1 * p[1] + c2 * p[2] + c3 * p[3],
            ]
        # Tip constraints A J q̇ ≤ b reduce, with J q̇ = s v, to an interval on s.
        t.s_lo, t.s_hi, t.infeasible = 0.0, 1.0, False
        t.G = t.h = None
        if A is not None or b is not None:
            self._tip_constraints(t, A, b)
        return t

    def _tip_constraints(self, t: _Tick, A, b) -> None:
        if A is None or b is None:
            raise InvalidInput("give both A and b for tip constraints A v_tip <= b, or neither")
        try:
            A = np.asarray(A, dtype=float)
            b = np.asarray(b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"A and b must be numeric arrays: {exc}") from exc
        if A.ndim == 1 and A.shape == (3,):
            A = A[None, :]
        if A.ndim != 2 or A.shape[1] != 3:
            raise InvalidInput(f"A must have shape (m, 3), got {A.shape}")
        if b.ndim == 0:
            b = b[None]
        if b.shape != (A.shape[0],):
            raise InvalidInput(f"b must have shape ({A.shape[0]},) to match A, got {b.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise InvalidInput("A and b must be finite")
        if A.shape[0] == 0:
            return
        av = A @ np.array(t.v)
        # With J q̇ = s v the rows A J q̇ ≤ b are s (A v) ≤ b: posed on s, the same
        # constraints without the degeneracy of rows that repeat the equality.
        t.G = np.hstack([np.zeros((A.shape[0], 4)), av[:, None]])
        t.h = b
        s_lo, s_hi = 0.0, 1.0
        for aj, bj in zip(av.tolist(), b.tolist()):
            if aj > 1e-15:
                s_hi = min(s_hi, bj / aj)
            elif aj < -1e-15:
                s_lo = max(s_lo, bj / aj)
            elif bj < 0.0:
                t.infeasible = True
        if s_lo > s_hi:
            t.infeasible = True
        t.s_lo, t.s_hi = s_lo, s_hi

    # -- public -------------------------------------------------------------------------
    def build_qp(self, q, v_tip, A=None, b=None) -> ResolverQP:
        """The QP :meth:`solve` solves for this (q, v_tip) (see the module docstring).

        Args, Raises: as :meth:`solve`.
        """
        t = self._tick(q, v_tip, A, b)
        return self._qp(t)

    def _qp(self, t: _Tick) -> ResolverQP:
        cfg = self.config
        J = np.array(t.J)
        w = np.array(t.w)
        P_diag = np.concatenate([1.0 / w, [cfg.scale_cost]])
        c = np.array([0.0, 0.0, 0.0, 0.0, -t.gamma])
        A_eq = np.hstack([J, -np.array(t.v)[:, None]])
        lb = np.array([*t.lo, 0.0])
        ub = np.array([*t.hi, 1.0])
        return ResolverQP(
            P=np.diag(P_diag),
            q=c,
            G=t.G,
            h=t.h,
            A=A_eq,
            b=np.zeros(3),
            lb=lb,
            ub=ub,
            J=J,
            weights=w,
            v_target=np.array(t.v),
            damped=t.damped,
        )

    def solve(self, q, v_tip, A=None, b=None) -> Resolution:
        """Joint velocity targets that move the crane tip at ``v_tip``, or slower along it.

        Args:
            q: Joint positions (a)-(d) [rad, rad, rad, m], shape (4,); may lie up to
                ``config.limit_tolerance`` past a limit (that joint then only moves inward).
            v_tip: Desired tip velocity [m/s], world frame, shape (3,).
            A, b: Optional tip-velocity constraints ``A @ v_tip <= b``, shapes (m, 3), (m,)
                [-, m/s], e.g. from a geo-fence; the tip slows down along v to meet them.

        Returns:
            A :class:`Resolution`; ``qdot`` satisfies ``|qdot| <= max_joint_speed`` and
            ``lower <= q + qdot * dt <= upper`` (a joint already past a limit: no further out).

        Raises:
            InvalidInput: a wrong shape or a non-finite value in q, v_tip, A or b.
            NotWithinConfigurationLimits: q lies further than the tolerance outside a limit.
        """
        if A is None and b is None and self._fast is not None:
            return self._fast(q, v_tip)  # the same answer (to rounding), ~2.5x faster
        return self._solve(q, v_tip, A, b)

    def _solve(self, q, v_tip, A=None, b=None) -> Resolution:
        t = self._tick(q, v_tip, A, b)
        cfg = self.config
        if t.infeasible:
            return self._stop(t, "infeasible")
        v0, v1, v2 = t.v
        if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
            return self._finish(t, [0.0, 0.0, 0.0, 0.0], 1.0)
        if self._backend is None:
            return self._analytic(t, cfg)
        qp_P = [1.0 / wi for wi in t.w]
        qp_P.append(cfg.scale_cost)
        z = self._backend.solve(
            np.array(qp_P),
            np.array([0.0, 0.0, 0.0, 0.0, -t.gamma]),
            np.hstack([np.array(t.J), -np.array(t.v)[:, None]]),
            t.G,
            t.h,
            np.array([*t.lo, 0.0]),
            np.array([*t.hi, 1.0]),
        )
        if z is None or not np.all(np.isfinite(z)):
            return self._stop(t, "failed")
        zl = z.tolist()
        s = min(max(zl[4], 0.0), 1.0)
        return self._finish(t, zl[:4], s)

    # -- the closed form --------------------------------------------------------------
    def _analytic(self, t: _Tick, cfg: ResolverConfig) -> Resolution:
        p, lo, hi = t.p, t.lo, t.hi
        s = cfg.scale_reward  # = γ / β, the unconstrained optimum along s
        s = t.s_hi if s > t.s_hi else (t.s_lo if s < t.s_lo else s)
        for pk, lk, hk in zip(p, lo, hi):
            x = s * pk
            if x < lk or x > hk:
                break
        else:  # the unconstrained optimum (u = 0) is feasible: done
            return self._finish(t, [s * pk for pk in p], s)
        return self._analytic_2d(t, cfg)

    def _analytic_2d(self, t: _Tick, cfg: ResolverConfig) -> Resolution:
        """Exact optimum over (u, s), q̇ = u n + s p, when the point (0, κ) is cut off.

        The optimum is the H-metric projection of t* = (0, κ) onto the feasible polygon:
        on the line of a constraint t* violates (if that projection is feasible, it is the
        optimum), else at a vertex where such a line meets another. Plain floats: ~10 lines.
        """
        J = t.J
        w, p, lo, hi = t.w, t.p, t.lo, t.hi
        # Null vector of J (3x4) by cofactors: n_k = (-1)^k det(J without column k).
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = J

        def det3(x0, x1, x2, y0, y1, y2, z0, z1, z2):
            return x0 * (y1 * z2 - y2 * z1) - x1 * (y0 * z2 - y2 * z0) + x2 * (y0 * z1 - y1 * z0)

        n = [
            det3(a1, a2, a3, b1, b2, b3, c1, c2, c3),
            -det3(a0, a2, a3, b0, b2, b3, c0, c2, c3),
            det3(a0, a1, a3, b0, b1, b3, c0, c1, c3),
            -det3(a0, a1, a2, b0, b1, b2, c0, c1, c2),
        ]
        nn = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] + n[3] * n[3])
        if nn > 1e-12:
            n = [x / nn for x in n]
            alpha = sum(x * x / wk for x, wk in zip(n, w))
        else:  # rank(J) < 3 exactly: no null-space freedom beyond n = 0
            n = [0.0, 0.0, 0.0, 0.0]
            alpha = 1.0
        beta, gamma = t.beta, t.gamma
        ia, ib = 1.0 / alpha, 1.0 / beta
        # Half-planes a u + c s <= d.
        cons = []
        for nk, pk, lk, hk in zip(n, p, lo, hi):
            if abs(nk) + abs(pk) > 1e-14:
                cons.append((nk, pk, hk))
                cons.append((-nk, -pk, -lk))
        cons.append((0.0, 1.0, t.s_hi))
        cons.append((0.0, -1.0, -t.s_lo))
        s_star = cfg.scale_reward

        def feasible(u, s):
            for a, c, d in cons:
                if a * u + c * s - d > 1e-10 * (1.0 + abs(d)):
                    return False
            return True

        violated = [k for k, (a, c, d) in enumerate(cons) if c * s_star > d]
        for k in violated:
            a, c, d = cons[k]
            lam = (c * s_star - d) / (a * a * ia + c * c * ib)
            u, s = -lam * a * ia, s_star - lam * c * ib
            if feasible(u, s):
                return self._finish(
                    t, [u * nk + s * pk for nk, pk in zip(n, p)], min(max(s, 0.0), 1.0)
                )
        best = None
        for k in violated:
            a, c, d = cons[k]
            for m, (a2_, c2_, d2_) in enumerate(cons):
                if m == k:
                    continue
                det = a * c2_ - c * a2_
                if abs(det) < 1e-12:
                    continue
                u = (d * c2_ - d2_ * c) / det
                s = (a * d2_ - a2_ * d) / det
                if feasible(u, s):
                    f = 0.5 * alpha * u * u + 0.5 * beta * s * s - gamma * s
                    if best is None or f < best[0]:
                        best = (f, u, s)
        if best is None:
            return self._stop(t, "infeasible")
        _, u, s = best
        return self._finish(t, [u * nk + s * pk for nk, pk in zip(n, p)], min(max(s, 0.0), 1.0))

    # -- results ------------------------------------------------------------------------
    def _stop(self, t: _Tick, status: str) -> Resolution:
        return self._finish(t, [0.0, 0.0, 0.0, 0.0], 0.0, status)

    def _finish(
        self, t: _Tick, qdot: list[float], s: float, status: str | None = None
    ) -> Resolution:
        lo, hi = t.lo, t.hi
        sat = [x >= hk - 1e-9 or x <= lk + 1e-9 for x, lk, hk in zip(qdot, lo, hi)]
        if True in sat:  # clip: removes solver tolerance (~1e-9) only; the bounds are the law
            qdot = [lk if x < lk else (hk if x > hk else x) for x, lk, hk in zip(qdot, lo, hi)]
        x0, x1, x2, x3 = qdot
        vt = [r[0] * x0 + r[1] * x1 + r[2] * x2 + r[3] * x3 for r in t.J]
        if status is None:
            v0, v1, v2 = t.v
            if s >= 1.0 - 1e-9 or (v0 == 0.0 and v1 == 0.0 and v2 == 0.0):
                status = "tracked"
            elif s <= 1e-9:
                status = "blocked"
            else:
                status = "scaled"
        return Resolution(
            np.array(qdot),
            np.array(vt),
            np.array(t.w),
            np.array(sat),
            s,
            status,
            t.damped,
            self.solver,
        )

    def __repr__(self) -> str:
        return f"CartesianResolver({self.crane!r}, solver={self.solver!r})"


__all__ = [
    "CartesianResolver",
    "DEFAULT_SOLVER",
    "Resolution",
    "ResolverConfig",
    "ResolverQP",
    "build_qp",
    "known_solvers",
]


def build_qp(resolver: CartesianResolver, q, v_tip, A=None, b=None) -> ResolverQP:
    """The QP ``resolver.solve(q, v_tip, A, b)`` solves; see :meth:`CartesianResolver.build_qp`."""
    return resolver.build_qp(q, v_tip, A, b)


def _analytic_solver(r: CartesianResolver, chain: SlewBoomChain):
    """``r.solve(q, v_tip)`` of the analytic backend without tip constraints, as one closure.

    The same problem and the same steps as ``_tick`` -> ``_analytic`` -> ``_finish``, with the
    per-call overhead taken out: constants bound once, no intermediate objects, and the
    algebra done in the crane's own frame (:class:`SlewBoomChain`), where ``J_L`` has three
    zeros and ``M_L = J_L W J_Lᵀ`` splits into the slew's 1x1 block and the boom plane's 2x2
    block (``M = R M_L Rᵀ``, so the weighted pseudo-inverse, the singular values and the
    damping are those of the world-frame problem). It agrees with the general path to
    rounding (~1e-12 on q̇; ``tests/test_resolver.py``). A joint well inside its range
    (weight 1, bounds ±q̇_max for sure) skips its weight and bound arithmetic. Anything
    unusual goes the general way: input that is not a finite float64 array within the
    limits (so the errors are the same), and a command the bounds cut off (the 2-variable
    problem, ``_analytic_2d``, whose vertex choice is sensitive to rounding: there the
    answer is the general path's, bit for bit).
    """
    cfg = r.config
    tol = cfg.limit_tolerance
    inv_dt = 1.0 / cfg.dt
    eps = cfg.limit_margin
    floor = cfg.weight_floor
    rise = 1.0 - floor
    sv2 = cfg.singular_value * cfg.singular_value
    damp2 = cfg.damping * cfg.damping
    (L0, U0, V0, M0), (L1, U1, V1, M1), (L2, U2, V2, M2), (L3, U3, V3, M3) = r._joints
    LT0, LT1, LT2, LT3 = L0 - tol, L1 - tol, L2 - tol, L3 - tol  # accepted q
    UT0, UT1, UT2, UT3 = U0 + tol, U1 + tol, U2 + tol, U3 + tol
    nV0, nV1, nV2, nV3 = -V0, -V1, -V2, -V3
    VS0, VS1, VS2, VS3 = V0 - 1e-9, V1 - 1e-9, V2 - 1e-9, V3 - 1e-9  # saturation thresholds
    nVS0, nVS1, nVS2, nVS3 = nV0 + 1e-9, nV1 + 1e-9, nV2 + 1e-9, nV3 + 1e-9

    def inner(lo, up, vmax, inv_m):
        """(a, b): for a < q < b the weight is 1 and the bounds are ±vmax, with room to spare."""
        pad = 1e-9 * (1.0 + abs(lo) + abs(up))
        step = eps + vmax * cfg.dt
        a = max(lo + 1.0 / inv_m, lo + step) + pad
        b = min(up - 1.0 / inv_m, up - step) - pad
        return (a, b) if a < b else (math.inf, -math.inf)

    (IA0, IB0), (IA1, IB1), (IA2, IB2), (IA3, IB3) = (inner(*j) for j in r._joints)

    cU2, cU3, cZ3 = chain.U2, chain.U3, chain.Z3
    cUb, cZb, cUd, cZd = chain.Ub, chain.Zb, chain.Ud, chain.Zd
    eux, euy = chain.eu
    cos, sin, sqrt = math.cos, math.sin, math.sqrt
    ndarray, F64 = np.ndarray, _F64
    array, zeros, BOOL = np.array, np.zeros, np.dtype(bool)
    new, Res, solver = tuple.__new__, Resolution, r.solver
    general = r._solve

    def solve(q, v_tip):
        if not (
            type(q) is ndarray and type(v_tip) is ndarray and q.dtype is F64 and v_tip.dtype is F64
        ):
            return general(q, v_tip)
        # A wrong shape fails here too: the unpacking (ValueError, TypeError for a 0-d
        # array) or, where rows unpack, arithmetic and comparisons on lists (TypeError).
        try:
            x0, x1, x2, x3 = q.tolist()
            v0, v1, v2 = v_tip.tolist()
            t = v0 + v1 + v2
            ok = (
                t - t == 0.0  # v finite; q finite and within tolerance of its limits:
                and LT0 <= x0 <= UT0
                and LT1 <= x1 <= UT1
                and LT2 <= x2 <= UT2
                and LT3 <= x3 <= UT3
            )
        except (TypeError, ValueError):
            ok = False
        if not ok:
            return general(q, v_tip)  # raises with the precise complaint
        # Weights and step bounds, joint by joint (as in _tick): w, lo, hi, lo + 1e-9, hi - 1e-9.
        if IA0 < x0 < IB0:
            w0, lo0, hi0, ls0, hs0 = 1.0, nV0, V0, nVS0, VS0
        else:  # near or past a limit
            d = (x0 - L0 if x0 - L0 < U0 - x0 else U0 - x0) * M0
            w0 = (
                1.0 if d >= 1.0 else (floor if d <= 0.0 else floor + rise * d * d * (3.0 - 2.0 * d))
            )
            h = (U0 - x0 - eps) * inv_dt
            hi0 = V0 if h > V0 else (h if h > 0.0 else 0.0)
            h = (L0 - x0 + eps) * inv_dt
            lo0 = nV0 if h < nV0 else (h if h < 0.0 else 0.0)
            ls0, hs0 = lo0 + 1e-9, hi0 - 1e-9
        if IA1 < x1 < IB1:
            w1, lo1, hi1, ls1, hs1 = 1.0, nV1, V1, nVS1, VS1
        else:  # near or past a limit
            d = (x1 - L1 if x1 - L1 < U1 - x1 else U1 - x1) * M1
            w1 = (
                1.0 if d >= 1.0 else (floor if d <= 0.0 else floor + rise * d * d * (3.0 - 2.0 * d))
            )
            h = (U1 - x1 - eps) * inv_dt
            hi1 = V1 if h > V1 else (h if h > 0.0 else 0.0)
            h = (L1 - x1 + eps) * inv_dt
            lo1 = nV1 if h < nV1 else (h if h < 0.0 else 0.0)
            ls1, hs1 = lo1 + 1e-9, hi1 - 1e-9
        if IA2 < x2 < IB2:
            w2, lo2, hi2, ls2, hs2 = 1.0, nV2, V2, nVS2, VS2
        else:  # near or past a limit
            d = (x2 - L2 if x2 - L2 < U2 - x2 else U2 - x2) * M2
            w2 = (
                1.0 if d >= 1.0 else (floor if d <= 0.0 else floor + rise * d * d * (3.0 - 2.0 * d))
            )
            h = (U2 - x2 - eps) * inv_dt
            hi2 = V2 if h > V2 else (h if h > 0.0 else 0.0)
            h = (L2 - x2 + eps) * inv_dt
            lo2 = nV2 if h < nV2 else (h if h < 0.0 else 0.0)
            ls2, hs2 = lo2 + 1e-9, hi2 - 1e-9
        if IA3 < x3 < IB3:
            w3, lo3, hi3, ls3, hs3 = 1.0, nV3, V3, nVS3, VS3
        else:  # near or past a limit
            d = (x3 - L3 if x3 - L3 < U3 - x3 else U3 - x3) * M3
            w3 = (
                1.0 if d >= 1.0 else (floor if d <= 0.0 else floor + rise * d * d * (3.0 - 2.0 * d))
            )
            h = (U3 - x3 - eps) * inv_dt
            hi3 = V3 if h > V3 else (h if h > 0.0 else 0.0)
            h = (L3 - x3 + eps) * inv_dt
            lo3 = nV3 if h < nV3 else (h if h < 0.0 else 0.0)
            ls3, hs3 = lo3 + 1e-9, hi3 - 1e-9
        # J_L (SlewBoomChain.local and .basis, inlined) and v in the crane frame (U, A, Z).
        cb, sb = cos(x1), sin(x1)
        x12 = x1 + x2
        c, s = cos(x12), sin(x12)
        r3U = cb * cU3 + sb * cZ3
        r3Z = cb * cZ3 - sb * cU3
        dU = c * cUd + s * cZd
        dZ = c * cZd - s * cUd
        eU = c * cUb + s * cZb + x3 * dU
        eZ = c * cZb - s * cUb + x3 * dZ
        wU = r3Z + eZ
        wZ = r3U + eU
        pU = cU2 + wZ
        ca, sa = cos(x0), sin(x0)
        gux, guy = ca * eux - sa * euy, sa * eux + ca * euy
        vU, vA = v0 * gux + v1 * guy, v1 * gux - v0 * guy
        # M_L = J_L W J_Lᵀ: the slew's 1x1 block and the boom plane's 2x2 block.
        pw0 = pU * w0
        uw1, uw2, uw3 = wU * w1, eZ * w2, dU * w3
        zw1, zw2, zw3 = wZ * w1, eU * w2, dZ * w3
        mAA = pU * pw0
        mUU = wU * uw1 + eZ * uw2 + dU * uw3
        mZZ = wZ * zw1 + eU * zw2 + dZ * zw3
        mUZ = dZ * uw3 - wZ * uw1 - eU * uw2
        # Damping below the singular-value threshold (as in _tick): λ² from λ_min(M).
        damped = False
        if not (mAA > sv2 and mUU > sv2 and (mUU - sv2) * (mZZ - sv2) - mUZ * mUZ > 0.0):
            d = mUU - mZZ
            big = 0.5 * (mUU + mZZ + sqrt(d * d + 4.0 * mUZ * mUZ))
            small = (mUU * mZZ - mUZ * mUZ) / big if big > 0.0 else 0.0
            sig2 = max(min(mAA, small), 0.0)
            lam2 = damp2 * (1.0 - sig2 / sv2) if sv2 > 0 else 0.0
            if lam2 > 0.0:
                damped = True
                mAA += lam2
                mUU += lam2
                mZZ += lam2
        # p = W J_Lᵀ M_L⁻¹ v_L: the weighted (damped) pseudo-inverse.
        det = mUU * mZZ - mUZ * mUZ
        if det > 0.0 and mAA > 0.0:
            yA = vA / mAA
            yU = (mZZ * vU - mUZ * v2) / det
            yZ = (mUU * v2 - mUZ * vU) / det
            p0 = pw0 * yA
            p1 = uw1 * yU - zw1 * yZ
            p2 = uw2 * yU - zw2 * yZ
            p3 = uw3 * yU + zw3 * yZ
        else:  # J == 0 (cannot happen with a sane URDF) or damping switched off at a singularity
            p0 = p1 = p2 = p3 = 0.0
        if damped:  # the tip velocity the damped pseudo-inverse gives
            vU = wU * p1 + eZ * p2 + dU * p3
            vA = pU * p0
            v2 = dZ * p3 - wZ * p1 - eU * p2
            zero = vU == 0.0 and vA == 0.0 and v2 == 0.0
        else:
            zero = v0 == 0.0 and v1 == 0.0 and v2 == 0.0
        if zero:
            p0 = p1 = p2 = p3 = 0.0  # stand still (feasible: lo <= 0 <= hi)
        # s = 1 (κ > 1, no tip constraints): q̇ = p wherever that is within the bounds.
        if not (ls0 < p0 < hs0 and ls1 < p1 < hs1 and ls2 < p2 < hs2 and ls3 < p3 < hs3):
            if (
                p0 < lo0
                or p0 > hi0
                or p1 < lo1
                or p1 > hi1
                or p2 < lo2
                or p2 > hi2
                or p3 < lo3
                or p3 > hi3
            ):  # cut off by the bounds: the 2-variable problem, the general way
                return general(q, v_tip)
            sat = array(
                [
                    p0 >= hs0 or p0 <= ls0,
                    p1 >= hs1 or p1 <= ls1,
                    p2 >= hs2 or p2 <= ls2,
                    p3 >= hs3 or p3 <= ls3,
                ]
            )
        else:
            sat = zeros(4, BOOL)
        # (the clip of _finish is a no-op here: lo <= p <= hi)
        tU = wU * p1 + eZ * p2 + dU * p3  # J q̇, in the crane frame and then the world
        tA = pU * p0
        return new(
            Res,
            (
                array([p0, p1, p2, p3]),
                array([tU * gux - tA * guy, tU * guy + tA * gux, dZ * p3 - wZ * p1 - eU * p2]),
                array([w0, w1, w2, w3]),
                sat,
                1.0,
                "tracked",
                damped,
                solver,
            ),
        )

    return solve
