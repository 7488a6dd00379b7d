"""CartesianResolver: bounds, direction, exactness, weights, backends, singularities, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st

import craneassist as ca
from craneassist.errors import InvalidInput, NotWithinConfigurationLimits, UnknownName
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE
from craneassist.kinematics.resolver import DEFAULT_SOLVER, ResolverConfig, known_solvers
from craneassist.kinematics.weights import articulation_weight, articulation_weights

CRANE = ca.CraneModel.default()
LO, UP = CRANE.lower, CRANE.upper
CFG = ResolverConfig()
BACKENDS = [s for s in known_solvers()]
RESOLVERS = {name: ca.CartesianResolver(CRANE, solver=name) for name in BACKENDS}
ITERATIVE = [s for s in BACKENDS if s != "analytic"]


def random_cases(n: int, seed: int, speed: float = 2.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(LO, UP)
        v = rng.normal(size=3)
        v *= rng.uniform(0.0, speed) / np.linalg.norm(v)
        yield q, v


def interior(q: np.ndarray, frac: float = 0.2) -> bool:
    return bool(np.all((q - LO) > frac * (UP - LO)) and np.all((UP - q) > frac * (UP - LO)))


def assert_within_bounds(q: np.ndarray, qdot: np.ndarray) -> None:
    assert np.all(np.abs(qdot) <= CFG.max_joint_speed)
    q1 = q + qdot * CFG.dt
    # Inside the limits, or (a joint that started past one) no further out.
    assert np.all((q1 <= UP) | (q1 <= q)), (q, qdot)
    assert np.all((q1 >= LO) | (q1 >= q)), (q, qdot)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


# -- bounds ---------------------------------------------------------------------------
@pytest.mark.parametrize("solver", BACKENDS)
def test_bounds_never_violated_over_random_commands(solver):
    r = RESOLVERS[solver]
    n = 3000 if solver == "analytic" else 600
    statuses = set()
    for q, v in random_cases(n, seed=1):
        res = r.solve(q, v)
        assert_within_bounds(q, res.qdot)
        assert np.all(np.isfinite(res.v_tip))
        np.testing.assert_allclose(res.v_tip, CRANE.tip_jacobian(q) @ res.qdot, atol=1e-12)
        statuses.add(res.status)
    assert {"tracked", "scaled"} <= statuses  # the sample exercises saturation


@pytest.mark.parametrize("solver", ["analytic", "daqp", "osqp"])
def test_closed_loop_10000_steps_stays_within_limits(solver):
    r = RESOLVERS[solver]
    rng = np.random.default_rng(7)
    q = CRANE.neutral()
    v = np.zeros(3)
    at_limit = 0
    for k in range(10_000):
        if k % 20 == 0:  # a new random command every second, often far beyond what is possible
            v = rng.normal(size=3) * rng.uniform(0.1, 3.0)
        res = r.solve(q, v)
        assert np.all(np.abs(res.qdot) <= CFG.max_joint_speed)
        q = q + res.qdot * CFG.dt
        assert np.all(q >= LO) and np.all(q <= UP), (k, q)
        at_limit += bool(np.any(np.isclose(q, LO, atol=1e-6) | np.isclose(q, UP, atol=1e-6)))
    assert at_limit > 100  # the run really pushed joints onto their limits


@given(
    st.integers(0, 3),
    st.sampled_from(["lower", "upper"]),
    st.floats(0.0, LIMIT_TOLERANCE),
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
)
@settings(max_examples=300, deadline=None)
def test_q_slightly_past_a_limit_is_accepted_and_only_moves_back(i, side, drift, v):
    q = CRANE.neutral()
    q[i] = LO[i] - drift if side == "lower" else UP[i] + drift
    res = RESOLVERS[DEFAULT_SOLVER].solve(q, np.array(v))
    if side == "lower":
        assert res.qdot[i] >= 0.0
    else:
        assert res.qdot[i] <= 0.0
    assert_within_bounds(q, res.qdot)


# -- direction and exactness --------------------------------------------------------------
@pytest.mark.parametrize("solver", BACKENDS)
def test_saturated_commands_keep_their_direction(solver):
    r = RESOLVERS[solver]
    n = 3000 if solver == "analytic" else 500
    scaled = 0
    for q, v in random_cases(n, seed=2, speed=4.0):
        res = r.solve(q, v)
        if res.status == "scaled" and not res.damped:
            scaled += 1
            assert angle_deg(res.v_tip, v) <= 1.0
            assert np.linalg.norm(res.v_tip) < np.linalg.norm(v)
            np.testing.assert_allclose(res.v_tip, res.scale * v, atol=1e-6 * np.linalg.norm(v))
    assert scaled > n // 10


def test_blocked_direction_stops_instead_of_turning():
    # Fully stretched out horizontally, telescope out: no joint motion moves the tip
    # further out within the limits, so an outward command stops the tip.
    q = np.array([0.0, 0.0, 0.0, UP[3]])
    p = CRANE.tip_position(q)
    assert math.hypot(p[0], p[1]) == pytest.approx(8.0, abs=0.05)
    for solver, r in RESOLVERS.items():
        res = r.solve(q, np.array([0.5, 0.0, 0.0]))
        assert np.linalg.norm(res.v_tip) < 1e-6, solver
        # Inward is fine.
        res = r.solve(q, np.array([-0.2, 0.0, 0.0]))
        assert res.status == "tracked", solver


@given(
    st.lists(st.floats(0.25, 0.75), min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    st.floats(0.01, 0.4),
)
@settings(max_examples=500, deadline=None)
def test_feasible_interior_commands_are_tracked_to_1e6(frac, direction, speed):
    q = LO + np.array(frac) * (UP - LO)
    d = np.array(direction)
    if np.linalg.norm(d) < 1e-3:
        return
    v = d / np.linalg.norm(d) * speed
    res = RESOLVERS["analytic"].solve(q, v)
    if res.damped or res.status != "tracked":  # only the feasible, non-singular cases
        assert np.linalg.norm(res.v_tip) <= np.linalg.norm(v) * (1 + 1e-9)
        return
    assert np.linalg.norm(res.v_tip - v) <= 1e-6 * np.linalg.norm(v)


def test_interior_sample_is_mostly_feasible():
    # Guards the test above against passing vacuously.
    rng = np.random.default_rng(3)
    tracked = 0
    for _ in range(500):
        q = LO + rng.uniform(0.25, 0.75, 4) * (UP - LO)
        v = rng.normal(size=3)
        v *= 0.3 / np.linalg.norm(v)
        res = RESOLVERS["analytic"].solve(q, v)
        tracked += res.status == "tracked" and not res.damped
        if res.status == "tracked":
            assert np.linalg.norm(res.v_tip - v) <= 1e-6 * 0.3
    assert tracked > 450


def test_pseudo_inverse_is_the_weighted_one():
    q = CRANE.neutral()
    v = np.array([0.1, -0.2, 0.15])
    res = RESOLVERS["analytic"].solve(q, v)
    J = CRANE.tip_jacobian(q)
    W = np.diag(res.weights)
    expected = W @ J.T @ np.linalg.solve(J @ W @ J.T, v)
    np.testing.assert_allclose(res.qdot, expected, rtol=1e-9, atol=1e-12)


# -- the analytic fast path ------------------------------------------------------------------
NO_TIP_CONSTRAINTS = dict(A=np.zeros((0, 3)), b=np.zeros(0))  # forces the general path


def edge_cases(n: int, seed: int):
    """(q, v) pairs that reach every branch: saturation, joints at / past / near limits,
    the slew-axis singularity, zero and tiny commands, fast ones."""
    rng = np.random.default_rng(seed)
    q_sing = slew_axis_configuration()
    for k in range(n):
        kind = k % 5
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        if kind == 1:  # some joints exactly at, or a hair inside, a limit
            at = rng.random(4) < 0.5
            lower = rng.random(4) < 0.5
            off = rng.choice([0.0, 1e-12, 1e-9, CFG.limit_margin])
            q = np.where(at, np.where(lower, LO + off, UP - off), q)
        elif kind == 2:  # at the edge of the weight margin or of the position-step bound
            j = rng.integers(4)
            off = rng.choice([0.15 * (UP[j] - LO[j]), CFG.dt * CFG.max_joint_speed])
            q[j] = (LO[j] + off if rng.random() < 0.5 else UP[j] - off) + 1e-10 * rng.normal()
        elif kind == 3:  # at and near the singularity
            q = q_sing + rng.choice([0.0, 1e-6, 1e-3]) * rng.normal(size=4)
            q = np.clip(q, LO, UP)
        v = rng.normal(size=3)
        v *= rng.choice([0.0, 1e-9, 0.05, 0.5, 1.0, 3.0, 10.0]) / np.linalg.norm(v)
        yield q, v


def test_the_first_case_gives_the_full_solve_answer():
    # solve(q, v) returns q̇ = p at once where that lies inside the box; with an empty set
    # of tip constraints it goes through the whole closed form. Same problem, same answer.
    r = RESOLVERS["analytic"]
    assert r.closed_form  # the bundled crane has the usual layout
    seen = set()
    for q, v in edge_cases(4000, seed=12):
        a = r.solve(q, v)
        b = r.solve(q, v, **NO_TIP_CONSTRAINTS)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.v_tip, b.v_tip, rtol=0, atol=1e-10)
        if b.status != "tracked":  # cut off: both take the 2-variable problem
            np.testing.assert_array_equal(a.qdot, b.qdot)
        np.testing.assert_array_equal(a.weights, b.weights)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        assert (a.status, a.damped, a.solver) == (b.status, b.damped, b.solver), (q, v)
        assert a.scale == b.scale
        assert a.qdot.dtype == np.float64 and a.saturated.dtype == bool
        seen.add((a.status, a.damped, bool(a.saturated.any())))
    # The sample reaches every branch.
    assert {("tracked", False, False), ("tracked", False, True), ("tracked", True, False)} <= seen
    assert {("scaled", False, True), ("blocked", False, True), ("scaled", True, True)} <= seen


def pinocchio_crane() -> ca.CraneModel:
    """The bundled crane with its closed form switched off: the resolver asks Pinocchio."""
    crane = ca.CraneModel.default()
    crane.chain = None
    return crane


def test_closed_form_tip_gives_pinocchios_answer():
    # The closed-form tip task (crane frame) and the Pinocchio one (world frame) are the
    # same algebra: the resolver answers agree to rounding, on every branch (saturated
    # and damped at the singularity, where the problem is ill-conditioned: to 1e-8).
    r, ref = RESOLVERS["analytic"], ca.CartesianResolver(pinocchio_crane())
    assert r.closed_form and not ref.closed_form
    statuses = set()
    for q, v in edge_cases(3000, seed=13):
        a, b = r.solve(q, v), ref.solve(q, v)
        if np.linalg.norm(v) < 1e-6:  # at the solvers' tolerance: both all but stop
            assert np.abs(a.qdot).max() < 1e-6 and np.abs(b.qdot).max() < 1e-6
            continue
        tol = 1e-8 if a.damped and a.status != "tracked" else 1e-10
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=tol)
        np.testing.assert_allclose(a.v_tip, b.v_tip, rtol=0, atol=tol)
        np.testing.assert_array_equal(a.weights, b.weights)
        assert (a.status, a.damped) == (b.status, b.damped), (q, v)
        statuses.add((a.status, a.damped))
    assert {
        ("tracked", False),
        ("tracked", True),
        ("scaled", False),
        ("blocked", False),
    } <= statuses


def test_odd_input_gives_the_same_answer_or_the_precise_error():
    r = RESOLVERS["analytic"]
    q, v = CRANE.neutral(), np.array([0.1, -0.2, 0.05])
    ref = r.solve(q, v, **NO_TIP_CONSTRAINTS)
    for qq, vv in [
        (q.tolist(), v.tolist()),
        (np.asfortranarray(q), v.copy()),
        (np.stack([q, q])[:, ::1][0], np.stack([v, v]).T[:, 1]),  # views, strided
    ]:
        np.testing.assert_allclose(r.solve(qq, vv).qdot, ref.qdot, rtol=0, atol=1e-12)
    q32 = q.astype(np.float32)
    np.testing.assert_allclose(
        r.solve(q32, v).qdot, r.solve(q32, v, **NO_TIP_CONSTRAINTS).qdot, rtol=0, atol=1e-12
    )
    with pytest.raises(InvalidInput, match="q must be finite"):
        r.solve(np.array([0.0, np.inf, 0.0, 0.5]), np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(InvalidInput, match="v_tip must be finite"):
        r.solve(q, np.array([1e308, 1e308, -np.inf]))
    with pytest.raises(NotWithinConfigurationLimits, match="outer_boom"):
        r.solve(np.array([0.0, 0.0, UP[2] + 2 * LIMIT_TOLERANCE, 0.5]), v)


# -- backends ---------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ITERATIVE)
def test_backends_agree_with_analytic(solver):
    r, ref = RESOLVERS[solver], RESOLVERS["analytic"]
    n_int = 0
    for q, v in random_cases(400, seed=4):
        a = ref.solve(q, v)
        b = r.solve(q, v)
        if a.status == "tracked" and interior(q, 0.1):
            n_int += 1
            np.testing.assert_allclose(b.qdot, a.qdot, atol=1e-6)
            np.testing.assert_allclose(b.v_tip, v, atol=1e-6 * max(1.0, np.linalg.norm(v)))
        elif solver != "osqp":  # the same QP, saturated: the same optimum (OSQP: see bench)
            np.testing.assert_allclose(b.qdot, a.qdot, atol=1e-5)
    assert n_int > 50


def test_build_qp_is_the_problem_solve_solves():
    r = RESOLVERS["analytic"]
    for q, v in random_cases(50, seed=5):
        qp = r.build_qp(q, v)
        assert qp.P.shape == (5, 5) and qp.A.shape == (3, 5) and qp.lb.shape == (5,)
        x = qpsolvers.solve_qp(qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub, solver="daqp")
        np.testing.assert_allclose(r.solve(q, v).qdot, x[:4], atol=1e-7)
        assert ca.kinematics.resolver.build_qp(r, q, v).P == pytest.approx(qp.P)


def test_unknown_solver_lists_the_known_ones():
    with pytest.raises(UnknownName) as info:
        ca.CartesianResolver(CRANE, solver="gurobbi")
    msg = str(info.value)
    for name in ("analytic", "osqp", "daqp", "proxqp"):
        assert name in msg
    assert isinstance(info.value, ValueError)


# -- weights -----------------------------------------------------------------------------
@given(st.integers(0, 3), st.floats(0.0, 0.5), st.floats(0.0, 0.5))
@settings(max_examples=300, deadline=None)
def test_weights_fall_as_a_joint_nears_its_limit(i, f1, f2):
    near, far = sorted((f1, f2))  # fractions of the range from the lower limit
    lo, up = LO[i], UP[i]
    w_near = articulation_weight(lo + near * (up - lo), lo, up)
    w_far = articulation_weight(lo + far * (up - lo), lo, up)
    assert w_near <= w_far
    # Symmetric at the upper limit.
    assert articulation_weight(up - near * (up - lo), lo, up) == pytest.approx(w_near)


def test_weights_are_one_mid_range_and_a_tenth_at_a_limit():
    w = articulation_weights(0.5 * (LO + UP), LO, UP)
    np.testing.assert_allclose(w, 1.0)
    np.testing.assert_allclose(articulation_weights(LO, LO, UP), 0.1)
    np.testing.assert_allclose(articulation_weights(UP, LO, UP), 0.1)
    # Smooth: no jump just inside the margin.
    eps = 1e-6 * (UP - LO)
    np.testing.assert_allclose(
        articulation_weights(LO + 0.15 * (UP - LO) - eps, LO, UP), 1.0, atol=1e-6
    )
    q = CRANE.neutral()
    q[2] = LO[2] + 0.01
    res = RESOLVERS["analytic"].solve(q, np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(res.weights, articulation_weights(q, LO, UP))
    assert res.weights[2] < 0.2


def test_a_joint_near_its_limit_moves_less():
    v = np.array([0.0, 0.0, 0.3])
    q_mid = CRANE.neutral()
    q_near = q_mid.copy()
    q_near[3] = UP[3] - 0.02  # telescope nearly out
    r = RESOLVERS["analytic"]
    mid, near = r.solve(q_mid, v), r.solve(q_near, v)
    share = lambda res: abs(res.qdot[3]) / np.abs(res.qdot).sum()  # noqa: E731
    assert share(near) < 0.5 * share(mid)


# -- singular and stretched configurations ----------------------------------------------------
def slew_axis_configuration() -> np.ndarray:
    """A configuration whose tip lies on the slew axis (J's slew column vanishes)."""
    from scipy.optimize import brentq

    def r(q2):
        return CRANE.tip_position(np.array([0.3, -0.6, q2, UP[3]]))[0] - 0.0

    q2 = brentq(lambda x: CRANE.tip_position(np.array([0.0, -0.6, x, UP[3]]))[0], LO[2], -1.5)
    del r
    return np.array([0.3, -0.6, q2, UP[3]])


@pytest.mark.parametrize("solver", BACKENDS)
def test_singular_and_stretched_configurations_are_well_behaved(solver):
    r = RESOLVERS[solver]
    q_sing = slew_axis_configuration()
    p = CRANE.tip_position(q_sing)
    assert math.hypot(p[0], p[1]) < 1e-9
    stretched = np.array([0.0, 0.0, 0.0, UP[3]])
    folded = np.array([0.0, UP[1], UP[2], UP[3]])
    rng = np.random.default_rng(6)
    for q in (q_sing, q_sing + np.array([0, 0, 1e-4, 0]), stretched, folded):
        for _ in range(30):
            v = rng.normal(size=3)
            res = r.solve(q, v)
            assert np.all(np.isfinite(res.qdot)) and np.all(np.isfinite(res.v_tip))
            assert_within_bounds(q, res.qdot)
    res = r.solve(q_sing, np.array([0.0, 0.3, 0.0]))  # tangential: the slew cannot help
    assert res.damped


# -- tip constraints ----------------------------------------------------------------------
@pytest.mark.parametrize("solver", BACKENDS)
def test_tip_constraints_hold_inside_the_same_qp(solver):
    r = RESOLVERS[solver]
    rng = np.random.default_rng(8)
    for q, v in random_cases(200 if solver == "analytic" else 60, seed=9):
        A = rng.normal(size=(2, 3))
        b = np.abs(rng.normal(size=2)) * 0.2
        res = r.solve(q, v, A=A, b=b)
        assert np.all(A @ res.v_tip <= b + 1e-6)
        assert_within_bounds(q, res.qdot)
        if res.status == "scaled" and not res.damped:
            assert angle_deg(res.v_tip, v) <= 1.0
        if solver == "daqp":  # an exact active-set solver finds the same optimum
            ref = RESOLVERS["analytic"].solve(q, v, A=A, b=b)
            np.testing.assert_allclose(res.qdot, ref.qdot, atol=1e-9)


def test_a_ceiling_slows_an_upward_command_along_its_direction():
    q = CRANE.neutral()
    v = np.array([0.2, 0.0, 0.4])
    res = RESOLVERS["analytic"].solve(q, v, A=np.array([[0.0, 0.0, 1.0]]), b=np.array([0.1]))
    assert res.status == "scaled"
    np.testing.assert_allclose(res.v_tip, 0.25 * v, atol=1e-9)


def test_tip_constraints_that_exclude_stopping_stop_the_crane():
    res = RESOLVERS["analytic"].solve(
        CRANE.neutral(), np.array([0.1, 0, 0]), A=np.array([[0.0, 0.0, 1.0]]), b=np.array([-0.1])
    )
    assert res.status == "infeasible" and np.all(res.qdot == 0.0)


# -- bad input --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "q, v, what",
    [
        (np.zeros(3), np.zeros(3), "q must have shape"),
        (np.zeros(4), np.zeros(4), "v_tip must have shape"),
        ([0.0, 0.0, np.nan, 0.5], np.zeros(3), "q must be finite"),
        (np.zeros(4), [0.0, np.inf, 0.0], "v_tip must be finite"),
        (np.zeros(4), "fast", "v_tip must"),
        ([[0.0] * 4], np.zeros(3), "q must have shape"),
        (np.zeros((4, 1)), np.zeros(3), "q must have shape"),
        (np.zeros((1, 4)), np.zeros(3), "q must have shape"),
        (np.array(0.5), np.zeros(3), "q must have shape"),
        (np.zeros(4), np.zeros((3, 1)), "v_tip must have shape"),
        (np.zeros(4), np.zeros((3, 0)), "v_tip must have shape"),
        (np.zeros(4), np.array(0.1), "v_tip must have shape"),
    ],
)
def test_bad_input_raises_invalid_input(q, v, what):
    with pytest.raises(InvalidInput, match=what):
        RESOLVERS["analytic"].solve(q, v)


def test_q_far_outside_its_limits_is_rejected():
    q = CRANE.neutral()
    q[1] = UP[1] + 2 * LIMIT_TOLERANCE
    with pytest.raises(NotWithinConfigurationLimits, match="main_boom") as info:
        RESOLVERS["analytic"].solve(q, np.zeros(3))
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "A, b, what",
    [
        (np.ones((2, 2)), np.ones(2), "A must have shape"),
        (np.ones((2, 3)), np.ones(3), "b must have shape"),
        (np.ones((1, 3)), None, "give both"),
        (np.full((1, 3), np.nan), np.ones(1), "finite"),
    ],
)
def test_bad_tip_constraints_raise(A, b, what):
    with pytest.raises(InvalidInput, match=what):
        RESOLVERS["analytic"].solve(CRANE.neutral(), np.zeros(3), A=A, b=b)


def test_bad_config_raises():
    with pytest.raises(InvalidInput, match="dt"):
        ResolverConfig(dt=0.0)
    with pytest.raises(InvalidInput, match="weight_floor"):
        ResolverConfig(weight_floor=1.5)
    with pytest.raises(InvalidInput, match="CraneModel"):
        ca.CartesianResolver("crane.urdf")
