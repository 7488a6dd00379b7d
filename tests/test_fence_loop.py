"""The whole-crane fence in closed loop in PyBullet against an adversarial operator (random
directions and speeds up to the limit, straight at every zone, past the reach, down at the
terrain): no state with the tip, the grapple or a boom link inside a keep-out, outside the
reach or below the terrain clearance; on the crane itself and at the mixer, on states one tick
old. Also the fence in the mixer and the actuator guard, and over Zenoh with the sim node."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from craneassist.bridge import Arbiter, Mixer, schema
from craneassist.bridge.actuator import ActuatorGuard
from craneassist.bridge.crane_fence import CraneFence
from craneassist.bridge.heightmap import HeightMap
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

pytest.importorskip("pybullet")

ROOT = Path(__file__).resolve().parents[1]
ZONES = ROOT / "examples" / "zones.toml"
BODIES = {"tip", "grapple", "main_boom", "outer_boom", "telescope"}
ZONE_NAMES = {"cab", "tree", "person", "reach", "ground"}


@pytest.mark.parametrize("mixer, commands, seed", [(False, 400, 11), (True, 250, 12)])
def test_adversarial_operator_gets_no_part_of_the_crane_into_any_zone(mixer, commands, seed):
    from craneassist.benchmarks.fence import run_adversary

    rep = run_adversary(commands, ZONES, seed=seed, episode=125, mixer=mixer)
    ca = rep.approach
    assert rep.commands == commands and ca.states == commands
    assert set(ca.closest) == BODIES
    assert all(set(z) == ZONE_NAMES for z in ca.closest.values())
    assert ca.violating == 0, (ca.worst, "\n".join(ca.table()))
    assert rep.limited > commands // 4  # the operator really pushed: the fence worked hard
    assert sum(rep.kinds.values()) > 10 and all(rep.kinds.values())


def test_bench_fence_command_prints_the_closest_approaches(capsys):
    from craneassist.cli import main

    assert main(["bench", "fence", "--commands", "40", "--episode", "20"]) == 0
    out = capsys.readouterr().out
    assert "closest approach of each body to each zone" in out
    for body in BODIES:
        assert f"  {body}" in out
    assert "below the clearance: 0 of 40" in out


def _beside_cab():
    from craneassist.benchmarks.bridge import BESIDE_CAB

    return np.array(BESIDE_CAB)


def test_mixer_with_a_crane_fence_waits_for_state_and_terrain():
    fence = CraneFence.from_file(ZONES).for_mixer()
    m = Mixer(Arbiter(), fence)
    push = TipCommand(v_tip=[-2.0, 0.5, 0.0])
    m.arbiter.submit("operator", push, 0.0, deadman=True)
    out = m.output(0.0)
    assert out.active == ("no-state",) and not out.cmd.v_tip.any()
    q = _beside_cab()
    st = schema.StateMsg(0.0, q, np.zeros(4), fence.crane.tip_position(q))
    m.update_state(st)
    out = m.output(0.01)
    assert out.active == ("no-terrain",) and not out.cmd.v_tip.any()  # terrain = "wire"
    m.update_terrain(HeightMap.flat(0.0))
    out = m.output(0.02)
    assert out.limited and out.cmd.v_tip[0] > -2.0  # the whole-crane fence cut in
    with pytest.raises(InvalidInput):
        m.update_state(schema.StateMsg(0.0, np.zeros(3), np.zeros(3), np.zeros(3)))
    assert m.output(0.03).limited  # the last good state stays
    with pytest.raises(InvalidInput, match="update_state"):
        m.update_tip([1.0, 0.0, 1.0])


def test_actuator_guard_filters_at_the_crane_state_and_gives_the_resolver_its_rows():
    from craneassist.bridge.schema import CommandMsg

    fence = CraneFence.from_file(ZONES)
    g = ActuatorGuard(fence=fence)
    assert g.limit is not None
    now = 1000.0
    g.offer(CommandMsg(TipCommand(v_tip=(-2.0, 0.5, 0.0)), now, source="operator", ref=now))
    q = _beside_cab()
    st = schema.StateMsg(now, q, np.zeros(4), fence.crane.tip_position(q))
    a = g.command(now + 0.01, st.tip, st)
    assert a.limited and a.cmd.v_tip[0] > -2.0 and g.counters.events["fence limited"] == 1
    assert g.limit.at is not None and np.allclose(g.limit.at.q, q)
    blind = g.command(now + 0.02, st.tip)  # no state: the fence cannot vouch, nothing moves
    assert blind.limited and not blind.cmd.v_tip.any()
    g.set_fence(fence.with_terrain(HeightMap.flat(0.4)))
    assert g.limit.fence.terrain.rim == 0.4 and g.limit.at is None


def test_sim_node_with_zones_publishes_its_grapple_and_terrain_and_fences_the_crane():
    """Over Zenoh: the sim node's state carries the grapple point (the world's), its terrain
    is the pile's heightfield, and a push at the cab from cmd/out is limited on the crane."""
    zenoh = pytest.importorskip("zenoh")
    from bridge_helpers import free_port, listen_conf, spawn, stop

    from craneassist.sim.library import load_library

    port = free_port()
    with zenoh.open(listen_conf(port)) as session:
        got: dict[str, list] = {"state": [], "terrain": []}

        def keep(key):
            def cb(sample):
                got[key].append(sample.payload.to_bytes())

            return cb

        subs = [session.declare_subscriber(f"craneassist/crane1/{k}", keep(k)) for k in got]
        out = session.declare_publisher("craneassist/crane1/cmd/out", express=True)
        sim = spawn(
            "sim", "--connect", f"tcp/127.0.0.1:{port}", "--pile", "2", "--zones", str(ZONES)
        )
        try:
            end = time.monotonic() + 30
            while not (got["state"] and got["terrain"]) and time.monotonic() < end:
                time.sleep(0.05)
            assert got["state"] and got["terrain"], sim.stderr.read() if sim.poll() else ""
            st = schema.decode_state(got["state"][-1])
            assert st.grapple is not None and st.grapple_vel is not None
            np.testing.assert_allclose(st.grapple, st.info["grapple_pos"], atol=1e-9)
            assert 0.55 < np.linalg.norm(st.grapple - st.tip) < 0.71
            _, hm = schema.decode_terrain(got["terrain"][-1])
            pile = load_library("eval")[2]
            np.testing.assert_allclose(hm.heights, pile.terrain.heights, atol=1e-5)
            # drive straight down at full speed for 2 s: the crane stops above the ground
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                now = time.time()
                cmd = TipCommand(v_tip=(0.0, 0.0, -4.0))
                out.put(schema.encode_command(cmd, now, source="operator", ref=now))
                time.sleep(0.05)
            last = [json.loads(b) for b in got["state"][-20:]]
            assert any(s["applied"]["limited"] for s in last)
            st = schema.decode_state(got["state"][-1])
            ground = float(hm.height(st.grapple[0], st.grapple[1]))
            assert st.grapple[2] - ground > 0.3  # above the clearance
        finally:
            stop(sim)
            for sub in subs:
                sub.undeclare()
