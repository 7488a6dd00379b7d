"""Every node counts what it drops and why, publishes the counters on diag/<node> and logs
them; the mixer's geo-fence answers its first limited command within a tick. Real nodes as
processes over Zenoh on 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from bridge_helpers import Diag, Listener, free_port, session_conf, spawn, stop

from craneassist.bridge import schema
from craneassist.bridge.config import ArbiterConfig
from craneassist.kinematics.types import TipCommand

zenoh = pytest.importorskip("zenoh")

TICK = ArbiterConfig().tick
PREFIX = "craneassist/crane1/"


def test_first_fence_limited_command_is_answered_within_a_tick(tmp_path):
    from craneassist.benchmarks.bridge import BESIDE_CAB, ZONES
    from craneassist.kinematics.crane_model import CraneModel

    zones = tmp_path / "zones.toml"
    zones.write_text(ZONES)
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}", "--zones", str(zones))
    try:
        with zenoh.open(session_conf(port)) as session:
            lis = Listener(session)
            lis.wait_for("cmd/out", lambda m: m.source == "none", timeout=20)
            state = session.declare_publisher(PREFIX + "state")
            op = session.declare_publisher(PREFIX + "cmd/operator", express=True)
            # the crane beside the cab, the operator pushing into it: the QP must cut in
            q = np.array(BESIDE_CAB)
            tip = CraneModel.default().tip_position(q)
            st_ = schema.StateMsg(time.time(), q, np.zeros(4), tip)
            state.put(st_.to_json())
            time.sleep(0.3)
            t0 = time.monotonic()
            op.put(
                schema.encode_command(TipCommand(v_tip=(-0.8, 0.2, 0.0)), time.time(), deadman=True)
            )
            t, m = lis.wait_for("cmd/out", lambda m: m.source == "operator", timeout=5)
            assert m.limited is True and m.cmd.v_tip[0] > -0.8  # the fence cut in
            assert t - t0 < TICK, f"first limited command took {1e3 * (t - t0):.1f} ms"
            del lis
    finally:
        stop(mixer)


def test_agent_counts_and_reports_what_it_drops(tmp_path):
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}")
    with zenoh.open(session_conf(port)) as session:
        diag = Diag(session)
        diag.wait_for("mixer", lambda r: True)
        agent = spawn(
            "agent",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--policy",
            "bridge_helpers:ApproachPolicy",
        )
        try:
            diag.wait_for("agent", lambda r: True)
            state = session.declare_publisher(PREFIX + "state")
            camera = session.declare_publisher(PREFIX + "camera")
            time.sleep(0.5)
            state.put(
                b'{"stamp": 1, "q": [0, 0, 0, 0], "qdot": [0, 0, 0, 0], "tip": [1e999, 0, 0]}'
            )
            time.sleep(0.2)
            camera.put(b"\x00" * 100)  # wrong size
            time.sleep(0.2)
            # a good state without the policy's observation, then one with it but no camera yet
            state.put(schema.StateMsg(time.time(), np.zeros(4), np.zeros(4), np.zeros(3)).to_json())
            time.sleep(0.2)
            state.put(
                schema.StateMsg(
                    time.time(), np.zeros(4), np.zeros(4), np.zeros(3), obs=np.zeros(16)
                ).to_json()
            )
            rep = diag.wait_for("agent", lambda r: sum(r["dropped"].values()) >= 4)
            assert rep["reasons"]["state"] == {"malformed": 1, "no obs": 1, "no fresh camera": 1}
            assert rep["reasons"]["camera"] == {"malformed": 1}
            assert "32768 bytes" in rep["last_reason"]["camera"]
            # now a camera image and a state: the agent acts and counts what it published
            camera.put(schema.encode_camera(np.zeros((2, 64, 64), np.float32)))
            time.sleep(0.1)
            state.put(
                schema.StateMsg(
                    time.time(), np.zeros(4), np.zeros(4), np.zeros(3), obs=np.ones(16)
                ).to_json()
            )
            rep = diag.wait_for("agent", lambda r: r["events"].get("published", 0) >= 1)
            assert rep["node"] == "agent" and rep["policy"] == "bridge_helpers:ApproachPolicy"
            agent.send_signal(signal.SIGINT)
            _, err = agent.communicate(timeout=10)
            assert agent.returncode == 0, err
            assert (
                "dropping state messages (malformed)" in err and "dropping camera messages" in err
            )
            assert "agent stopped:" in err
        finally:
            stop(agent)
            stop(mixer)
        del diag


def test_sim_counts_and_reports_what_it_drops():
    pytest.importorskip("pybullet")
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}")
    with zenoh.open(session_conf(port)) as session:
        diag = Diag(session)
        diag.wait_for("mixer", lambda r: True)
        sim = spawn("sim", "--connect", f"tcp/127.0.0.1:{port}", "--pile", "0", "--on-done", "hold")
        try:
            diag.wait_for("sim", lambda r: r["accepted"].get("cmd/out", 0) > 0, timeout=60)
            pubs = {k: session.declare_publisher(PREFIX + k) for k in ("cmd/out", "mode", "estop")}
            for k, payload in (("cmd/out", b"{oops"), ("mode", b'"warp"'), ("estop", b"false")):
                pubs[k].put(payload)
                time.sleep(0.15)  # the sim keeps only the newest message per key and tick
            rep = diag.wait_for("sim", lambda r: sum(r["dropped"].values()) >= 3)
            for k in ("cmd/out", "mode", "estop"):
                assert rep["reasons"][k]["malformed"] >= 1, rep
            assert rep["node"] == "sim" and rep["estop"] is False
            sim.send_signal(signal.SIGINT)
            _, err = sim.communicate(timeout=20)
            assert sim.returncode == 0, err
            assert "dropping mode messages (malformed)" in err
        finally:
            stop(sim)
            stop(mixer)
        del diag


def test_operator_reports_what_it_published(tmp_path):
    prof = tmp_path / "op.toml"
    prof.write_text('rate = 20.0\n[[segment]]\nduration = 1.5\ndeadman = true\nmode = "shared"\n')
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}")
    with zenoh.open(session_conf(port)) as session:
        diag = Diag(session)
        diag.wait_for("mixer", lambda r: True)
        op = spawn("operator", "--connect", f"tcp/127.0.0.1:{port}", "--profile", str(prof))
        try:
            rep = diag.wait_for("operator", lambda r: r["events"].get("published", 0) >= 5)
            assert rep["events"].get("mode") == 1 and rep["dropped"] == {}
            _, err = op.communicate(timeout=20)
            assert op.returncode == 0 and "operator stopped:" in err, err
            assert diag.wait_for("mixer", lambda r: r["mode"] == "shared")
        finally:
            stop(op)
            stop(mixer)
        del diag
