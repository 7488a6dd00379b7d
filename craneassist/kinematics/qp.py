"""The resolver's QP at one control tick, and its closed-form solution.

Over z = (q̇, s), with s in [0, 1] the fraction of the (damped) command v achieved::

    minimise    ½ q̇ᵀ W⁻¹ q̇ + ½ ε s² − γ s
    subject to  J q̇ = s v                  the tip moves along v, never elsewhere
                lo ≤ q̇ ≤ hi                the box limits, intersected joint by joint
                G q̇ ≤ h                    the other limits' rows
                0 ≤ s ≤ 1, s (A v) ≤ b     optional tip-velocity constraints A v_tip ≤ b

γ = κ (pᵀ W⁻¹ p + ε), with p the weighted pseudo-inverse of v and κ > 1, rewards speed
relative to what the full command costs, so the unconstrained optimum is s = κ > 1 and
the problem stays well scaled whatever |v|. Where v can be met, s = 1 and q̇ = p exactly
(W⁻¹ is the minimum-norm metric); where it cannot, s drops and the tip slows down along v
instead of turning; where no motion along v is possible, s = 0 and the tip stops.

The closed form (:func:`solve_plane`): q̇ = u n + s p, with n the null vector of J,
leaves a 2-variable problem with a diagonal Hessian (n and p are W⁻¹-orthogonal) over a
convex polygon. Its optimum is the unconstrained point when that is feasible, else the
H-metric projection of (0, κ) onto the polygon: onto the line of one violated constraint
where that is feasible (the common case), else a vertex on such a line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput

#: A half-plane ``a u + c s <= d`` of the 2-variable problem: (a, c, d).
Row = tuple[float, float, float]

#: κ of the QP a solver backend is given for a resolver that is ``fastest`` (the closed
#: form takes the limit κ -> ∞ exactly, :func:`solve_plane_fastest`): speed outweighs
#: joint cost by so much that s is the largest the limits allow to ~1e-9.
FASTEST_REWARD = 1e6


@dataclass(frozen=True)
class ResolverQP:
    """The QP the resolver solves at one tick, over z = (q̇_a, q̇_b, q̇_c, q̇_d, s).

    ``minimise ½ zᵀ P z + qᵀ z  s.t.  G z ≤ h,  A z = b,  lb ≤ z ≤ ub`` (qpsolvers' names),
    so ``qpsolvers.solve_qp(qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub, solver=...)``
    solves it. The first ``limit_rows`` rows of G are the limits' (zero in the s column),
    the rest the tip constraints (zero but in the s column). ``J``, ``weights`` and
    ``v_target`` (the damped command) are what it was built from.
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
    limit_rows: int = 0


class TipConstraints:
    """Tip-velocity constraints ``A v_tip <= b`` on the target v: with J q̇ = s v they are
    ``s (A v) <= b``, an interval [s_lo, s_hi] of s.

    Attributes:
        av: A v per row [m/s]; b: the bounds [m/s].
        s_lo, s_hi: The interval of s they leave within [0, 1].
        infeasible: True where they exclude every s (even stopping).
    """

    __slots__ = ("av", "b", "s_lo", "s_hi", "infeasible")

    def __init__(self, A: Any, b: Any, v: list[float]):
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
        self.av = A @ np.array(v)
        self.b = b
        s_lo, s_hi, infeasible = 0.0, 1.0, False
        for aj, bj in zip(self.av.tolist(), b.tolist()):
            if aj > 1e-15:
                s_hi = min(s_hi, bj / aj)
            elif aj < -1e-15:
                s_lo = max(s_lo, bj / aj)
            elif bj < 0.0:
                infeasible = True
        self.s_lo, self.s_hi = s_lo, s_hi
        self.infeasible = infeasible or s_lo > s_hi


def speed_cost(p: list[float], w: list[float], scale_cost: float) -> float:
    """β = pᵀ W⁻¹ p + ε: the curvature of the objective along s (q̇ = s p)."""
    return sum(x * x / wk for x, wk in zip(p, w)) + scale_cost


def build(
    J: list[list[float]],
    w: list[float],
    v: list[float],
    damped: bool,
    gamma: float,
    scale_cost: float,
    lo: list[float],
    hi: list[float],
    G_lim: np.ndarray | None,
    h_lim: np.ndarray | None,
    tips: TipConstraints | None,
) -> ResolverQP:
    """The :class:`ResolverQP` of one tick from its parts (see the module docstring):
    ``G_lim q̇ <= h_lim`` the limits' rows, ``tips`` the tip constraints."""
    Jm = np.array(J)
    wv = np.array(w)
    g_parts, h_parts = [], []
    if G_lim is not None and h_lim is not None:
        g_parts.append(np.hstack([G_lim, np.zeros((len(h_lim), 1))]))
        h_parts.append(h_lim)
    if tips is not None and tips.av.size:
        g_parts.append(np.hstack([np.zeros((tips.av.size, 4)), tips.av[:, None]]))
        h_parts.append(tips.b)
    G = np.vstack(g_parts) if g_parts else None
    h = np.concatenate(h_parts) if h_parts else None
    return ResolverQP(
        P=np.diag(np.concatenate([1.0 / wv, [scale_cost]])),
        q=np.array([0.0, 0.0, 0.0, 0.0, -gamma]),
        G=G,
        h=h,
        A=np.hstack([Jm, -np.array(v)[:, None]]),
        b=np.zeros(3),
        lb=np.array([*lo, 0.0]),
        ub=np.array([*hi, 1.0]),
        J=Jm,
        weights=wv,
        v_target=np.array(v),
        damped=damped,
        limit_rows=0 if h_lim is None else len(h_lim),
    )


def null_vector(J: list[list[float]]) -> list[float]:
    """Unit null vector of a 3x4 J by cofactors (n_k = (-1)^k det(J without column k)), or
    zeros where rank(J) < 3."""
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
        return [x / nn for x in n]
    return [0.0, 0.0, 0.0, 0.0]


def _hull_rows(rows: list[Row]) -> list[Row]:
    """``rows`` less those the others imply: of half-planes a u + c s <= d sharing one
    d > 0, only the vertices of the convex hull of their (a, c) bound the intersection."""
    groups: dict[float, list[tuple[float, float]]] = {}
    for a, c, d in rows:
        groups.setdefault(d, []).append((a, c))
    out: list[Row] = []
    for d, pts in groups.items():
        if d <= 0.0 or len(pts) < 3:
            out += [(a, c, d) for a, c in pts]
            continue
        pts = sorted(set(pts))

        def cross(o: tuple[float, float], x: tuple[float, float], y: tuple[float, float]) -> float:
            return (x[0] - o[0]) * (y[1] - o[1]) - (x[1] - o[1]) * (y[0] - o[0])

        lower: list[tuple[float, float]] = []
        upper: list[tuple[float, float]] = []
        for pt in pts:  # Andrew's monotone chain
            while len(lower) >= 2 and cross(lower[-2], lower[-1], pt) <= 0.0:
                lower.pop()
            lower.append(pt)
        for pt in reversed(pts):
            while len(upper) >= 2 and cross(upper[-2], upper[-1], pt) <= 0.0:
                upper.pop()
            upper.append(pt)
        out += [(a, c, d) for a, c in lower[:-1] + upper[:-1]]
    return out


def _plane(
    n: list[float], p: list[float], w: list[float], lo: list[float], hi: list[float]
) -> tuple[float, list[Row]]:
    """α = nᵀ W⁻¹ n (1 without null-space freedom) and the box as half-planes a u + c s <= d
    of q̇ = u n + s p (the joints that move in the plane)."""
    if any(n):
        alpha = sum(x * x / wk for x, wk in zip(n, w))
    else:  # rank(J) < 3 exactly: no null-space freedom
        alpha = 1.0
    cons = []
    for nk, pk, lk, hk in zip(n, p, lo, hi):
        if abs(nk) + abs(pk) > 1e-14:
            cons.append((nk, pk, hk))
            cons.append((-nk, -pk, -lk))
    return alpha, cons


def solve_plane(
    n: list[float],
    p: list[float],
    w: list[float],
    lo: list[float],
    hi: list[float],
    rows: list[Row],
    s_lo: float,
    s_hi: float,
    kappa: float,
    beta: float,
) -> tuple[float, float] | None:
    """(u, s) minimising ½ α u² + ½ β s² − γ s (γ = κ β, α = nᵀ W⁻¹ n) over the polygon of
    q̇ = u n + s p within the box, the limits' rows (as half-planes in (u, s):
    ``(G n, G p, h)``) and s_lo <= s <= s_hi; ``None`` where no point is feasible.

    The optimum is the H-metric projection of t* = (0, κ) onto the polygon: on the line of
    a half-plane t* violates (where that projection is feasible, it is the optimum), else
    at a vertex where such a line meets another (the feasible one of least objective).
    """
    alpha, cons = _plane(n, p, w, lo, hi)
    gamma = kappa * beta
    ia, ib = 1.0 / alpha, 1.0 / beta
    cons += _hull_rows(rows) if len(rows) > 3 else rows
    cons.append((0.0, 1.0, s_hi))
    cons.append((0.0, -1.0, -s_lo))

    def feasible(u: float, s: float) -> bool:
        for a, c, d in cons:
            if a * u + c * s - d > 1e-10 * (1.0 + abs(d)):
                return False
        return True

    violated = [k for k, (a, c, d) in enumerate(cons) if c * kappa > d]
    for k in violated:
        a, c, d = cons[k]
        lam = (c * kappa - d) / (a * a * ia + c * c * ib)
        u, s = -lam * a * ia, kappa - lam * c * ib
        if feasible(u, s):
            return u, s
    # The vertices on a violated line, by objective: the first feasible one is the optimum
    # (the sort is stable: of equal ones, the first met).
    vertices = []
    for k in violated:
        a, c, d = cons[k]
        for m, (a2, c2, d2) in enumerate(cons):
            if m == k:
                continue
            det = a * c2 - c * a2
            if abs(det) < 1e-12:
                continue
            u = (d * c2 - d2 * c) / det
            s = (a * d2 - a2 * d) / det
            vertices.append((0.5 * alpha * u * u + 0.5 * beta * s * s - gamma * s, u, s))
    vertices.sort(key=lambda x: x[0])
    for _, u, s in vertices:
        if feasible(u, s):
            return u, s
    return None


def solve_plane_dual(
    n: list[float],
    p: list[float],
    w: list[float],
    lo: list[float],
    hi: list[float],
    rows: list[Row],
    s_lo: float,
    s_hi: float,
    kappa: float,
    beta: float,
) -> tuple[float, float] | None:
    """The problem of :func:`solve_plane` (same arguments, same optimum) by a dual
    active-set method, whose work grows linearly with the rows.

    From t* = (0, κ), each step takes the most violated half-plane j and moves to the
    optimum on j's line within the (at most two) half-planes of the working set: the
    projection onto the line, clamped to the segment the others leave (a vertex). The
    objective rises at every step, so no working set repeats; on a crane a few steps
    suffice. Where the steps do not settle (tolerance on nearly parallel lines) or the
    segment is empty, :func:`solve_plane` decides.
    """
    alpha, cons = _plane(n, p, w, lo, hi)
    ia, ib = 1.0 / alpha, 1.0 / beta
    cons += rows
    cons.append((0.0, 1.0, s_hi))
    cons.append((0.0, -1.0, -s_lo))
    u, s = 0.0, kappa
    work: list[Row] = []
    for _ in range(2 * len(cons) + 4):
        worst, j = 0.0, None
        for con in cons:  # the most violated, beyond rounding (relative: t* may be tiny)
            a, c, d = con
            x, y = a * u, c * s
            e = x + y - d
            if e > worst and e > 1e-11 * (abs(x) + abs(y) + abs(d)):
                worst, j = e, con
        if j is None:
            return u, s
        a, c, d = j
        # the optimum on j's line: the projection of t* onto it, at τ = 0 along e = (-c, a) ...
        lam = (c * kappa - d) / (a * a * ia + c * c * ib)
        u0, s0 = -lam * a * ia, kappa - lam * c * ib
        t_lo, t_hi, lo_con, hi_con = -math.inf, math.inf, None, None
        for con in work:  # ... clamped to the segment the working set leaves
            a2, c2, d2 = con
            g = c2 * a - a2 * c  # (a2, c2)·e
            r = d2 - a2 * u0 - c2 * s0
            if abs(g) <= 1e-12 * (abs(a2) + abs(c2)) * (abs(a) + abs(c)):
                if r < -1e-11 * (abs(a2 * u0) + abs(c2 * s0) + abs(d2)):  # parallel, excluded:
                    # let the enumeration decide
                    return solve_plane(n, p, w, lo, hi, rows, s_lo, s_hi, kappa, beta)
            elif g > 0.0:
                if r / g < t_hi:
                    t_hi, hi_con = r / g, con
            elif r / g > t_lo:
                t_lo, lo_con = r / g, con
        if t_lo > t_hi:
            return solve_plane(n, p, w, lo, hi, rows, s_lo, s_hi, kappa, beta)
        clamp = hi_con if t_hi < 0.0 else (lo_con if t_lo > 0.0 else None)
        if clamp is None:
            u, s, work = u0, s0, [j]
        else:  # the vertex of j and the clamping half-plane
            a2, c2, d2 = clamp
            det = a * c2 - c * a2
            u, s = (d * c2 - d2 * c) / det, (a * d2 - a2 * d) / det
            work = [j, clamp]
    return solve_plane(n, p, w, lo, hi, rows, s_lo, s_hi, kappa, beta)


def solve_plane_fastest(
    n: list[float],
    p: list[float],
    w: list[float],
    lo: list[float],
    hi: list[float],
    rows: list[Row],
    s_lo: float,
    s_hi: float,
) -> tuple[float, float] | None:
    """(u, s) over the polygon of :func:`solve_plane` (same arguments but the weights of
    the objective): the largest s any point of it has, and of the points at that s the one
    of least cost (least |u|: n and p are W⁻¹-orthogonal, so the cost at a fixed s is
    ½ α u² plus a constant); ``None`` where no point is feasible. The limit κ -> ∞ of
    :func:`solve_plane`, solved lexicographically (no large κ, so no cancellation).

    At a given s the feasible u are an interval [L(s), U(s)]: U the least of the upper
    bounds (d - c s) / a of the half-planes with a > 0, L the largest of the lower ones
    (a < 0); g = U - L is concave and piecewise linear in s. From the top of the s
    interval each step goes to the root of g's linear piece there (a Newton step, which
    never passes the largest feasible s), until g >= 0; where g's piece rises, nothing
    below is feasible either.
    """
    del w  # the lexicographic optimum does not depend on the weights
    s_top, s_bot = s_hi, s_lo
    ups: list[tuple[float, float]] = []  # u <= b + m s, as (b, m)
    downs: list[tuple[float, float]] = []  # u >= b + m s
    cons = []
    for nk, pk, lk, hk in zip(n, p, lo, hi):
        cons.append((nk, pk, hk))
        cons.append((-nk, -pk, -lk))
    cons += rows
    for a, c, d in cons:
        if a > 1e-12 or a < -1e-12:
            (ups if a > 0.0 else downs).append((d / a, -c / a))
        elif c > 1e-14:
            s_top = min(s_top, d / c)
        elif c < -1e-14:
            s_bot = max(s_bot, d / c)
        elif d < -1e-10:
            return None  # 0 <= d fails whatever (u, s)
    tol = 1e-12
    if s_top < s_bot - tol:
        return None
    s = s_top
    for _ in range(2 * len(cons) + 4):
        U, bU, mU = math.inf, 0.0, 0.0
        for b, m in ups:
            x = b + m * s
            if x < U:
                U, bU, mU = x, b, m
        L, bL, mL = -math.inf, 0.0, 0.0
        for b, m in downs:
            x = b + m * s
            if x > L:
                L, bL, mL = x, b, m
        g = U - L
        # feasible to the rounding of U and L: the least |u| there
        if g >= -tol * (abs(bU) + abs(mU * s) + abs(bL) + abs(mL * s) + 1e-3):
            if L > U:
                return 0.5 * (L + U), s
            return (L if L > 0.0 else (U if U < 0.0 else 0.0)), s
        slope = mU - mL
        if slope >= 0.0:  # g rises with s here: below s it is negative too
            return None
        s_next = s - g / slope
        if s_next < s_bot - tol:
            return None
        if s_next >= s:  # no progress: g's root is s, to rounding
            return 0.5 * (L + U), s
        s = s_next
    return None  # pragma: no cover - finitely many pieces, each step on one not met before
