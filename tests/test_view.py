"""The Rerun view: a recorded episode of the real env read back with Rerun's own reader, the
crane's link poses against the PyBullet world, and the wire-only view of a crane on Zenoh."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from craneassist.errors import MissingExtra

ROOT = Path(__file__).resolve().parents[1]
ZONES = ROOT / "examples" / "zones.toml"
LINKS = (
    "forwarder",
    "pillar",
    "main_boom_link",
    "outer_boom_link",
    "telescope_link",
    "grapple_head",
    "jaw_left_link",
    "jaw_right_link",
)
STEPS = 8


def test_without_rerun_the_view_names_its_extra(monkeypatch):
    import craneassist.view as view

    monkeypatch.setitem(sys.modules, "rerun", None)  # an import of rerun now fails
    with pytest.raises(MissingExtra, match=r"craneassist\[view\]"):
        view.EpisodeRecorder  # noqa: B018


@pytest.fixture(scope="module")
def rerun():
    return pytest.importorskip("rerun")


@pytest.fixture(scope="module")
def env():
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    e = make_env(EnvConfig(pile_library="eval", difficulty=1.0))
    yield e
    e.close()


def _episode(env, steps: int, recorder=None):
    """Reset to evaluation pile 0 and run the scripted expert ``steps`` ticks; returns the
    world state after the last one."""
    from craneassist.policies import load

    policy = load("scripted")
    obs, info = env.reset(seed=0, options={"pile": 0})
    policy.reset()
    if recorder is not None:
        recorder.log_reset(env, obs, info)
    for _ in range(steps):
        cmd = policy.act(obs, info)
        obs, _, term, trunc, info = env.step(env.action_from_command(cmd))
        if recorder is not None:
            recorder.log_step(env, obs, info, cmd)
        assert not (term or trunc)
    return env.world.state()


@pytest.fixture(scope="module")
def recorded(rerun, env, tmp_path_factory):
    from craneassist.view.readback import read_recording
    from craneassist.view.recorder import EpisodeRecorder

    path = tmp_path_factory.mktemp("view") / "episode.rrd"
    with EpisodeRecorder(path, zones=ZONES) as rec:
        state = _episode(env, STEPS, rec)
        assert rec.tick == STEPS + 1
    return path, read_recording(path), state


def test_recording_holds_the_scene_and_the_signals(recorded):
    _, rec, _ = recorded
    expected = {f"/scene/crane/{link}" for link in LINKS}
    expected |= {f"/scene/crane/{link}/shape" for link in LINKS}
    expected |= {
        "/scene/crane/hanger",
        "/scene/logs",
        "/scene/ground/terrain",
        "/scene/ground/apron",
        "/scene/target",
        "/scene/paths/tip",
        "/scene/paths/grapple",
        "/scene/zones/cab",
        "/scene/zones/tree",
        "/scene/zones/person",
        "/scene/zones/cab/margin",
        "/scene/zones/reach",
        "/camera/depth",
        "/camera/grey",
        "/plots/cmd/v_tip",
        "/plots/grip/command",
        "/plots/grip/opening",
        "/plots/status/source",
        "/plots/status/limited",
        "/plots/status/estop",
        "/plots/reward/r_target",
        "/plots/reward/r_guide",
        "/plots/reward/r_energy",
    }
    missing = expected - rec.entities
    assert not missing, f"entities missing from the recording: {sorted(missing)}"
    assert {"/scene/zones/cab", "/scene/crane/forwarder/shape"} <= rec.static
    assert "Transform3D:translation" in rec.components["/scene/crane/grapple_head"]
    assert "Boxes3D:half_sizes" in rec.components["/scene/logs"]


def test_one_scene_frame_per_control_tick(recorded):
    _, rec, _ = recorded
    frames = list(range(STEPS + 1))  # the reset's frame, then one per step
    for entity in [f"/scene/crane/{link}" for link in LINKS] + ["/scene/logs", "/scene/paths/tip"]:
        assert rec.ticks[entity] == frames, entity
    for name in ("r_target", "r_guide", "r_energy"):
        assert rec.ticks[f"/plots/reward/{name}"] == frames[1:]
    assert rec.ticks["/plots/cmd/v_tip"] == frames[1:]
    assert rec.ticks["/scene/ground/terrain"] == [0]  # once per episode


def test_camera_images_are_64_by_64(recorded):
    _, rec, _ = recorded
    for entity in ("/camera/depth", "/camera/grey"):
        assert rec.ticks[entity] == list(range(STEPS + 1))
        assert rec.image_sizes[entity] == [(64, 64)] * (STEPS + 1)


def test_rerun_cli_verifies_the_recording(recorded):
    from craneassist.view.sink import rerun_cli

    path, _, _ = recorded
    res = subprocess.run(
        [*rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr


def test_recording_does_not_change_the_episode(recorded, env):
    _, _, with_view = recorded
    without = _episode(env, STEPS)
    assert np.array_equal(with_view.q, without.q)
    assert np.array_equal(with_view.log_poses, without.log_poses)
    assert np.array_equal(with_view.grapple_pos, without.grapple_pos)


def test_a_wrapped_env_records_run_episode_and_gives_the_same_record(rerun, env, tmp_path):
    from craneassist.policies import load
    from craneassist.rollout import EpisodeSpec, run_episode
    from craneassist.view.readback import read_recording
    from craneassist.view.recorder import EpisodeRecorder

    spec = EpisodeSpec(episode=0, pile_seed=0, n_logs=None, difficulty=1.0, pile=0)
    plain = run_episode(env, load("scripted"), spec)
    path = tmp_path / "rollout.rrd"
    with EpisodeRecorder(path) as view:
        viewed = run_episode(view.wrap(env), load("scripted"), spec)
    assert viewed == plain
    rec = read_recording(path)
    assert rec.ticks["/scene/crane/grapple_head"] == list(range(plain["steps"] + 1))
    assert rec.ticks["/plots/status/source"] == list(range(1, plain["steps"] + 1))


def test_link_poses_match_the_pybullet_world(env):
    from craneassist.view.geometry import CraneKinematics, world_joint_positions

    st = _episode(env, 0)  # at reset the grapple hangs plumb, as the wire view draws it
    kin = CraneKinematics()
    from_world = kin.joint_link_poses(world_joint_positions(env.world))
    assert np.allclose(from_world["crane_tip"][0], st.tip, atol=1e-6)
    opening = st.jaw_opening / env.world.limits["jaw_opening"]
    from_wire = kin.link_poses(st.q, st.grapple_yaw, opening)
    for link, (pos, quat) in from_world.items():
        assert np.allclose(from_wire[link][0], pos, atol=1e-6), link
        assert abs(abs(float(np.dot(from_wire[link][1], quat))) - 1.0) < 1e-9, link


def test_bridge_view_draws_one_frame_per_state_from_the_wire(rerun, tmp_path):
    zenoh = pytest.importorskip("zenoh")
    from bridge_helpers import free_port, session_conf

    from craneassist.bridge import schema
    from craneassist.bridge.config import TransportConfig
    from craneassist.kinematics.types import TipCommand
    from craneassist.view.bridge import BridgeView
    from craneassist.view.readback import read_recording

    port = free_port()
    tc = TransportConfig(listen=(f"tcp/127.0.0.1:{port}",))
    path = tmp_path / "bridge.rrd"
    view = BridgeView(tc, path, zones=ZONES)
    stop = threading.Event()
    runner = threading.Thread(target=view.run, args=(stop,), daemon=True)
    runner.start()
    q = np.array([0.0, 0.3, -0.6, 1.0])
    with zenoh.open(session_conf(port)) as session:
        pubs = {k: session.declare_publisher(tc.key(k)) for k in ("state", "camera", "cmd/out")}
        image = np.random.default_rng(0).random((2, 64, 64), dtype=np.float32)

        def send(k: int) -> None:
            out = TipCommand(v_tip=(0.1, 0.0, 0.0), grip=0.5)
            pubs["cmd/out"].put(
                schema.encode_command(out, time.time(), source="operator", limited=k % 2 == 1)
            )
            pubs["camera"].put(schema.encode_camera(image))
            st = schema.StateMsg(
                stamp=time.time(),
                q=q + 0.01 * k,
                qdot=np.zeros(4),
                tip=np.array([5.0, 0, 2]),
                grapple_yaw=0.2,
                grip_opening=0.5,
                info={"target": [4.0, 1.0, 0.2, 0.3], "episode": 0},
            )
            pubs["state"].put(st.to_json())

        deadline = time.monotonic() + 20.0
        while view.frames == 0 and time.monotonic() < deadline:  # until the link is up
            send(0)
            time.sleep(0.05)
        assert view.frames > 0, "the view never received a state"
        first = view.frames
        sent = 40
        for k in range(sent):
            send(k)
            time.sleep(0.05)  # 20 Hz
        time.sleep(0.3)
    stop.set()
    runner.join(10)
    view.close()
    drawn = view.frames - first
    assert 0.75 * sent <= drawn <= sent + 1, f"{drawn} frames for {sent} states"
    rec = read_recording(path)
    assert rec.ticks["/scene/crane/grapple_head"] == list(range(view.frames))
    assert set(rec.image_sizes["/camera/depth"]) == {(64, 64)}
    assert rec.ticks["/plots/status/source"] == list(range(view.frames))
    assert {"/scene/zones/tree", "/scene/target", "/plots/status/limited"} <= rec.entities


def test_web_target_serves_the_viewer_on_loopback_only_and_stops_at_close(rerun, env):
    import urllib.request

    psutil = pytest.importorskip("psutil")  # comes with rerun-sdk
    from craneassist.view.recorder import EpisodeRecorder

    view = EpisodeRecorder("web", web_port=0, grpc_port=0)
    try:
        proc = psutil.Process(view.viewer.proc.pid)
        listening = {c.laddr for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        assert {a.port for a in listening} >= {view.viewer.web_port, view.viewer.grpc_port}
        assert {a.ip for a in listening} == {"127.0.0.1"}
        assert view.url.startswith(f"http://127.0.0.1:{view.viewer.web_port}/?url=rerun%2Bhttp")
        with urllib.request.urlopen(view.url, timeout=10) as page:
            assert page.status == 200
        _episode(env, 3, view)
        assert view.tick == 4
    finally:
        view.close()
    assert view.viewer.proc.poll() is not None
