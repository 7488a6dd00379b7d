"""The PyBullet sim node, the mixer and the agent as separate processes over real Zenoh on
127.0.0.1: the scripted expert drives the simulated crane through the bridge; killing the
agent mid-grasp stops the crane, for good. Also ``craneassist demo --bridge`` end to end."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from bridge_helpers import States, free_port, session_conf, spawn, stop

from craneassist.bridge.config import ArbiterConfig

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("pybullet")

TICK = ArbiterConfig().tick
AGENT_TIMEOUT = {s.name: s.timeout for s in ArbiterConfig().sources}["agent"]


def test_scripted_agent_drives_the_pybullet_crane_and_killing_it_mid_grasp_stops_it():
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    mixer = spawn("mixer", "--listen", hub)
    time.sleep(0.3)
    sim = spawn("sim", "--connect", hub, "--pile", "0", "--on-done", "hold")
    agent = spawn("agent", "--connect", hub, "--policy", "scripted")
    try:
        with zenoh.open(session_conf(port)) as session:
            st = States(session)
            t0, first, _ = st.wait_for(lambda r: True, timeout=20)
            assert first.info is not None and first.obs is not None
            assert first.info["target"].shape == (4,) and first.info["episode"] == 0
            # the agent's commands come back on cmd/out and the sim applies them
            st.wait_for(
                lambda r: r[2]["source"] == "agent" and np.linalg.norm(r[2]["v_tip"]) > 0.5, 10
            )
            # mid-grasp: the grasp point is over the target, on its way down
            _, mid, _ = st.wait_for(
                lambda r: np.hypot(*(r[1].info["grasp_point"][:2] - r[1].info["target"][:2])) < 0.5,
                15,
            )
            assert np.linalg.norm(mid.tip - first.tip) > 3.0  # the simulated crane really moved
            assert mid.info["n_grasped"] == 0
            agent.send_signal(signal.SIGKILL)
            agent.wait(timeout=5)
            t_kill = time.monotonic()
            time.sleep(3.0)
            rows = [r for r in st.get() if r[0] > t_kill]
            # within the agent's timeout and a tick (plus scheduling slack) the sim applies zero,
            # and nothing but zero from then on
            zero_from = next(t for t, _, a in rows if a["source"] in ("none", "stale"))
            assert zero_from - t_kill <= AGENT_TIMEOUT + 2 * TICK + 0.1, zero_from - t_kill
            after = [(t, m, a) for t, m, a in rows if t >= zero_from]
            assert all(
                a["source"] in ("none", "stale") and not np.any(a["v_tip"]) for _, _, a in after
            )
            # the crane brakes and stays at rest: tip speed ~0, no drift in the last second
            late = [m for t, m, _ in after if t > zero_from + 1.5]
            assert len(late) > 15
            assert max(np.linalg.norm(m.info["tip_vel"]) for m in late) < 0.02
            tips = np.array([m.tip for m in late])
            assert np.ptp(tips, axis=0).max() < 0.02
            assert sim.poll() is None and mixer.poll() is None
            del st
        sim.send_signal(signal.SIGINT)
        sim.wait(timeout=10)
        assert sim.returncode == 0
    finally:
        for p in (agent, sim, mixer):
            stop(p)


def test_demo_bridge_runs_all_nodes_and_prints_the_timeline():
    port = free_port()
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from craneassist.demo import main; "
            f"sys.exit(main(['--bridge', '--policy', 'scripted', '--duration', '16', '--hub', 'tcp/127.0.0.1:{port}']))",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    lines = out[out.index("timeline") :].splitlines()
    rows = [ln for ln in lines if ln.strip().startswith("t=")]
    sources = [re.search(r"episode \d+\s+(\w+)", ln).group(1) for ln in rows]
    assert sources[0] == "agent"
    first_op = sources.index("operator")  # the scripted operator took over ...
    assert "agent" in sources[first_op:]  # ... and handed back to the agent
    share_line = next(ln for ln in lines if ln.startswith("seconds in control: "))
    shares = dict(kv.split() for kv in share_line.removeprefix("seconds in control: ").split(", "))
    assert float(shares["operator"]) == pytest.approx(4.0, abs=0.6)  # the profile's 4 s deadman
    tips = np.array(
        [[float(v) for v in ln.split("tip=(")[1].split(")")[0].split(",")] for ln in rows]
    )
    assert np.ptp(tips[:, :2], axis=0).max() > 3.0  # the simulated crane moved
