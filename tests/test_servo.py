"""The servo expert: a function of the agent's observation (and the yaw error), and real grasps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.kinematics.types import wrap_half_pi
from craneassist.policies import load
from craneassist.policies.servo import (
    JAW,
    JAW_SPEED,
    LOAD,
    ROTATOR,
    ServoConfig,
    ServoExpert,
    rotator_turn,
    servo_command,
)
from craneassist.rollout import episode_specs, run_episode

C = ServoConfig()


def state(
    rel=(0.0, 0.0, 1.25), vel=(0.0, 0.0, 0.0), *, rotator=0.0, jaw=1.0, jaw_speed=0.0, load=0.0
):
    s = np.zeros(16)
    s[0:3] = rel
    s[3:6] = vel
    s[6] = float(np.linalg.norm(vel))
    s[ROTATOR] = rotator / math.pi
    s[JAW], s[JAW_SPEED], s[LOAD] = jaw, jaw_speed, load
    return s


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
def test_rotator_turn_aligns_and_keeps_the_rotator_in_range(yaw_err, rotator):
    turn = rotator_turn(yaw_err, rotator)
    assert abs(wrap_half_pi(turn - yaw_err)) < 1e-9  # aligned with the log, mod pi
    # inside the margin, or a few centimetres over it rather than a half turn more (the penalty
    # is 100 per rad of overrun against the turn's length, at most 2 pi)
    assert abs(rotator + turn) <= math.pi - 0.25 + 2 * math.pi / 100 + 1e-9
    # and no shorter aligning turn keeps it inside the margin
    for k in range(-3, 4):
        c = wrap_half_pi(yaw_err) + k * math.pi
        if abs(rotator + c) <= math.pi - 0.25:
            assert abs(turn) <= abs(c) + 1e-9


def test_phases_are_read_from_the_state():
    h = C.grasp_offset  # rel z of the grapple when the grasp point is at the target's height
    # far away: approach, towards the target, rising to the far hover height, jaws opening
    v, rot, grip, phase = servo_command(state(rel=(3.0, 0.0, h)), 0.0)
    assert phase == "approach" and v[0] < 0 and v[2] > 0 and grip == -1.0
    # above it but misaligned: approach, the rotator turning towards the log's yaw
    v, rot, grip, phase = servo_command(state(rel=(0.0, 0.0, h + C.hover)), 0.5)
    assert phase == "approach" and rot > 0
    # far from it the rotator waits (the camera cannot tell the target log yet); within
    # rotate_near it turns, ramping in
    assert servo_command(state(rel=(3.0, 0.0, h + 1.0)), 0.5)[1] == 0.0
    assert 0.0 < servo_command(state(rel=(C.rotate_near - 0.2, 0.0, h + 1.0)), 0.5)[1] < 1.0
    # above it, aligned, open, calm: descend, still opening
    v, rot, grip, phase = servo_command(state(rel=(0.05, 0.0, h + C.hover)), 0.0)
    assert phase == "descend" and v[2] < 0 and grip == -1.0
    # ... but not while it swings past
    _, _, _, phase = servo_command(
        state(rel=(0.05, 0.0, h + C.hover + 0.02), vel=(0.8, 0.0, 0.0)), 0.0
    )
    assert phase == "approach"
    # at the target's depth: close
    _, _, grip, phase = servo_command(state(rel=(0.0, 0.0, h + 0.02), vel=(0, 0, -0.3)), 0.0)
    assert phase == "close" and grip == 1.0
    # low and no longer sinking (resting on the logs): close
    _, _, grip, phase = servo_command(state(rel=(0.0, 0.0, h + 0.2), vel=(0, 0, -0.01)), 0.0)
    assert phase == "close" and grip == 1.0
    # the jaws are closing: keep closing
    _, _, grip, phase = servo_command(state(rel=(0.0, 0.0, h + 0.2), jaw=0.6, jaw_speed=-1.0), 0.0)
    assert phase == "close" and grip == 1.0
    # stalled part-open on the logs: lift, squeezing
    v, _, grip, phase = servo_command(state(rel=(0.0, 0.0, h + 0.2), jaw=0.3), 0.0)
    assert phase == "lift" and grip == 1.0 and v[2] > 0
    # shut low down: lift (logs can sit in closed jaws); shut high with a load: lift
    assert servo_command(state(rel=(0.0, 0.0, h + 0.3), jaw=0.0), 0.0)[3] == "lift"
    assert servo_command(state(rel=(0.0, 0.0, h + 1.5), jaw=0.0, load=0.5), 0.0)[3] == "lift"
    # shut high with nothing in the load cell: open again, going up
    v, _, grip, phase = servo_command(state(rel=(0.0, 0.0, h + 1.5), jaw=0.0), 0.0)
    assert phase == "reopen" and grip == -1.0 and v[2] > 0
    # ... and it keeps opening while the jaws open
    assert servo_command(state(rel=(0.0, 0.0, h + 1.5), jaw=0.5, jaw_speed=1.0), 0.0)[3] == "reopen"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=16, max_size=16), st.floats(-math.pi, math.pi))
def test_memoryless_and_bounded(values, yaw_err):
    s = np.asarray(values)
    pol = ServoExpert()
    info = {"target": np.array([0.0, 0.0, 0.0, yaw_err]), "grapple_yaw": 0.0}
    a = pol.act({"state": s}, info)
    pol.act({"state": state()}, info)  # another state in between changes nothing
    b = pol.act({"state": s}, info)
    assert np.array_equal(a.v_tip, b.v_tip) and a.rotate == b.rotate and a.grip == b.grip
    assert np.max(np.abs(a.v_tip)) <= pol.tip_speed + 1e-12 and abs(a.rotate) <= 1.0


def test_needs_the_envs_info_and_the_scalars():
    with pytest.raises(ValueError, match="info"):
        ServoExpert().act({"state": state()}, None)
    with pytest.raises(ValueError, match="16"):
        ServoExpert().act({"state": np.zeros(5)}, {"target": np.zeros(4), "grapple_yaw": 0.0})


def test_registered_as_the_press_teacher_and_presets_are_no_policy_names():
    from craneassist.errors import UnknownName
    from craneassist.policies import available
    from craneassist.policies.servo import PRESETS, make_servo

    pol = load("servo")
    assert isinstance(pol, ServoExpert)
    assert pol.config == make_servo("press").config
    assert not [n for n in available() if n.startswith("servo-")]
    with pytest.raises(UnknownName):
        load("servo-press")
    assert list(PRESETS) == ["base", "loose", "fast", "press", "edge"]
    assert make_servo("base").config == ServoConfig()
    with pytest.raises(UnknownName, match="preset"):
        make_servo("quick")
    # a preset sets its fields over a given config and keeps the others
    mine = make_servo("loose", ServoConfig(rotate_gain=2.0, yaw_tolerance=0.01), tip_speed=2.0)
    assert mine.config.rotate_gain == 2.0 and mine.config.yaw_tolerance == 0.35
    assert mine.tip_speed == 2.0


def test_servo_expert_grasps_and_lifts_piles_at_full_difficulty():
    from craneassist.sim.env import make_env

    env = make_env()
    try:
        # the evaluation's own first episodes (seed 7), any side of the vehicle, any yaw; it
        # succeeds on about 92 % (docs/training.md), so 8 episodes allow two misses
        recs = [run_episode(env, ServoExpert(), s) for s in episode_specs(8, 7, (2, 5), 1.0)]
    finally:
        env.close()
    wins = [r for r in recs if r["success"]]
    assert len(wins) >= 6, recs
    for rec in wins:
        assert rec["n_grasped"] >= 1
        assert math.dist(rec["grasp_xy"], rec["target_xy"]) < 0.65


def test_the_loose_preset_has_the_shipped_agents_funnel():
    import json

    from craneassist.policies.servo import LOOSE_YAW, make_servo

    pol = make_servo("loose")
    assert pol.config.yaw_tolerance == 0.35 and pol.config.yaw_tolerance_low == 0.5
    assert pol.config.rotate_gain == ServoConfig().rotate_gain  # the rest as the default
    from pathlib import Path

    agent = Path(__file__).resolve().parents[1] / "configs" / "agent.json"
    cfg = json.loads(json.loads(agent.read_text())["expert_config"])
    assert cfg == LOOSE_YAW  # the training config clones exactly this teacher


def test_the_fast_teacher_descends_faster_and_otherwise_is_the_loose_one():
    import json
    from dataclasses import asdict
    from pathlib import Path

    from craneassist.policies.servo import FAST_DESCENT, LOOSE_YAW, make_servo

    fast, loose = make_servo("fast"), make_servo("loose")
    diff = {k: v for k, v in asdict(fast.config).items() if asdict(loose.config)[k] != v}
    assert diff == FAST_DESCENT  # only the descent differs from the agent's teacher
    h = C.grasp_offset
    for above in (0.05, 0.2, 0.4):  # the grasp point this far above the target's close depth
        s = state(rel=(0.02, 0.0, h + C.close_depth + above), vel=(0.0, 0.0, -0.5))  # still sinking
        vf, _, _, pf = servo_command(s, 0.0, fast.config)
        vl, _, _, pl = servo_command(s, 0.0, loose.config)
        assert pf == pl == "descend"
        assert vf[2] < vl[2] < 0  # down, and faster
        assert -vf[2] <= FAST_DESCENT["descend_speed"] + 1e-12
    # it closes where the loose teacher closes
    s = state(rel=(0.0, 0.0, h + 0.02), vel=(0, 0, -0.3))
    assert (
        servo_command(s, 0.0, fast.config)[3] == servo_command(s, 0.0, loose.config)[3] == "close"
    )
    agent = Path(__file__).resolve().parents[1] / "configs" / "agent_fast.json"
    cfg = json.loads(json.loads(agent.read_text())["expert_config"])
    assert cfg == {**LOOSE_YAW, **FAST_DESCENT}  # the training config clones exactly this teacher


def test_the_press_teacher_presses_down_longer_while_closing_and_otherwise_is_the_fast_one():
    import json
    from dataclasses import asdict
    from pathlib import Path

    from craneassist.learning.demonstrations import teacher_name
    from craneassist.policies.servo import FAST_DESCENT, LOOSE_YAW, PRESS_CLOSE, make_servo

    press, fast = make_servo("press"), make_servo("fast")
    diff = {k: v for k, v in asdict(press.config).items() if asdict(fast.config)[k] != v}
    assert diff == PRESS_CLOSE
    h = C.grasp_offset
    closing = dict(vel=(0.0, 0.0, 0.0), jaw_speed=-0.8)
    for jaw in (
        0.95,
        0.7,
        0.5,
        0.35,
        0.2,
    ):  # the jaws closing, the grasp point 0.2 m up (resting high)
        s = state(rel=(0.03, 0.0, h + 0.2), jaw=jaw, **closing)
        vp, _, gp, pp = servo_command(s, 0.0, press.config)
        vf, _, gf, pf = servo_command(s, 0.0, fast.config)
        assert pp == pf == "close" and gp == gf == 1.0
        assert vp[2] == (-PRESS_CLOSE["close_push"] if jaw > PRESS_CLOSE["push_open"] else 0.0)
        assert vf[2] == (-fast.config.close_push if jaw > fast.config.push_open else 0.0)
        assert np.array_equal(vp[:2], vf[:2])  # the same servo over the target
    # at the target depth, or high enough to be lifting, both do the same
    for dz in (0.02, 0.6):
        s = state(rel=(0.03, 0.0, h + dz), jaw=0.7, **closing)
        vp, *rp = servo_command(s, 0.0, press.config)
        vf, *rf = servo_command(s, 0.0, fast.config)
        assert np.array_equal(vp, vf) and rp == rf
    agent = Path(__file__).resolve().parents[1] / "configs" / "agent_press.json"
    cfg = json.loads(agent.read_text())
    assert json.loads(cfg["expert_config"]) == {**LOOSE_YAW, **FAST_DESCENT, **PRESS_CLOSE}
    assert (
        teacher_name(cfg["expert"], cfg["expert_config"]) == "servo-press"
    )  # what its checkpoints record
    assert teacher_name("servo", json.dumps({**LOOSE_YAW, **FAST_DESCENT})) == "servo-fast"
    assert teacher_name("servo", '{"close_push": 0.7}') == 'servo {"close_push": 0.7}'


def test_a_misplaced_close_is_labelled_open_again_and_a_placed_one_is_not():
    from dataclasses import replace

    from craneassist.policies.servo import make_servo

    on = replace(make_servo("fast").config, abort_open=0.7)
    off = make_servo("fast").config
    h = C.grasp_offset
    closing = dict(jaw=0.9, jaw_speed=-0.8)  # the jaws just began to close
    # begun 0.8 m beside the target, or 0.7 m above it: open again and re-approach
    for rel in ((0.8, 0.0, h + 0.1), (0.05, 0.0, h + 0.7)):
        v, _, grip, phase = servo_command(state(rel=rel, **closing), 0.0, on)
        assert (phase, grip) == ("approach", -1.0)
        assert servo_command(state(rel=rel, **closing), 0.0, off)[2] == 1.0  # without: keep closing
        # stalled part-open there with nothing in the load cell: not "on the logs" either
        assert servo_command(state(rel=rel, jaw=0.75), 0.0, on)[2] == -1.0
        assert servo_command(state(rel=rel, jaw=0.75), 0.0, off)[3] == "lift"
    # begun over the target at the bottom, or already past abort_open, or with logs hanging in
    # the jaws: the close goes on as before
    for s in (
        state(rel=(0.1, 0.0, h + 0.1), **closing),
        state(rel=(0.8, 0.0, h + 0.1), jaw=0.6, jaw_speed=-0.8),
        state(rel=(0.05, 0.0, h + 0.7), load=1.0, **closing),
    ):
        (v1, *rest1), (v0, *rest0) = servo_command(s, 0.0, on), servo_command(s, 0.0, off)
        assert np.array_equal(v1, v0) and rest1 == rest0
        assert rest1[1] == 1.0  # gripping


def test_off_by_default_the_approach_rise_and_the_funnel_are_as_before():
    assert ServoConfig().rest_xy_tolerance == 0.0
    h = C.grasp_offset
    # just outside the bottom of the funnel: rise to hover at full gain, jaws open
    v, _, grip, phase = servo_command(state(rel=(C.xy_tolerance_low + 0.02, 0.0, h + 0.1)), 0.0)
    assert phase == "approach" and v[2] > 0.5 and grip == -1.0


def test_rest_xy_tolerance_closes_a_grapple_resting_beside_the_funnel():
    h = C.grasp_offset
    beside = state(rel=(C.xy_tolerance_low + 0.05, 0.0, h + 0.15), vel=(0.0, 0.0, 0.0))
    assert servo_command(beside, 0.0)[3] == "approach"
    c = ServoConfig(rest_xy_tolerance=0.4)
    _, _, grip, phase = servo_command(beside, 0.0, c)
    assert phase == "close" and grip == 1.0
    # not when misaligned, still sinking, too high or too far
    assert servo_command(beside, 0.5, c)[3] == "approach"
    sinking = state(rel=(C.xy_tolerance_low + 0.05, 0.0, h + 0.15), vel=(0.0, 0.0, -0.5))
    assert servo_command(sinking, 0.0, c)[3] == "approach"
    assert servo_command(state(rel=(0.35, 0.0, h + 0.5)), 0.0, c)[3] == "approach"
    assert servo_command(state(rel=(0.45, 0.0, h + 0.15)), 0.0, c)[3] == "approach"
