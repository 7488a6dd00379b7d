"""The in-process teleop + agent demo: take-over, fence holds at the cab, agent resumes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "teleop_agent_demo.py"


def test_demo_takeover_fence_and_resume(tmp_path):
    pytest.importorskip("craneassist.kinematics.resolver")
    spec = importlib.util.spec_from_file_location("teleop_agent_demo", EXAMPLE)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    res = demo.run(32.0)
    rows, fence = res["rows"], res["fence"]
    src = [r[4] for r in rows]
    first_op = src.index("operator")
    assert rows[first_op][7] == "descend"  # the operator took over mid-grasp
    assert "agent" in src[first_op:]  # and the agent resumed after the release
    assert any(r[5] for r in rows if r[4] == "operator")  # the fence cut in while pushed
    assert min(r[6] for r in rows) > 0.0  # and held: the tip never entered the cab
    assert min(r[6] for r in rows) < 0.2  # it was really pushed against it
    assert rows[-1][7] == "lift"  # the agent finished its grasp
    demo.plot(rows, fence, tmp_path / "demo.png")
    assert (tmp_path / "demo.png").stat().st_size > 10_000
