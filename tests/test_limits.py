"""Limits of the resolver: each limit's box and rows, their stacking, and the properties every
answer has over random (q, v_tip) whatever limits it is given."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import craneassist as ca
from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE
from craneassist.kinematics.limits import (
    BoxLimit,
    ConfigurationLimit,
    Constraint,
    JointBounds,
    Limit,
    VelocityLimit,
    intersect,
)
from craneassist.kinematics.resolver import ResolverConfig, default_limits
from craneassist.kinematics.weights import articulation_weights

CRANE = ca.CraneModel.default()
LO, UP = CRANE.lower, CRANE.upper
CFG = ResolverConfig()
RESOLVER = ca.CartesianResolver(CRANE)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def near_limit_q(rng: np.random.Generator) -> np.ndarray:
    """q uniform within the limits (and the accepted drift), some joints at or near a limit."""
    q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
    at = rng.random(4) < 0.3
    off = rng.choice([0.0, 1e-9, 0.01, 0.04], size=4)
    return np.where(at, np.where(rng.random(4) < 0.5, LO + off, UP - off), q)


# -- each limit --------------------------------------------------------------------------
def test_velocity_limit_is_a_constant_box():
    lim = VelocityLimit([1.0, 0.5, 0.5, 0.25])
    lo, hi = lim.box(CRANE.neutral().tolist(), 0.05)
    assert lo == [-1.0, -0.5, -0.5, -0.25] and hi == [1.0, 0.5, 0.5, 0.25]
    G, h = lim.compute_qp_inequalities(CRANE.neutral(), 0.05)
    np.testing.assert_array_equal(G, np.vstack([np.eye(4), -np.eye(4)]))
    np.testing.assert_array_equal(h, [1.0, 0.5, 0.5, 0.25, 1.0, 0.5, 0.5, 0.25])
    assert lim.constant
    for bad in ([1.0, 0.0, 1.0, 1.0], [1.0, math.inf, 1.0, 1.0], [1.0, -1.0, 1.0, 1.0]):
        with pytest.raises(InvalidInput, match="VelocityLimit"):
            VelocityLimit(bad)


def test_configuration_limit_keeps_the_next_step_within_the_limits():
    lim = ConfigurationLimit(LO, UP, margin=1e-10)
    rng = np.random.default_rng(1)
    for _ in range(500):
        q = near_limit_q(rng)
        lo, hi = (np.array(x) for x in lim.box(q.tolist(), 0.05))
        assert np.all(lo <= 0.0) and np.all(hi >= 0.0)
        for qd in (lo, hi):
            q1 = q + qd * 0.05
            # inside the limits, or (a joint that started past one) no further out
            assert np.all((q1 <= UP) | (q1 <= q)) and np.all((q1 >= LO) | (q1 >= q))
        inside = (q > LO + 1e-9) & (q < UP - 1e-9)
        np.testing.assert_allclose(
            (q + hi * 0.05)[inside & (hi > 0)], UP[inside & (hi > 0)], atol=1e-9
        )
        np.testing.assert_allclose(lim.weights(q.tolist()), articulation_weights(q, LO, UP))
    G, h = lim.compute_qp_inequalities(CRANE.neutral(), 0.05)
    assert G.shape == (8, 4) and np.all(h >= 0.0)
    with pytest.raises(InvalidInput, match="lower < upper"):
        ConfigurationLimit(UP, LO)
    with pytest.raises(InvalidInput, match="4 joints"):
        ConfigurationLimit(LO[:3], UP[:3])


def test_joint_bounds_are_the_intersection_of_the_boxes():
    # The one-pass evaluation (weights and box, skipping joints far from their limits)
    # gives exactly the joint-by-joint intersection of the limits' own boxes.
    limits = [lim for lim in default_limits(CRANE, CFG) if isinstance(lim, BoxLimit)]
    bounds = JointBounds(limits, CFG.dt)
    position = next(lim for lim in limits if isinstance(lim, ConfigurationLimit))
    rng = np.random.default_rng(2)
    for _ in range(3000):
        q = near_limit_q(rng).tolist()
        w, lo, hi = bounds(q)
        assert (lo, hi) == intersect([lim.box(q, CFG.dt) for lim in limits])
        assert w == position.weights(q)
        assert bounds.evaluate(q) == (w, lo, hi)


# -- stacking ----------------------------------------------------------------------------
class BoomSum(Limit):
    """q̇_b + q̇_c <= c: a row limit of the kind the resolver stacks (made up for the test)."""

    name = "boom_sum"

    def __init__(self, c: float):
        self.c = c

    def compute_qp_inequalities(self, q, dt) -> Constraint:
        return Constraint(
            np.array([[0.0, 1.0, 1.0, 0.0], [0.0, -1.0, -1.0, 0.0]]), np.full(2, self.c)
        )


class SlowTelescopeOut(BoxLimit):
    """Telescope speed within 0.05 + 0.2 q_d [m/s]: a box that varies with q (made up)."""

    name = "slow_telescope"

    def box(self, q, dt):
        v = 0.05 + 0.2 * max(q[3], 0.0)
        return [-math.inf, -math.inf, -math.inf, -v], [math.inf, math.inf, math.inf, v]


STACKED = [*default_limits(CRANE, CFG), BoomSum(0.15), SlowTelescopeOut()]


@pytest.mark.parametrize("solver", ["analytic", "daqp"])
def test_resolver_respects_every_limit_it_is_given(solver):
    r = ca.CartesianResolver(CRANE, solver=solver, limits=STACKED)
    ref = ca.CartesianResolver(CRANE, solver="daqp", limits=STACKED)
    rng = np.random.default_rng(3)
    scaled = 0
    for _ in range(600 if solver == "analytic" else 200):
        q = near_limit_q(rng)
        v = rng.normal(size=3) * rng.uniform(0.0, 2.0)
        res = r.solve(q, v)
        for lim in STACKED:
            G, h = lim.compute_qp_inequalities(q, CFG.dt)
            assert np.all(G @ res.qdot <= h + 1e-9), lim.name
        np.testing.assert_allclose(res.v_tip, CRANE.tip_jacobian(q) @ res.qdot, atol=1e-12)
        if res.status == "scaled" and not res.damped:
            scaled += 1
            assert angle_deg(res.v_tip, v) <= 1.0
            np.testing.assert_allclose(res.v_tip, res.scale * v, atol=1e-6 * np.linalg.norm(v))
        if solver == "analytic":  # the closed form and an exact QP solver: one optimum
            np.testing.assert_allclose(res.qdot, ref.solve(q, v).qdot, atol=1e-6)
    assert scaled > 50  # the extra limits do bind


def test_build_qp_holds_the_stacked_rows():
    import qpsolvers

    r = ca.CartesianResolver(CRANE, limits=STACKED)
    rng = np.random.default_rng(4)
    for _ in range(30):
        q = rng.uniform(LO, UP)
        v = rng.normal(size=3)
        qp = r.build_qp(q, v)
        assert qp.limit_rows == 2 and qp.G.shape == (2, 5) and np.all(qp.G[:, 4] == 0.0)
        assert qp.ub[3] <= 0.05 + 0.2 * q[3] + 1e-12
        x = qpsolvers.solve_qp(qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb, qp.ub, solver="daqp")
        np.testing.assert_allclose(r.solve(q, v).qdot, x[:4], atol=1e-7)
        # with tip constraints the rows come first, then the tip constraints on s
        qp = r.build_qp(q, v, A=np.array([[0.0, 0.0, 1.0]]), b=np.array([0.1]))
        assert qp.G.shape == (3, 5) and np.all(qp.G[2, :4] == 0.0)


def test_limits_must_be_limits():
    with pytest.raises(InvalidInput, match="Limit objects"):
        ca.CartesianResolver(CRANE, limits=[VelocityLimit([1.0] * 4), "fast"])
    # without a configuration limit, every weight is 1 (and only the speed is bounded)
    r = ca.CartesianResolver(CRANE, limits=[VelocityLimit([1.0] * 4)])
    q = CRANE.neutral()
    q[3] = UP[3]
    res = r.solve(q, np.array([0.0, 0.0, 0.3]))
    np.testing.assert_array_equal(res.weights, 1.0)


# -- properties over random (q, v_tip) ------------------------------------------------------
unit = st.floats(0.0, 1.0)
drift = st.floats(-LIMIT_TOLERANCE, LIMIT_TOLERANCE)


@given(
    st.lists(unit, min_size=4, max_size=4),
    st.lists(st.sampled_from(["free", "lower", "upper"]), min_size=4, max_size=4),
    st.lists(drift, min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    st.floats(0.0, 5.0),
)
@settings(max_examples=1500, deadline=None)
def test_every_answer_keeps_speeds_weights_limits_and_direction(frac, where, off, d, speed):
    q = LO + np.array(frac) * (UP - LO)
    for i, (kind, o) in enumerate(zip(where, off)):
        if kind != "free":  # at a limit, or up to the accepted drift on either side of it
            q[i] = (LO[i] if kind == "lower" else UP[i]) + o
    direction = np.array(d)
    v = (
        direction / np.linalg.norm(direction) * speed
        if np.linalg.norm(direction) > 1e-6
        else direction
    )
    res = RESOLVER.solve(q, v)
    # |q̇| within the speed limit
    assert np.all(np.abs(res.qdot) <= CFG.max_joint_speed)
    # weights in [floor, 1]
    assert np.all((res.weights >= CFG.weight_floor) & (res.weights <= 1.0))
    # within the limits after dt, or (a joint that started past one) no further out
    q1 = q + res.qdot * CFG.dt
    assert np.all((q1 <= UP) | (q1 <= q)) and np.all((q1 >= LO) | (q1 >= q))
    # the tip moves along the command or slower along it, never elsewhere
    assert 0.0 <= res.scale <= 1.0
    if not res.damped:
        np.testing.assert_allclose(res.v_tip, res.scale * v, atol=1e-9 * max(1.0, speed))
        if res.status == "scaled" and res.scale * speed > 1e-6:
            assert angle_deg(res.v_tip, v) <= 1.0
    else:  # damped: bounded, and never against the command
        assert res.v_tip @ v >= -1e-9 * max(1.0, speed)
