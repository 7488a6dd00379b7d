"""Wire format: round trips, and every kind of malformed message is rejected with a reason."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.bridge import schema
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

unit = st.floats(-1.0, 1.0, allow_nan=False)
spd = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(spd, spd, spd, unit, unit, st.floats(0, 1e10), st.booleans())
def test_command_round_trip(x, y, z, r, g, stamp, dm):
    cmd = TipCommand(v_tip=(x, y, z), rotate=r, grip=g)
    msg = schema.decode_command(schema.encode_command(cmd, stamp, deadman=dm))
    assert msg.cmd == cmd and msg.stamp == stamp and msg.deadman is dm
    # the decoder builds the command from values it validated itself: same invariants
    assert msg.cmd.v_tip.dtype == np.float64 and not msg.cmd.v_tip.flags.writeable
    assert type(msg.cmd.rotate) is float and type(msg.cmd.grip) is float


def test_integer_fields_decode_to_the_floats_a_checked_command_holds():
    msg = schema.decode_command(b'{"v_tip":[1,-2,0],"rotate":1,"grip":-1,"stamp":7}')
    assert msg.cmd == TipCommand(v_tip=(1.0, -2.0, 0.0), rotate=1.0, grip=-1.0)
    assert msg.cmd.v_tip.dtype == np.float64 and type(msg.cmd.rotate) is float


def test_out_message_carries_source_and_limited():
    raw = schema.encode_command(TipCommand(), 1.0, source="none", limited=False, ref=0.5)
    d = json.loads(raw)
    assert d["source"] == "none" and d["limited"] is False
    m = schema.decode_command(raw)
    assert (m.source, m.limited, m.ref) == ("none", False, 0.5)


GOOD = {"v_tip": [0.1, 0.2, 0.3], "rotate": 0.0, "grip": 0.0, "stamp": 1.0}


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"{not json", "bad JSON"),
        (b"\xff\xfe", "bad JSON"),
        (b'{"v_tip": [NaN, 0, 0], "rotate": 0, "grip": 0, "stamp": 1}', "non-finite"),
        (b'{"v_tip": [Infinity, 0, 0], "rotate": 0, "grip": 0, "stamp": 1}', "non-finite"),
        (json.dumps({**GOOD, "v_tip": [0, 0]}).encode(), "list of 3"),
        (json.dumps({**GOOD, "v_tip": [0, 0, 0, 0]}).encode(), "list of 3"),
        (json.dumps({**GOOD, "v_tip": [1e300, 0, 0]}).encode(), "beyond"),
        (json.dumps({**GOOD, "v_tip": [6.0, 0, 0]}).encode(), "beyond"),
        (json.dumps({**GOOD, "v_tip": ["a", 0, 0]}).encode(), "numbers only"),
        (json.dumps({**GOOD, "v_tip": [True, 0, 0]}).encode(), "numbers only"),
        (json.dumps({**GOOD, "v_tip": [10**400, 0, 0]}).encode(), "beyond"),  # float() overflows
        (json.dumps({**GOOD, "v_tip": [-7, 0, 0]}).encode(), "beyond"),
        (b'{"v_tip": [1e999, 0, 0], "rotate": 0, "grip": 0, "stamp": 1}', "finite"),
        (json.dumps({**GOOD, "grip": 2.0}).encode(), "grip"),
        (json.dumps({**GOOD, "rotate": True}).encode(), "rotate"),
        (json.dumps({**GOOD, "stamp": 1e300}).encode(), "stamp"),
        (json.dumps({**GOOD, "deadman": "yes"}).encode(), "deadman"),
        (json.dumps({**GOOD, "source": "ghost"}).encode(), "source"),
        (
            json.dumps({k: v for k, v in GOOD.items() if k != "stamp"}).encode(),
            "missing field 'stamp'",
        ),
        (b"[1, 2, 3]", "JSON object"),
        (b"1e999", "non-finite|bad JSON|object"),
        (b"[" * 100_000, "exceeds"),
    ],
)
def test_malformed_commands_rejected(payload, match):
    with pytest.raises(InvalidInput, match=match):
        schema.decode_command(payload)


def test_drop_counter_counts_and_keeps_going():
    dc = schema.DropCounter()
    assert dc.decode("k", schema.decode_command, b"nope") is None
    assert dc.decode("k", schema.decode_command, b'{"v_tip": [NaN,0,0]}') is None
    ok = dc.decode("k", schema.decode_command, json.dumps(GOOD).encode())
    assert ok is not None and dc.counts["k"] == 2 and dc.accepted["k"] == 1 and dc.total == 2
    assert "non-finite" in dc.last_reason["k"]


def test_state_camera_mode_estop():
    st_ = schema.StateMsg(
        stamp=2.0,
        q=np.zeros(4),
        qdot=np.ones(4),
        tip=np.array([1.0, 2, 3]),
        load=112.0,
        mode="shared",
        obs=np.arange(16.0),
    )
    back = schema.decode_state(st_.to_json())
    assert (
        back.mode == "shared" and back.load == 112.0 and np.array_equal(back.obs, np.arange(16.0))
    )
    assert np.array_equal(back.tip, [1, 2, 3])
    with pytest.raises(InvalidInput, match="tip"):
        schema.decode_state(
            json.dumps({"stamp": 1, "q": [0] * 4, "qdot": [0] * 4, "tip": [0, 0]}).encode()
        )
    img = np.random.default_rng(0).random((2, 64, 64)).astype(np.float32)
    assert np.array_equal(schema.decode_camera(schema.encode_camera(img)), img)
    with pytest.raises(InvalidInput, match="32768 bytes"):
        schema.decode_camera(b"\x00" * 100)
    bad = img.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InvalidInput, match="non-finite"):
        schema.decode_camera(schema.encode_camera(bad))
    assert schema.decode_mode(schema.encode_mode("manual")) == "manual"
    with pytest.raises(InvalidInput, match="mode"):
        schema.decode_mode(b'"turbo"')
    assert schema.decode_estop(schema.encode_estop(True)) is True
    assert schema.decode_estop(schema.encode_estop(False)) is False
    with pytest.raises(InvalidInput, match="estop"):
        schema.decode_estop(b"false")


def test_operator_profile_loads_and_rejects_bad_segments(tmp_path):
    from craneassist.bridge.profile import OperatorProfile

    prof = OperatorProfile.from_file(
        __import__("pathlib").Path(__file__).parents[1] / "examples" / "operator_takeover.toml"
    )
    assert prof.duration == pytest.approx(31.5)
    seg = prof.segment_at(8.0)
    assert seg.deadman and np.allclose(seg.cmd.v_tip, [-0.9, 0.3, 0.0])
    assert prof.segment_at(40.0) is None and not prof.segment_at(1.0).deadman
    for text, match in [
        ("rate = 5", "segment"),
        ("[[segment]]\nduration = -1", "duration"),
        ("[[segment]]\nduration = 1\ngrip = 3", "grip"),
        ("[[segment]]\nduration = 1\nmode = 'x'", "mode"),
    ]:
        p = tmp_path / "p.toml"
        p.write_text(text)
        with pytest.raises(InvalidInput, match=match):
            OperatorProfile.from_file(p)


vec = st.floats(-100.0, 100.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(vec, min_size=4, max_size=4),
    st.lists(vec, min_size=3, max_size=3),
    vec,
    st.floats(0, 1),
    st.booleans(),
    st.integers(0, 12),
    st.integers(0, 10**6),
)
def test_state_info_round_trip(target, gp, yaw, frac, contact, held, episode):
    info = {
        "target": np.array(target),
        "grasp_point": np.array(gp),
        "grapple_yaw": yaw,
        "jaw_open_fraction": frac,
        "head_contact": contact,
        "n_grasped": held,
        "episode": episode,
        "log_poses": np.zeros((3, 7)),
        "pile_seed": 5,
    }  # the last two are not sent
    msg = schema.StateMsg(1.0, np.zeros(4), np.zeros(4), np.zeros(3), obs=np.zeros(16), info=info)
    back = schema.decode_state(msg.to_json()).info
    assert set(back) == {
        "target",
        "grasp_point",
        "grapple_yaw",
        "jaw_open_fraction",
        "head_contact",
        "n_grasped",
        "episode",
    }
    np.testing.assert_array_equal(back["target"], target)
    np.testing.assert_array_equal(back["grasp_point"], gp)
    assert back["grapple_yaw"] == yaw and back["jaw_open_fraction"] == frac
    assert (
        back["head_contact"] is contact and back["n_grasped"] == held and back["episode"] == episode
    )


@pytest.mark.parametrize(
    "bad, why",
    [
        ({"target": [0, 0, 0]}, "target"),  # wrong size
        ({"grasp_point": [0, 0, 1e9]}, "grasp_point"),  # huge
        ({"head_contact": 1}, "head_contact"),  # not a bool
        ({"n_grasped": -1}, "n_grasped"),
        ([1, 2], "info"),  # not an object
    ],
)
def test_malformed_state_info_is_rejected_with_the_field_named(bad, why):
    d = json.loads(schema.StateMsg(1.0, np.zeros(4), np.zeros(4), np.zeros(3)).to_json())
    d["info"] = bad
    with pytest.raises(InvalidInput, match=why):
        schema.decode_state(json.dumps(d).encode())
    d["info"] = {"grapple_vel": [0.0, float("nan"), 0.0]}
    with pytest.raises(InvalidInput):
        schema.decode_state(json.dumps(d).encode())


def test_seq_is_optional_and_bounded():
    cmd = TipCommand(v_tip=(0.1, 0.0, 0.0))
    assert schema.decode_command(schema.encode_command(cmd, 1.0)).seq is None  # as before
    assert b"seq" not in schema.encode_command(cmd, 1.0)
    assert schema.decode_command(schema.encode_command(cmd, 1.0, seq=7)).seq == 7
    assert schema.decode_command(json.dumps({**GOOD, "seq": None}).encode()).seq is None
    assert schema.decode_command(json.dumps({**GOOD, "seq": 2**53 - 1}).encode()).seq == 2**53 - 1
    st_ = schema.StateMsg(1.0, np.zeros(4), np.zeros(4), np.zeros(3))
    assert schema.decode_state(st_.to_json()).seq is None
    st_ = schema.StateMsg(1.0, np.zeros(4), np.zeros(4), np.zeros(3), seq=0)
    assert schema.decode_state(st_.to_json()).seq == 0
    good_state = json.loads(st_.to_json())
    for bad in (-1, 2**53, 2**300, 1.0, 0.5, True, "3", [1]):
        with pytest.raises(InvalidInput, match="'seq'"):
            schema.decode_command(json.dumps({**GOOD, "seq": bad}).encode())
        with pytest.raises(InvalidInput, match="'seq'"):
            schema.decode_state(json.dumps({**good_state, "seq": bad}).encode())
    for bad in (-1, 2**53, 1.5, True):
        with pytest.raises(InvalidInput, match="seq"):
            schema.encode_command(cmd, 1.0, seq=bad)


def test_seq_tracker_counts_gaps_duplicates_and_restarts():
    from craneassist.bridge.sequence import SeqTracker

    t = SeqTracker()
    assert [t.see("a", s) for s in (5, 6, 9, 10, 10, 20)] == [0, 0, 2, 0, 0, 9]
    assert t.lost["a"] == 11 and t.duplicates["a"] == 1 and t.restarts["a"] == 0
    assert t.see("a", 0) == 0 and t.restarts["a"] == 1  # a restarted publisher
    assert t.see("a", 3) == 2 and t.lost["a"] == 13  # tracked afresh from 0
    assert t.see("b", 100) == 0 and t.lost["b"] == 0  # keys are tracked apart


def test_drop_counter_reports_lost_messages_per_key():
    dc = schema.DropCounter()
    for s in (0, 1, 4, 5, 2, 3):  # 2, 3 lost; then a restart at 2
        dc.decode("cmd/operator", schema.decode_command, json.dumps({**GOOD, "seq": s}).encode())
    dc.decode("cmd/operator", schema.decode_command, json.dumps(GOOD).encode())  # untracked
    dc.decode("cmd/agent", schema.decode_command, json.dumps({**GOOD, "seq": -1}).encode())
    snap = dc.snapshot()
    assert snap["accepted"] == {"cmd/operator": 7} and snap["dropped"] == {"cmd/agent": 1}
    assert snap["lost"] == {"cmd/operator": 2} and snap["restarts"] == {"cmd/operator": 1}
    assert snap["events"] == {"restarts": 1}
