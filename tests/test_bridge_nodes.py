"""Real Zenoh sessions on 127.0.0.1 in separate processes (multicast scouting off)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest
from bridge_helpers import Listener, free_port, session_conf, spawn, stop

from craneassist.bridge import schema
from craneassist.bridge.config import ArbiterConfig
from craneassist.kinematics.types import TipCommand

zenoh = pytest.importorskip("zenoh")

CFG = ArbiterConfig()
TIMEOUT = {s.name: s.timeout for s in CFG.sources}
TICK = CFG.tick
SLACK = 0.06  # scheduling jitter allowance on a shared 2-core machine [s]


@pytest.fixture
def hub():
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}")
    with zenoh.open(session_conf(port)) as session:
        lis = Listener(session)
        try:
            lis.wait_for("cmd/out", lambda m: m.source == "none", timeout=15)
            yield port, mixer, session, lis
        finally:
            del lis
            stop(mixer)


def test_operator_commands_flow_and_killing_the_operator_stops_within_a_tick(hub, tmp_path):
    port, mixer, session, lis = hub
    prof = tmp_path / "op.toml"
    prof.write_text(
        "rate = 20.0\n[[segment]]\nduration = 60\nv_tip = [0.2, -0.1, 0.05]\ngrip = 0.5\ndeadman = true\n"
    )
    op = spawn("operator", "--connect", f"tcp/127.0.0.1:{port}", "--profile", str(prof))
    try:
        _, m = lis.wait_for("cmd/out", lambda m: m.source == "operator", timeout=15)
        np.testing.assert_allclose(m.cmd.v_tip, [0.2, -0.1, 0.05])
        assert m.cmd.grip == 0.5 and m.limited is False and m.ref is not None
        time.sleep(0.5)
        op.send_signal(signal.SIGKILL)
        op.wait(timeout=5)
        time.sleep(TIMEOUT["operator"] + 0.5)
        last_in = lis.get("cmd/operator")[-1][0]
        outs = [(t, m) for t, m in lis.get("cmd/out") if t > last_in]
        first_zero = next(t for t, m in outs if m.source == "none")
        assert all(m.source == "operator" for t, m in outs if t < first_zero)
        delay = first_zero - last_in
        assert TIMEOUT["operator"] - SLACK < delay <= TIMEOUT["operator"] + TICK + SLACK, delay
        after = [m for t, m in outs if t >= first_zero]
        assert after and all(m.source == "none" and not np.any(m.cmd.v_tip) for m in after)
    finally:
        stop(op)
    assert mixer.poll() is None


def test_malformed_messages_are_dropped_and_counted_and_the_mixer_keeps_running(hub):
    port, mixer, session, lis = hub
    good = json.loads(schema.encode_command(TipCommand(v_tip=(0.1, 0, 0)), 1.0, deadman=True))
    bad = {
        "cmd/operator": [
            b"{oops",
            b'{"v_tip": [NaN, 0, 0], "rotate": 0, "grip": 0, "stamp": 1}',
            json.dumps({**good, "v_tip": [0, 0]}).encode(),
            json.dumps({**good, "v_tip": [1e200, 0, 0]}).encode(),
            b"\x00\xff" * 20000,
        ],
        "cmd/agent": [b"[]", json.dumps({**good, "grip": 7}).encode()],
        "state": [b'{"stamp": 1, "q": [0,0,0,0], "qdot": [0,0,0,0], "tip": [0, 0]}'],
        "mode": [b'"warp"'],
        "estop": [b"false"],
    }
    pubs = {k: session.declare_publisher(f"craneassist/crane1/{k}") for k in bad}
    for k, payloads in bad.items():
        for p in payloads:
            pubs[k].put(p)
    good["stamp"] = time.time()
    pubs["cmd/operator"].put(json.dumps(good).encode())
    _, m = lis.wait_for("cmd/out", lambda m: m.source == "operator", timeout=5)
    np.testing.assert_allclose(m.cmd.v_tip, [0.1, 0, 0])
    want = {k: len(v) for k, v in bad.items()}
    _, st = lis.wait_for("diag/mixer", lambda s: s["dropped"] == want, timeout=5)
    assert st["accepted"].get("cmd/operator") == 1
    assert st["reasons"] == {k: {"malformed": n} for k, n in want.items()}  # and why
    assert st["node"] == "mixer" and "non-finite" not in st["last_reason"]["cmd/agent"]
    assert mixer.poll() is None
    # Ctrl-C: the mixer closes its session and exits promptly with its final counts.
    mixer.send_signal(signal.SIGINT)
    out, err = mixer.communicate(timeout=5)
    assert mixer.returncode == 0
    assert json.loads(out.strip().splitlines()[-1])["dropped"] == want
    for k in want:  # each key's first drop is logged with its reason
        assert f"dropping {k} messages (malformed)" in err, err


def test_killing_the_agent_mid_grasp_leaves_the_crane_stopped(hub):
    """The test plays the crane: a point grapple that integrates cmd/out at 20 Hz and
    publishes state (with the policy's observation) and camera for the agent node."""
    port, mixer, session, lis = hub
    target = np.array([5.0, 1.0, 0.5])
    pos = np.array([3.0, -1.0, 2.0])
    lock = threading.Lock()
    trace: list[tuple[float, np.ndarray, np.ndarray]] = []
    done = threading.Event()
    st_pub = session.declare_publisher("craneassist/crane1/state")
    cam_pub = session.declare_publisher("craneassist/crane1/camera")
    out_sub = session.declare_subscriber(
        "craneassist/crane1/cmd/out", zenoh.handlers.RingChannel(1)
    )
    cam = schema.encode_camera(np.zeros((2, 64, 64), np.float32))

    def crane():
        nonlocal pos
        v = np.zeros(3)
        while not done.is_set():
            s = out_sub.try_recv()
            if s is not None:
                v = schema.decode_command(s.payload.to_bytes()).cmd.v_tip
            pos = pos + TICK * v
            with lock:
                trace.append((time.monotonic(), pos.copy(), v.copy()))
            obs = np.concatenate([pos - target, v, [np.linalg.norm(v)], np.zeros(9)])
            st_pub.put(
                schema.StateMsg(time.time(), np.zeros(4), np.zeros(4), pos, obs=obs).to_json()
            )
            cam_pub.put(cam)
            time.sleep(TICK)

    th = threading.Thread(target=crane, daemon=True)
    th.start()
    agent = spawn(
        "agent", "--connect", f"tcp/127.0.0.1:{port}", "--policy", "bridge_helpers:ApproachPolicy"
    )
    try:
        lis.wait_for(
            "cmd/out",
            lambda m: m.source == "agent" and np.linalg.norm(m.cmd.v_tip) > 0.1,
            timeout=20,
        )
        time.sleep(0.6)
        with lock:
            moved = np.linalg.norm(trace[-1][1] - trace[0][1])
        assert moved > 0.2  # the agent drives the crane towards the logs
        assert np.linalg.norm(pos - target) > 0.3  # still mid-approach when it dies
        agent.send_signal(signal.SIGKILL)
        agent.wait(timeout=5)
        t_kill = time.monotonic()
        time.sleep(TIMEOUT["agent"] + TICK + 1.0)
        done.set()
        th.join(timeout=2)
        last_in = lis.get("cmd/agent")[-1][0]
        with lock:
            late = [(t, p, v) for t, p, v in trace if t > last_in + TIMEOUT["agent"] + TICK + SLACK]
        assert late and all(not np.any(v) for _, _, v in late), "the crane kept moving"
        assert np.ptp(np.array([p for _, p, _ in late]), axis=0).max() == 0.0
        assert last_in <= t_kill
    finally:
        done.set()
        stop(agent)


def test_lowlatency_nodes_carry_commands_and_a_standard_peer_still_hears_them(tmp_path):
    """``--lowlatency`` (zenoh's low-latency transport, QoS off) on the mixer and the
    operator: the command reaches ``cmd/out``, and this test's standard-transport session
    (connected to the same hub) receives both."""
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import session_config

    assert (
        session_config(TransportConfig(lowlatency=True)).get_json("transport/unicast/lowlatency")
        == "true"
    )
    assert session_config(TransportConfig()).get_json("transport/unicast/lowlatency") == "false"
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}", "--lowlatency")
    prof = tmp_path / "op.toml"
    prof.write_text(
        "rate = 20.0\n[[segment]]\nduration = 60\nv_tip = [-0.1, 0.2, 0.0]\ndeadman = true\n"
    )
    op = None
    try:
        with zenoh.open(session_conf(port)) as session:
            lis = Listener(session)
            lis.wait_for("cmd/out", lambda m: m.source == "none", timeout=15)
            op = spawn(
                "operator",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--profile",
                str(prof),
                "--lowlatency",
            )
            _, m = lis.wait_for("cmd/out", lambda m: m.source == "operator", timeout=15)
            np.testing.assert_allclose(m.cmd.v_tip, [-0.1, 0.2, 0.0])
            lis.wait_for("cmd/operator", lambda m: m.deadman is True, timeout=5)
            del lis
    finally:
        if op is not None:
            stop(op)
        stop(mixer)


def test_session_config_sets_the_shared_runtime_pool_unless_the_user_did(monkeypatch):
    """Nodes run zenoh's runtimes on one pool of two threads; a ZENOH_RUNTIME of the user's wins.
    The node processes of the tests above run with it, so they show that zenoh accepts it."""
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import ZENOH_RUNTIME, session_config

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    session_config(TransportConfig())
    assert os.environ["ZENOH_RUNTIME"] == ZENOH_RUNTIME
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 3))")
    session_config(TransportConfig())
    assert os.environ["ZENOH_RUNTIME"] == "(app: (worker_threads: 3))"


@pytest.mark.parametrize("echo", [False, True])
def test_bench_round_trip_answers_every_command(tmp_path, echo):
    """``craneassist bench bridge``'s measurement: every command comes back (through the mixer
    node, or the bare echo node of its baseline), each matched to its own stamp."""
    from craneassist.benchmarks.bridge import ZONES, round_trip

    zones = tmp_path / "zones.toml"
    zones.write_text(ZONES)
    res = round_trip(30, None, zones, echo=echo)
    rtt, lost = res.rtt, res.lost
    assert lost == 0 and len(rtt) == 30
    assert all(0.0 < t < 0.5 for t in rtt)


def test_bench_round_trip_under_tls_answers_every_command(tmp_path):
    """``craneassist bench bridge --tls``: the mixer node and this process on mutual TLS."""
    pytest.importorskip("cryptography")
    from craneassist.benchmarks.bridge import ZONES, round_trip
    from craneassist.bridge.tls import make_keys

    zones = tmp_path / "zones.toml"
    zones.write_text(ZONES)
    make_keys(tmp_path / "keys")
    res = round_trip(30, 50.0, zones, tls=tmp_path / "keys")
    assert res.lost == 0 and len(res.rtt) == 30 and all(0.0 < t < 0.5 for t in res.rtt)


def test_bench_round_trip_with_a_view_draws_the_state_feed(tmp_path):
    """``craneassist bench bridge --view``: a view node draws the 20 Hz state feed while the
    commands go round; it keeps up (a frame per state, give or take the first and last)."""
    pytest.importorskip("rerun")
    from craneassist.benchmarks.bridge import ZONES, round_trip

    zones = tmp_path / "zones.toml"
    zones.write_text(ZONES)
    res = round_trip(100, 50.0, zones, view=tmp_path / "v.rrd")
    assert res.lost == 0 and len(res.rtt) == 100
    assert res.states >= 40 and res.frames >= res.states - 3
    assert (tmp_path / "v.rrd").stat().st_size > 0
