"""QP backends of the resolver: OSQP (persistent workspace), DAQP (direct), any qpsolvers name.

Every backend solves the problem that :func:`craneassist.kinematics.resolver.build_qp`
returns (a :class:`~craneassist.kinematics.qp.ResolverQP`), over z = (q̇_a, q̇_b, q̇_c, q̇_d, s)::

    minimise    ½ zᵀ P z + qᵀ z           (P diagonal)
    subject to  A z = 0                    (J q̇ = s v: the tip moves along v)
                G z ≤ h                    (the limits' rows, then the tip constraints s A_tip v ≤ b)
                lb ≤ z ≤ ub                (the box limits, 0 ≤ s ≤ 1)

and returns z, or ``None`` when the solver did not report an optimum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import UnknownName
from craneassist.kinematics.qp import ResolverQP

#: Name of the closed-form backend, always available.
ANALYTIC = "analytic"


@dataclass(frozen=True)
class BackendSettings:
    """Solver tolerances, tight enough to agree with the exact answer to 1e-6."""

    osqp_eps: float = 1e-9
    osqp_max_iter: int = 4000
    daqp_primal_tol: float = 1e-10
    proxqp_eps: float = 1e-10


class Backend:
    """A QP solver for the resolver's problem (see the module docstring)."""

    name: str = ""

    def solve(self, qp: ResolverQP) -> np.ndarray | None:  # pragma: no cover
        raise NotImplementedError


class OSQPBackend(Backend):
    """OSQP through its own API: one workspace per number of rows (limits', tip constraints'),
    set up once and updated in place each tick (``update(Px=, Ax=, q=, l=, u=)``), warm-started from the
    previous tick. Polishing makes the answer exact once the active set is found."""

    name = "osqp"

    def __init__(self, settings: BackendSettings):
        import osqp  # noqa: F401  (fail early, at construction, if missing)

        self._settings = settings
        self._work: dict[tuple[int, int], tuple] = {}

    @staticmethod
    def _pattern(k: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = 5
        rows = 3 + n + m
        # Pattern: A dense (3 x 5), identity bounds, the k limit rows in the q̇ columns,
        # the tip constraints in the s column.
        pattern = np.zeros((rows, n), dtype=bool)
        pattern[:3, :] = True
        pattern[3 : 3 + n, :] = np.eye(n, dtype=bool)
        pattern[3 + n : 3 + n + k, :4] = True
        pattern[3 + n + k :, 4] = True
        cols, rws = np.nonzero(pattern.T)  # column-major order = CSC data order
        dense = np.zeros((rows, n))
        dense[3 : 3 + n, :] = np.eye(n)
        return dense, rws, cols, rws * n + cols

    def solve(self, qp: ResolverQP) -> np.ndarray | None:
        G, h = qp.G, qp.h
        m = 0 if G is None else G.shape[0]
        k = qp.limit_rows
        ws = self._work.get((k, m))
        if ws is None:
            dense, rws, cols, flat = self._pattern(k, m)
            lo, up = np.empty(dense.shape[0]), np.empty(dense.shape[0])
        else:
            prob, dense, flat, lo, up = ws
        dense[:3] = qp.A
        lo[:3] = 0.0
        up[:3] = 0.0
        lo[3:8] = qp.lb
        up[3:8] = qp.ub
        if G is not None:
            dense[8:] = G
            lo[8:] = -np.inf
            up[8:] = h
        Ax = dense.ravel()[flat]
        P_diag = np.diagonal(qp.P).copy()  # contiguous: OSQP reads the buffer
        c = qp.q
        if ws is None:
            # Set up on the first real problem: OSQP derives its scaling and which rows are
            # equalities (stiffer rho) from the data it is set up with.
            import osqp
            import scipy.sparse as sp

            s = self._settings
            prob = osqp.OSQP()
            prob.setup(
                sp.csc_matrix(sp.diags(P_diag)),
                c,
                sp.csc_matrix((Ax, (rws, cols)), shape=dense.shape),
                lo,
                up,
                eps_abs=s.osqp_eps,
                eps_rel=s.osqp_eps,
                max_iter=s.osqp_max_iter,
                polishing=True,
                warm_starting=True,
                verbose=False,
            )
            self._work[(k, m)] = (prob, dense, flat, lo, up)
        else:
            prob.update(Px=P_diag, q=c, Ax=Ax, l=lo, u=up)
        res = prob.solve(raise_error=False)
        # Solved, or solved inaccurately / out of iterations but polished: polishing solves
        # the KKT system of the identified active set exactly and checks the result.
        if res.info.status_val not in (1, 2) and res.info.status_polish != 1:
            return None
        return np.asarray(res.x)


class DAQPBackend(Backend):
    """DAQP's dual active-set solver called directly (qpsolvers' wrapper adds ~20 us)."""

    name = "daqp"

    def __init__(self, settings: BackendSettings):
        import daqp

        self._daqp = daqp
        self._tol = settings.daqp_primal_tol
        self._sense: dict[int, np.ndarray] = {}

    def solve(self, qp: ResolverQP) -> np.ndarray | None:
        G, h = qp.G, qp.h
        m = 0 if G is None else G.shape[0]
        sense = self._sense.get(m)
        if sense is None:
            sense = np.zeros(5 + m + 3, dtype=np.intc)
            sense[5 + m :] = 5  # equality rows
            self._sense[m] = sense
        if G is not None and h is not None:
            A = np.concatenate([G, qp.A])
            bu = np.concatenate([qp.ub, h, np.zeros(3)])
            bl = np.concatenate([qp.lb, np.full(m, -1e30), np.zeros(3)])
        else:
            A = qp.A
            bu = np.concatenate([qp.ub, np.zeros(3)])
            bl = np.concatenate([qp.lb, np.zeros(3)])
        x, _, flag, _ = self._daqp.solve(qp.P, qp.q, A, bu, bl, sense, primal_tol=self._tol)
        if flag < 1:
            return None
        return np.asarray(x)


class ProxQPBackend(Backend):
    """ProxQP (proxsuite) dense solver called directly, one workspace per number of tip
    constraints, re-initialised each tick (its ``update`` keeps the old preconditioner)."""

    name = "proxqp"

    def __init__(self, settings: BackendSettings):
        import proxsuite

        self._dense = proxsuite.proxqp.dense
        self._eps = settings.proxqp_eps
        self._work: dict[int, Any] = {}

    def _workspace(self, m: int) -> Any:
        qp = self._work.get(m)
        if qp is None:
            qp = self._dense.QP(5, 3, m, True)
            st = qp.settings
            st.eps_abs = self._eps
            st.eps_rel = 0.0
            st.eps_primal_inf = 1e-12  # the problem is always feasible: no false alarms
            st.eps_dual_inf = 1e-12
            st.max_iter = 10000
            st.verbose = False
            self._work[m] = qp
        return qp

    def solve(self, qp: ResolverQP) -> np.ndarray | None:
        G = qp.G
        m = 0 if G is None else G.shape[0]
        ws = self._workspace(m)
        if m:
            ws.init(qp.P, qp.q, qp.A, qp.b, G, np.full(m, -1e30), qp.h, qp.lb, qp.ub)
        else:
            ws.init(qp.P, qp.q, qp.A, qp.b, None, None, None, qp.lb, qp.ub)
        ws.solve()
        if ws.results.info.status != self._dense_status_solved():
            return None
        return np.array(ws.results.x)

    def _dense_status_solved(self) -> Any:
        import proxsuite

        return proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


class QPSolversBackend(Backend):
    """Any solver qpsolvers knows (``qpsolvers.available_solvers``), e.g. ProxQP."""

    def __init__(self, name: str, settings: BackendSettings):
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = name
        self._kwargs: dict[str, Any] = {}

    def solve(self, qp: ResolverQP) -> np.ndarray | None:
        x = self._qpsolvers.solve_qp(
            qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub, solver=self.name, **self._kwargs
        )
        return None if x is None else np.asarray(x)


def known_solvers() -> tuple[str, ...]:
    """``"analytic"`` plus every QP solver qpsolvers finds installed."""
    try:
        import qpsolvers

        installed = list(qpsolvers.available_solvers)
    except ImportError:  # pragma: no cover - qpsolvers is a core dependency
        installed = []
    return (ANALYTIC, *sorted(installed))


def make_backend(name: str, settings: BackendSettings | None = None) -> Backend | None:
    """The backend called ``name`` (``None`` for ``"analytic"``), or :class:`UnknownName`."""
    settings = settings or BackendSettings()
    if not isinstance(name, str):
        raise UnknownName("solver", repr(name), known_solvers())
    if name == ANALYTIC:
        return None
    known = known_solvers()
    if name not in known:
        raise UnknownName(
            "solver",
            name,
            known,
            hint="Install more with: pip install 'qpsolvers[open_source_solvers]'",
        )
    if name == "osqp":
        return OSQPBackend(settings)
    if name == "daqp":
        return DAQPBackend(settings)
    if name == "proxqp":
        return ProxQPBackend(settings)
    return QPSolversBackend(name, settings)
