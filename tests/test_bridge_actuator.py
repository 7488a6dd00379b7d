"""The actuator side's guard, in-process with explicit clocks: the e-stop latch, freshness by
the sender's stamp, the reset rules and the fence at the crane's own tip."""

from __future__ import annotations

import numpy as np
import pytest

from craneassist.bridge.actuator import ActuatorGuard, GuardConfig
from craneassist.bridge.geofence import Box, GeoFence
from craneassist.bridge.schema import CommandMsg
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

T = 1_000_000.0  # a wall-clock time [s]
MOVE = TipCommand(v_tip=(0.3, 0.0, 0.0), grip=0.5)


def out(
    stamp: float, cmd: TipCommand = MOVE, ref: float | None = None, source: str = "operator"
) -> CommandMsg:
    return CommandMsg(
        cmd=cmd, stamp=stamp, source=source, limited=False, ref=stamp if ref is None else ref
    )


def zero(stamp: float) -> CommandMsg:
    return CommandMsg(cmd=TipCommand(), stamp=stamp, source="none", limited=False)


def test_a_fresh_command_is_applied_as_it_is():
    g = ActuatorGuard()
    g.offer(out(T))
    a = g.command(T + 0.01)
    assert (
        a.cmd == MOVE and a.source == "operator" and a.stamp == T and a.ref == T and not a.limited
    )
    assert g.command(T + 0.01, tip=None).cmd == MOVE  # no fence: the tip is not needed


def test_nothing_received_is_zero():
    a = ActuatorGuard().command(T)
    assert a.cmd == TipCommand() and a.source == "none"


@pytest.mark.parametrize(
    "msg, now, reason",
    [
        (out(T), T + 0.21, "stale"),  # cmd/out older than cmd_timeout (0.2 s)
        (out(T, ref=T - 0.36), T + 0.01, "stale source"),  # its source command older than 0.35 s
        (out(T + 0.06), T, "from the future"),  # beyond the clock tolerance (0.05 s)
        (out(T, ref=T + 0.06), T, "from the future"),
    ],
)
def test_commands_too_old_or_from_the_future_are_refused_and_counted_once(msg, now, reason):
    g = ActuatorGuard()
    g.offer(msg)
    for k in range(5):  # every tick refuses it; it is counted once
        a = g.command(now + 0.001 * k)
        assert a.cmd == TipCommand() and a.source == "stale"
    assert g.counters.reasons[("cmd/out", reason)] == 1 and g.counters.counts["cmd/out"] == 1


def test_within_the_tolerances_is_applied():
    g = ActuatorGuard()
    g.offer(out(T + 0.04, ref=T - 0.3))
    assert g.command(T).cmd == MOVE
    g.offer(out(T + 0.2))
    assert g.command(T + 0.399).cmd == MOVE  # just under 0.2 s old


def test_only_the_newest_command_is_kept_and_an_older_one_never_replaces_it():
    g = ActuatorGuard()
    g.offer(out(T))
    g.offer(out(T + 0.05, cmd=TipCommand(v_tip=(0.0, 0.1, 0.0))))
    g.offer(out(T + 0.01))  # arrives late
    assert np.allclose(g.command(T + 0.06).cmd.v_tip, [0.0, 0.1, 0.0])
    assert g.counters.reasons[("cmd/out", "out of order")] == 1


def test_after_a_stall_a_queued_command_is_not_released():
    g = ActuatorGuard()
    for k in range(20):  # queued while the crane's loop was stalled for a second
        g.offer(out(T + 0.05 * k))
    assert g.command(T + 0.95 + 0.3).source == "stale"  # the newest is 0.3 s old by now


def test_while_latched_nothing_moves_the_crane():
    g = ActuatorGuard()
    g.offer(out(T))
    g.latch()
    for k in range(10):
        g.offer(out(T + 0.05 * k))
        a = g.command(T + 0.05 * k + 0.001)
        assert a.cmd == TipCommand() and a.source == "estop"
    assert g.latched and g.counters.reasons[("cmd/out", "estop latched")] == 10


def test_reset_is_refused_while_motion_is_commanded():
    g = ActuatorGuard(latched=True)
    g.offer(out(T))
    assert g.request_reset(T + 0.05) is False and g.latched
    assert g.counters.reasons[("estop", "reset refused")] == 1
    g.offer(zero(T + 0.1))  # the mixer's zero: no motion commanded
    assert g.request_reset(T + 0.12) is True and not g.latched
    g2 = ActuatorGuard(latched=True)
    g2.offer(out(T))
    assert g2.request_reset(T + 0.5) is True  # a moving command that is stale commands nothing


def test_after_a_reset_only_commands_issued_after_it_move_the_crane():
    g = ActuatorGuard(latched=True)
    assert g.request_reset(T) is True
    # a cmd/out published after the reset, but carrying a source command from before it
    g.offer(out(T + 0.01, ref=T - 0.05))
    assert g.command(T + 0.02).source == "stale"
    assert g.counters.reasons[("cmd/out", "before reset")] == 1
    g.offer(out(T + 0.03, ref=T + 0.02))
    assert g.command(T + 0.04).cmd == MOVE


def test_the_fence_is_applied_again_at_the_crane_tip():
    fence = GeoFence([Box("cab", [1.0, -1.0, 0.0], [2.0, 1.0, 3.0])])
    g = ActuatorGuard(fence=fence)
    g.offer(out(T, cmd=TipCommand(v_tip=(1.0, 0.0, 0.0), grip=0.5)))
    a = g.command(T + 0.01, tip=(0.8, 0.0, 1.0))  # 0.05 m from the inflated cab: must slow
    assert a.limited and a.cmd.v_tip[0] < 1.0 and a.cmd.grip == 0.5
    assert g.counters.events["fence limited"] == 1
    far = g.command(T + 0.02, tip=(-5.0, 0.0, 1.0))
    assert not far.limited and far.cmd.v_tip[0] == 1.0
    assert g.command(T + 0.03, tip=None).cmd.v_tip.tolist() == [0.0, 0.0, 0.0]  # no tip: no motion


def test_bad_config_and_input():
    with pytest.raises(InvalidInput, match="cmd_timeout"):
        GuardConfig(cmd_timeout=0.0)
    with pytest.raises(InvalidInput, match="clock_tolerance"):
        GuardConfig(clock_tolerance=float("nan"))
    with pytest.raises(InvalidInput, match="CommandMsg"):
        ActuatorGuard().offer(MOVE)
