"""The scripted expert: its geometry helpers, its phase logic, and real grasps at d = 1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.kinematics.types import wrap_half_pi, wrap_pi
from craneassist.policies.scripted import ScriptedExpert, cylindrical_velocity, rotator_goal
from craneassist.rollout import episode_specs, run_episode

angles = st.floats(-math.pi, math.pi)


@settings(max_examples=300, deadline=None)
@given(angles, angles, angles, st.floats(-2.6, 2.6), st.floats(-math.pi, math.pi))
def test_rotator_goal_aligns_the_grapple_and_keeps_the_rotator_in_range(target, tip, rot, to_go, _):
    grapple = tip + rot  # the grapple yaws with the slew; rot is the rotator angle
    turn = rotator_goal(target, grapple, tip, tip + to_go)
    # aligned with the log (mod pi) ...
    assert abs(wrap_half_pi(grapple + turn - target)) < 1e-9
    # ... with the rotator inside +-(pi - 0.25) now and after the remaining slew (it may
    # overrun that margin by a few centimetres rather than make an extra half turn: the
    # penalty is 100 per rad of overrun against the turn's length, at most 2 pi)
    r = wrap_pi(grapple - tip)
    bound = math.pi - 0.25 + 2 * math.pi / 100 + 1e-9
    assert abs(r + turn) <= bound and abs(r + turn - to_go) <= bound
    # and never a longer turn than needed: no aligning turn that keeps the rotator inside the
    # margin now and after the slew is shorter
    base = wrap_half_pi(target - grapple)
    m = math.pi - 0.25
    for k in range(-3, 4):
        c = base + k * math.pi
        if abs(r + c) <= m and abs(r + c - to_go) <= m:
            assert abs(turn) <= abs(c) + 1e-9


@settings(max_examples=300, deadline=None)
@given(st.floats(2.0, 8.0), angles, st.floats(2.0, 8.0), angles)
def test_cylindrical_velocity_moves_round_the_axis_within_its_limits(r0, a0, r1, a1):
    p = np.array([r0 * math.cos(a0), r0 * math.sin(a0)])
    goal = np.array([r1 * math.cos(a1), r1 * math.sin(a1)])
    v = cylindrical_velocity(p, goal, speed=5.0, accel=3.0, gain=1.8, slew_rate=0.8)
    assert np.linalg.norm(v) <= 5.0 + 1e-9
    radial = np.array([math.cos(a0), math.sin(a0)])
    tangential = np.array([-math.sin(a0), math.cos(a0)])
    slew = float(v @ tangential) / r0
    assert abs(slew) <= 0.8 + 1e-9
    # it turns the short way round towards the goal's slew angle, and in or out towards its radius
    dphi = wrap_pi(a1 - a0)
    if abs(dphi) > 1e-3 and abs(dphi) < math.pi - 1e-3:
        assert slew * dphi > 0
    if abs(r1 - r0) > 1e-3:
        assert float(v @ radial) * (r1 - r0) > 0


def test_cylindrical_velocity_on_an_arc_is_tangential():
    p = np.array([6.0, 0.0])
    v = cylindrical_velocity(p, np.array([0.0, 6.0]), speed=5.0, accel=3.0, gain=1.8, slew_rate=0.8)
    assert v[0] == pytest.approx(0.0, abs=1e-12) and v[1] == pytest.approx(0.8 * 6.0)


def _info(gp, target, *, yaw=0.0, open_frac=1.0, held=0, head=False, tip=None):
    gp = np.asarray(gp, dtype=float)
    tip = gp + np.array([0.0, 0.0, 1.5]) if tip is None else np.asarray(tip, dtype=float)
    return {
        "target": np.asarray(target, dtype=float),
        "grasp_point": gp,
        "tip": tip,
        "grapple_yaw": yaw,
        "jaw_open_fraction": open_frac,
        "n_grasped": held,
        "head_contact": head,
    }


def test_phases_follow_the_state():
    target = (5.0, 0.0, 0.0, 0.0)
    pol = ScriptedExpert()
    # far away: approach with the grapple opening, moving towards the target, rising to hover
    cmd = pol.act(None, _info((6.2, 0.0, -0.2), target, open_frac=0.5))
    assert pol.phase == "approach" and cmd.grip == -1.0 and cmd.v_tip[0] < 0 and cmd.v_tip[2] > 0
    # misaligned above the target: still approach, and the rotator turns towards the log yaw
    cmd = pol.act(None, _info((5.0, 0.0, 0.45), target, yaw=0.5))
    assert pol.phase == "approach" and cmd.rotate < 0
    # aligned, open and above it: descend
    cmd = pol.act(None, _info((5.0, 0.0, 0.45), target))
    assert pol.phase == "descend" and cmd.v_tip[2] < 0 and cmd.grip == -1.0
    # the head touches the logs: close, pressing on no further
    cmd = pol.act(None, _info((5.0, 0.0, 0.2), target, head=True))
    assert pol.phase == "close" and cmd.grip == 1.0 and cmd.v_tip[2] == 0.0
    # the jaws stall part-closed on the logs: lift, still squeezing
    for _ in range(3):
        cmd = pol.act(None, _info((5.0, 0.0, 0.2), target, open_frac=0.3, held=2, head=True))
    assert pol.phase == "lift" and cmd.grip == 1.0 and cmd.v_tip[2] > 0
    # lifted with nothing in the jaws: open and try again
    cmd = pol.act(None, _info((5.0, 0.0, 1.0), target, open_frac=0.0, held=0))
    assert pol.phase == "approach" and cmd.grip == -1.0
    pol.reset()
    assert pol.phase == "approach"


def test_needs_the_envs_info():
    with pytest.raises(ValueError, match="info"):
        ScriptedExpert().act(None, None)


def test_commands_respect_the_tip_speed():
    pol = ScriptedExpert(tip_speed=1.0)
    cmd = pol.act(None, _info((6.2, 0.0, 1.5), (0.0, -6.0, 0.0, 1.0), tip=(3.0, 0.0, 3.0)))
    assert np.max(np.abs(cmd.v_tip)) <= 1.0 + 1e-12


@pytest.fixture(scope="module")
def env():
    from craneassist.sim.env import make_env

    e = make_env()
    yield e
    e.close()


def test_expert_grasps_and_lifts_fresh_piles_at_full_difficulty(env):
    # the evaluation's own first episodes (seed 7): piles on either side of the vehicle, any
    # yaw. The expert succeeds on about 92 % of piles (README), so 8 episodes allow one miss.
    recs = [run_episode(env, ScriptedExpert(), s) for s in episode_specs(8, 7, (2, 5), 1.0)]
    wins = [r for r in recs if r["success"]]
    assert len(wins) >= 7, recs
    for rec in wins:
        assert rec["n_grasped"] >= 1 and rec["steps"] <= 200
        # the grasp happened over the target (x_grasp within the jaws' half opening)
        assert math.dist(rec["grasp_xy"], rec["target_xy"]) < 0.65
