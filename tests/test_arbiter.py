"""Arbiter: priorities, timeouts, deadman override, modes, e-stop latch (explicit time)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.bridge.arbiter import Arbiter
from craneassist.bridge.config import ArbiterConfig
from craneassist.errors import InvalidInput, UnknownName
from craneassist.kinematics.types import TipCommand

OP = TipCommand(v_tip=(0.3, 0.0, 0.0), grip=0.5)
AG = TipCommand(v_tip=(0.0, -0.2, 0.1), rotate=-0.4)
TICK = 0.05


def test_deadman_operator_overrides_agent_at_once():
    a = Arbiter()
    a.submit("agent", AG, 0.0)
    assert a.output(0.0).source == "agent"
    a.submit("operator", OP, 0.01, deadman=True)
    out = a.output(0.01)
    assert out.source == "operator" and out.cmd == OP
    # Deadman released: the agent drives again on the very next evaluation.
    a.submit("operator", OP, 0.02, deadman=False)
    a.submit("agent", AG, 0.02)
    assert a.output(0.02).cmd == AG


def test_manual_mode_ignores_agent():
    a = Arbiter(ArbiterConfig(mode="manual"))
    a.submit("agent", AG, 0.0)
    out = a.output(0.0)
    assert out.source == "none" and out.cmd == TipCommand.zero()
    a.submit("operator", OP, 0.0, deadman=True)
    assert a.output(0.0).cmd == OP


@pytest.mark.parametrize("timeout_source", ["operator", "agent"])
def test_stale_source_gives_zero_within_one_tick_past_timeout(timeout_source):
    cfg = ArbiterConfig()
    timeout = {s.name: s.timeout for s in cfg.sources}[timeout_source]
    a = Arbiter(cfg)
    a.submit(timeout_source, OP if timeout_source == "operator" else AG, 0.0, deadman=True)
    ticks = np.arange(0, 40) * TICK
    first_zero = None
    for t in ticks:
        out = a.output(float(t))
        if out.source == "none":
            first_zero = float(t)
            break
        assert t <= timeout + 1e-12
    assert first_zero is not None
    assert timeout < first_zero <= timeout + TICK + 1e-12


def test_shared_mode_blends_with_growing_operator_authority():
    cfg = ArbiterConfig(mode="shared", alpha=0.4, full_input=0.5)
    a = Arbiter(cfg)
    agent = TipCommand(v_tip=(0.0, 0.5, 0.0))
    a.submit("agent", agent, 0.0)
    a.submit("operator", TipCommand(), 0.0, deadman=True)
    out = a.output(0.0)
    assert out.source == "blend" and out.authority == pytest.approx(0.4)
    np.testing.assert_allclose(out.cmd.v_tip, 0.6 * agent.v_tip)
    prev = 0.4
    for s in (0.1, 0.2, 0.3, 0.45):
        a.submit("operator", TipCommand(v_tip=(s, 0.0, 0.0)), 0.0, deadman=True)
        out = a.output(0.0)
        assert out.authority > prev
        prev = out.authority
        np.testing.assert_allclose(
            out.cmd.v_tip, [out.authority * s, (1 - out.authority) * 0.5, 0.0]
        )
    a.submit("operator", TipCommand(v_tip=(0.0, 0.0, -0.6)), 0.0, deadman=True)
    out = a.output(0.0)
    assert out.authority == 1.0
    np.testing.assert_allclose(out.cmd.v_tip, [0.0, 0.0, -0.6])
    # Without the deadman the agent drives alone.
    a.submit("operator", TipCommand(v_tip=(0.3, 0.0, 0.0)), 0.0, deadman=False)
    assert a.output(0.0).cmd == agent


def test_estop_latches_until_reset_and_old_commands_never_return():
    a = Arbiter()
    a.submit("operator", OP, 0.0, deadman=True)
    a.estop()
    a.submit("operator", OP, 0.01, deadman=True)
    a.submit("agent", AG, 0.01)
    for t in (0.01, 0.02, 5.0):
        out = a.output(t)
        assert out.estop and out.cmd == TipCommand.zero() and out.source == "none"
    a.reset_estop()
    assert a.output(5.0).source == "none"  # nothing from before the reset drives
    a.submit("agent", AG, 5.01)
    assert a.output(5.01).cmd == AG


def test_bad_input():
    a = Arbiter()
    with pytest.raises(UnknownName, match="operator"):
        a.submit("joystick", OP, 0.0)
    with pytest.raises(InvalidInput, match="mode"):
        a.set_mode("turbo")
    a.output(1.0)
    with pytest.raises(InvalidInput, match="backwards"):
        a.output(0.5)
    with pytest.raises(InvalidInput, match="alpha"):
        ArbiterConfig(alpha=1.5)


# -- laws over random event streams -------------------------------------------------------
vel = st.floats(-2.0, 2.0, allow_nan=False)
cmds = st.builds(
    lambda x, y, z, r, g: TipCommand(v_tip=(x, y, z), rotate=r, grip=g),
    vel,
    vel,
    vel,
    st.floats(-1, 1),
    st.floats(-1, 1),
)
events = st.lists(
    st.one_of(
        st.tuples(st.just("submit"), st.sampled_from(["operator", "agent"]), cmds, st.booleans()),
        st.tuples(st.just("mode"), st.sampled_from(["manual", "auto", "shared"])),
        st.tuples(st.just("estop")),
        st.tuples(st.just("reset")),
        st.tuples(st.just("wait"), st.floats(0.0, 0.5)),
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=300, deadline=None)
@given(events)
def test_stale_sources_never_drive_and_estop_is_never_overridden(stream):
    cfg = ArbiterConfig()
    timeout = {s.name: s.timeout for s in cfg.sources}
    a = Arbiter(cfg)
    t = 0.0
    latched = False
    last: dict[str, tuple[float, TipCommand, bool]] = {}  # the test's own record
    for ev in stream:
        if ev[0] == "submit":
            _, src, cmd, dm = ev
            a.submit(src, cmd, t, deadman=dm)
            if not latched:
                last[src] = (t, cmd, dm)
        elif ev[0] == "mode":
            a.set_mode(ev[1])
        elif ev[0] == "estop":
            a.estop()
            latched = True
            last.clear()
        elif ev[0] == "reset":
            a.reset_estop()
            latched = False
            last.clear()
        else:
            t += ev[1]
        out = a.output(t)
        fresh = {s: v for s, v in last.items() if t - v[0] <= timeout[s]}
        if latched:
            assert out.estop and out.source == "none" and out.cmd == TipCommand.zero()
            continue
        if out.source in ("operator", "agent"):
            assert out.source in fresh, "a stale source drove the crane"
            assert out.cmd == fresh[out.source][1]
            if out.source == "operator":
                assert fresh["operator"][2], "operator drove without its deadman"
            else:
                assert a.mode != "manual"
        elif out.source == "blend":
            assert a.mode == "shared" and "operator" in fresh and "agent" in fresh
        else:
            assert out.cmd == TipCommand.zero()
            can_op = "operator" in fresh and fresh["operator"][2]
            can_ag = "agent" in fresh and a.mode != "manual"
            assert not can_op and not can_ag, "a fresh source was ignored"


@pytest.mark.parametrize("mode", ["auto", "shared"])
def test_operator_loss_unsupervised_the_agent_drives_on(mode):
    """Without supervision an operator that goes silent leaves the agent driving."""
    a = Arbiter(ArbiterConfig(mode=mode))
    a.submit("operator", OP, 0.0, deadman=False)
    for k in range(1, 40):  # 2 s, the operator silent after t = 0
        a.submit("agent", AG, k * TICK)
        assert a.output(k * TICK).source == "agent"


@pytest.mark.parametrize("mode", ["auto", "shared"])
def test_operator_loss_supervised_stops_the_agent_within_the_supervision_time(mode):
    cfg = ArbiterConfig(mode=mode, supervision=0.5)
    a = Arbiter(cfg)
    a.submit("agent", AG, 0.0)
    assert a.output(0.0).source == "none"  # no operator heard yet: no autonomy
    last_heartbeat = 1.0
    for k in range(1, 60):
        t = k * TICK
        if t <= last_heartbeat:  # the operator's node publishes, deadman released
            a.submit("operator", OP, t, deadman=False)
        a.submit("agent", AG, t)
        out = a.output(t)
        if t - last_heartbeat <= cfg.supervision:
            assert out.source == "agent" and out.cmd == AG, t
        else:  # the operator node died: the crane stops, however fresh the agent is
            assert out.source == "none" and not out.cmd.v_tip.any(), t
    a.submit("operator", OP, 60 * TICK, deadman=True)  # a supervisor is back and drives
    assert a.output(60 * TICK).source == ("operator" if mode == "auto" else "blend")


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_supervision_must_be_a_positive_time(bad):
    with pytest.raises(InvalidInput, match="supervision"):
        ArbiterConfig(supervision=bad)
