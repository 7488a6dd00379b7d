"""The actuator side owns safety, over real Zenoh on 127.0.0.1 with the PyBullet sim node as
a separate process: while the e-stop is latched nothing moves the crane; a reset is refused
while motion is commanded and the crane moves again only on a command issued after it; after
the mixer is frozen (SIGSTOP) and thawed (SIGCONT) nothing older than its timeout is applied."""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest
from bridge_helpers import States, free_port, listen_conf, session_conf, spawn, stop

from craneassist.bridge import schema
from craneassist.bridge.actuator import GuardConfig
from craneassist.kinematics.types import TipCommand

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("pybullet")

PREFIX = "craneassist/crane1/"
GUARD = GuardConfig()
MOVE = TipCommand(v_tip=(0.3, 0.0, 0.0))
TICK = 0.05


class Publisher(threading.Thread):
    """Publishes ``make()``'s payload on ``key`` at 20 Hz until stopped; ``make`` may change."""

    def __init__(self, session, key: str, make) -> None:
        super().__init__(daemon=True)
        self.pub = session.declare_publisher(PREFIX + key, express=True)
        self.make = make
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            self.pub.put(self.make())
            time.sleep(TICK)

    def stop(self) -> None:
        self.done.set()
        self.join(timeout=2)


def moving_out(ref: float | None = None) -> bytes:
    """A cmd/out as a mixer would publish it for a fresh operator command (or one stamped ``ref``)."""
    now = time.time()
    return schema.encode_command(
        MOVE, now, source="operator", limited=False, ref=now if ref is None else ref
    )


def zero_out() -> bytes:
    return schema.encode_command(TipCommand(), time.time(), source="none", limited=False)


def ptp(rows) -> float:
    return float(np.ptp(np.array([m.tip for _, m, _ in rows]), axis=0).max())


@pytest.fixture
def crane():
    """A sim node connected to this test's session (the hub); no mixer: the test is the mixer."""
    port = free_port()
    with zenoh.open(listen_conf(port)) as session:
        sim = spawn("sim", "--connect", f"tcp/127.0.0.1:{port}", "--pile", "0", "--on-done", "hold")
        try:
            states = States(session)
            states.wait_for(lambda r: True, timeout=60)
            yield session, states, sim
        finally:
            stop(sim)


def test_while_latched_no_cmd_out_moves_the_crane_and_reset_needs_no_motion(crane):
    session, states, sim = crane
    estop = session.declare_publisher(PREFIX + "estop")
    out = Publisher(session, "cmd/out", moving_out)
    out.start()
    try:
        # the crane obeys a fresh command: the sim is live and this is what "moving" looks like
        states.wait_for(lambda r: r[2]["source"] == "operator", timeout=10)
        t0 = time.monotonic()
        time.sleep(1.0)
        assert ptp(states.get(t0)) > 0.1
        estop.put(schema.encode_estop(True))
        states.wait_for(lambda r: r[1].estop and r[2]["source"] == "estop", timeout=5)
        t_latched = time.monotonic()
        time.sleep(0.5)  # the crane brakes
        t1 = time.monotonic()
        time.sleep(1.5)  # moving commands keep arriving, fresh, at 20 Hz
        latched = states.get(t_latched)
        assert all(
            m.estop and a["source"] == "estop" and not np.any(a["v_tip"]) for _, m, a in latched
        )
        assert ptp(states.get(t1)) < 0.01, "the crane moved while latched"
        # a reset while motion is commanded is refused: still latched, still still
        estop.put(schema.encode_estop(False))
        time.sleep(0.5)
        assert all(m.estop for _, m, _ in states.get(t1))
        # no motion commanded (the mixer's zero): the reset is accepted
        out.make = zero_out
        time.sleep(0.2)
        t_reset = time.time()
        estop.put(schema.encode_estop(False))
        _, m, a = states.wait_for(lambda r: not r[1].estop, timeout=5)
        assert a["source"] == "none"
        # a command whose source was issued before the reset does not move the crane ...
        out.make = lambda: moving_out(ref=t_reset - 0.01)
        t2 = time.monotonic()
        time.sleep(1.0)
        assert all(
            a["source"] == "stale" and not np.any(a["v_tip"]) for _, _, a in states.get(t2 + 0.2)
        )
        assert ptp(states.get(t2 + 0.2)) < 0.01
        # ... one issued after it does
        out.make = moving_out
        states.wait_for(lambda r: r[2]["source"] == "operator", timeout=5)
        # and one the sim receives late (its stamp 0.3 s old: queued somewhere) does not
        out.make = lambda: schema.encode_command(
            MOVE, time.time() - 0.3, source="operator", limited=False, ref=time.time() - 0.3
        )
        time.sleep(0.4)
        t3 = time.monotonic()
        time.sleep(1.0)
        assert all(a["source"] == "stale" for _, _, a in states.get(t3))
        assert ptp(states.get(t3 + 0.3)) < 0.01
    finally:
        out.stop()
    assert sim.poll() is None


def test_after_sigstop_and_sigcont_of_the_mixer_nothing_older_than_the_timeout_is_applied():
    """The operator drives; the mixer freezes; the operator goes away during the freeze (its
    last commands wait in the mixer's socket); the mixer thaws. Nothing it then passes on may
    move the crane: every queued command is older than its timeout."""
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    mixer = spawn("mixer", "--listen", hub)
    time.sleep(0.3)
    sim = spawn("sim", "--connect", hub, "--pile", "0", "--on-done", "hold")
    try:
        with zenoh.open(session_conf(port)) as session:
            states = States(session)
            diag = session.declare_subscriber(PREFIX + "diag/mixer", zenoh.handlers.RingChannel(1))
            op = Publisher(
                session,
                "cmd/operator",
                lambda: schema.encode_command(MOVE, time.time(), deadman=True),
            )
            op.start()
            try:
                states.wait_for(lambda r: r[2]["source"] == "operator", timeout=60)
                time.sleep(0.5)
                t_stop = time.monotonic()
                mixer.send_signal(signal.SIGSTOP)  # operator commands queue up at the mixer
                time.sleep(0.5)
                op.stop()  # the operator goes away while the mixer is frozen
                time.sleep(1.0)
                t_cont = time.monotonic()
                mixer.send_signal(signal.SIGCONT)
                time.sleep(1.5)
            finally:
                op.stop()
                mixer.send_signal(signal.SIGCONT)
            rows = states.get()
            # within the sim's timeout (and a tick) of the freeze the crane applies zero ...
            frozen = [
                r for r in rows if t_stop + GUARD.cmd_timeout + 2 * TICK + 0.1 < r[0] < t_cont
            ]
            assert len(frozen) > 10
            assert all(a["source"] == "stale" and not np.any(a["v_tip"]) for _, _, a in frozen)
            # ... and at no tick does it apply a command older than its timeouts by the stamps
            for _, m, a in rows:
                if a["source"] == "operator":
                    assert m.stamp - a["stamp"] <= GUARD.cmd_timeout + TICK, (m.stamp, a)
                    assert m.stamp - a["ref"] <= GUARD.source_timeout + TICK, (m.stamp, a)
            # after the thaw nothing moves the crane: the queued commands were all too old
            thawed = [r for r in rows if r[0] > t_cont]
            assert len(thawed) > 10
            assert all(not np.any(a["v_tip"]) for _, _, a in thawed), [a for _, _, a in thawed][:5]
            assert ptp(thawed) < 0.01
            # the mixer itself dropped what queued up while it was frozen, by the stamps
            rep = json.loads(diag.recv().payload.to_bytes())
            assert rep["reasons"]["cmd/operator"]["stale"] > 5, rep
            del states
    finally:
        stop(sim)
        stop(mixer)


def test_after_kill_9_of_the_mixer_the_crane_is_at_rest_within_its_timeout_and_a_tick():
    """The operator drives through the mixer; the mixer is killed (SIGKILL, nothing flushed).
    The crane applies zero within the sim's command timeout plus a tick, and stays at rest."""
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    sim_port = free_port()
    # the sim listens itself, so that it keeps its link to this test when the mixer dies
    sim = spawn("sim", "--listen", f"tcp/127.0.0.1:{sim_port}", "--connect", hub, "--pile", "0",
                "--on-done", "hold")  # fmt: skip
    mixer = spawn("mixer", "--listen", hub)
    try:
        with zenoh.open(session_conf(sim_port)) as session:
            states = States(session)
            op = Publisher(
                session,
                "cmd/operator",
                lambda: schema.encode_command(MOVE, time.time(), deadman=True),
            )
            op.start()
            try:
                states.wait_for(lambda r: r[2]["source"] == "operator", timeout=60)
                time.sleep(0.5)
                t_kill = time.monotonic()
                mixer.send_signal(signal.SIGKILL)
                time.sleep(1.5)
            finally:
                op.stop()
            rows = states.get()
            before = [r for r in rows if t_kill - 0.5 < r[0] < t_kill]
            assert ptp(before) > 0.05  # the operator was moving the crane through the mixer
            after = [r for r in rows if r[0] > t_kill]
            assert len(after) > 10
            moving = [r[0] - t_kill for r in after if np.any(r[2]["v_tip"])]
            assert not moving or max(moving) <= GUARD.cmd_timeout + 2 * TICK + 0.1, moving
            late = [r for r in after if r[0] > t_kill + GUARD.cmd_timeout + 2 * TICK + 0.1]
            assert len(late) > 10 and ptp(late) < 0.01
            for _, m, a in rows:  # nothing applied older than the timeout by its stamps
                if a["source"] == "operator":
                    assert m.stamp - a["stamp"] <= GUARD.cmd_timeout + TICK, (m.stamp, a)
            del states
    finally:
        stop(sim)
        stop(mixer)
