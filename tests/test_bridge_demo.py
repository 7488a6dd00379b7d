"""The in-process teleop + agent demo on the PyBullet world: take-over mid-grasp, the fence
around the cab (read from the URDF) holds, the agent resumes and finishes its grasp, with the
scripted expert and with the shipped PPO agent (the example's default)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from craneassist.bridge import GeoFence

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "teleop_agent_demo.py"


def test_zone_file_cab_is_the_urdf_cab():
    from craneassist.kinematics.crane_model import CraneModel

    cab = next(
        k for k in GeoFence.from_file(ROOT / "examples" / "zones.toml").keepouts if k.name == "cab"
    )
    text = Path(CraneModel.default().urdf_path).read_text()
    # the forwarder's second collision box: <origin xyz="2.6 0 2"> <box size="1.6 2.2 1.4">
    assert '<origin xyz="2.6 0 2" rpy="0 0 0"/><geometry><box size="1.6 2.2 1.4"/>' in text
    np.testing.assert_allclose(cab.min, [1.8, -1.1, 1.3])
    np.testing.assert_allclose(cab.max, [3.4, 1.1, 2.7])


def _load_demo():
    spec = importlib.util.spec_from_file_location("teleop_agent_demo", EXAMPLE)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    return demo


def test_demo_takeover_fence_and_resume(tmp_path):
    pytest.importorskip("pybullet")
    demo = _load_demo()
    res = demo.run(34.0, policy="scripted")
    rows, fence = res["rows"], res["fence"]
    src = [r[4] for r in rows]
    first_op = src.index("operator")
    assert (
        rows[first_op][7] in ("descend", "close") and rows[first_op][9] == 0
    )  # mid-grasp, nothing held
    assert "agent" in src[first_op:]  # the agent resumed after the release
    pushing = [r for r in rows if r[8] == "push against the cab"]
    assert any(r[5] for r in pushing)  # the fence cut in while pushed
    assert min(r[6] for r in rows) > 0.0  # and held: the tip never entered the cab
    assert min(r[6] for r in pushing) < 0.3  # it was really pushed against it
    assert res["success"] and rows[-1][9] >= 1  # the agent finished its grasp
    demo.plot(rows, fence, tmp_path / "demo.png")
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_demo_defaults_to_the_shipped_agent_and_writes_under_runs(tmp_path):
    """``python examples/teleop_agent_demo.py`` with no options: the PPO agent drives, the
    operator takes over before it holds a log, the fence holds, the agent finishes its grasp,
    and the figure goes to runs/teleop_demo.png of the working directory."""
    pytest.importorskip("pybullet")
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "runs" / "teleop_demo.png").stat().st_size > 10_000
    assert list(tmp_path.iterdir()) == [tmp_path / "runs"]  # nothing else written
    out = proc.stdout
    rows = [ln for ln in out.splitlines() if ln.strip().startswith("t=")]
    first_op = next(i for i, ln in enumerate(rows) if " operator " in ln.split("agent:")[0])
    assert rows[first_op].rstrip().endswith("held 0")  # took over mid-grasp, nothing held yet
    assert any(" agent " in ln.split("agent:")[0] for ln in rows[first_op:])  # the agent resumed
    assert "ticks inside a keep-out volume: 0" in out
    assert "grasp succeeded" in out


def test_demo_with_tls_sends_every_command_over_authenticated_zenoh(tmp_path):
    """``--tls DIR``: the mixer is a Zenoh node under mutual TLS, and the demo's crane, agent
    and operator talk to it with their own certificates; the agent drives and the fence holds."""
    pytest.importorskip("pybullet")
    pytest.importorskip("zenoh")
    pytest.importorskip("cryptography")
    from craneassist.bridge.tls import make_keys

    make_keys(tmp_path / "keys")
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--tls", str(tmp_path / "keys"), "--seconds", "3"]
        + ["--policy", "scripted", "--out", str(tmp_path / "demo.png")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert f"commands over Zenoh with mutual TLS (certificates in {tmp_path / 'keys'})" in out
    rows = [ln for ln in out.splitlines() if ln.strip().startswith("t=")]
    assert rows and " agent " in rows[-1]  # the mixer node passed the agent's commands on
    assert "ticks inside a keep-out volume: 0" in out
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_demo_with_tls_refuses_a_directory_without_certificates(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--tls", str(tmp_path), "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "sim" in proc.stderr
