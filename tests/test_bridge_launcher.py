"""``craneassist bridge all`` with the view node, and ``craneassist demo --bridge`` under mutual
TLS: real processes over Zenoh on 127.0.0.1, a few seconds each."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("pybullet")


def cli(*args: str, cwd=None, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "craneassist.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
    )


def test_bridge_all_with_a_view_draws_the_crane_into_a_recording(tmp_path):
    pytest.importorskip("rerun")
    from craneassist.view.readback import read_recording

    rrd = tmp_path / "live.rrd"
    zones = str(Path(__file__).resolve().parents[1] / "examples" / "zones.toml")
    proc = cli("bridge", "all", "--duration", "3", "--view", str(rrd), "--zones", zones)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "view (" in proc.stdout  # the launcher says it started the view
    frames = int(re.search(r"craneassist view: (\d+) frames drawn", proc.stdout).group(1))
    assert frames >= 20  # 3 s of 20 Hz state, the start-up aside
    rec = read_recording(rrd)
    assert len(rec.ticks["/scene/crane/grapple_head"]) == frames
    assert {"/scene/zones/cab", "/scene/zones/person"} <= rec.entities  # the zones drawn


def test_bridge_all_refuses_a_bad_view_target_before_starting_anything():
    proc = cli("bridge", "all", "--view", "picture.png", timeout=60)
    assert proc.returncode == 2 and "--view" in proc.stderr and proc.stdout == ""


def test_demo_over_the_bridge_runs_with_mutual_tls(tmp_path):
    pytest.importorskip("cryptography")
    assert cli("bridge", "keys", "--out", str(tmp_path / "keys")).returncode == 0
    proc = cli(
        "demo", "--bridge", "--tls", str(tmp_path / "keys"), "--duration", "2",
        "--policy", "scripted", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "mixer hub on tls/127.0.0.1:7447" in proc.stdout
    assert "seconds in control: agent" in proc.stdout  # the agent drove through the mixer
    for role in ("mixer", "sim", "agent", "operator"):
        assert f"mutual TLS as '{role}'" in proc.stderr
    assert "UNAUTHENTICATED" not in proc.stderr
