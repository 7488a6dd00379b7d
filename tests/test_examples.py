"""The examples run and do what they say."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "resolver_in_your_loop.py"


def test_resolver_in_your_loop_reaches_its_goal():
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--goal", "3.5", "-4.0", "0.5"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr + out.stdout
    tip = [float(x) for x in out.stdout.split("[", 1)[1].split("]", 1)[0].split(",")]
    np.testing.assert_allclose(tip, [3.5, -4.0, 0.5], atol=1e-2)


def test_resolver_in_your_loop_with_a_renamed_crane(tmp_path):
    sys.path.insert(0, str(EXAMPLE.parent))
    try:
        import resolver_in_your_loop as ex
    finally:
        sys.path.pop(0)
    from craneassist.kinematics import JointRoles, bundled_urdf

    text = bundled_urdf().read_text()
    for old, new in {"slew": "a", "main_boom": "b", "outer_boom": "c", "telescope": "d"}.items():
        text = text.replace(f'<joint name="{old}"', f'<joint name="{new}"')
    path = tmp_path / "other.urdf"
    path.write_text(text)
    goal = np.array([-2.0, 5.0, 2.5])
    q, tip, ticks = ex.drive_to(
        goal, path, JointRoles(slew="a", main_boom="b", outer_boom="c", telescope="d")
    )
    assert np.linalg.norm(tip - goal) < 1e-3
    assert ticks < 600


def test_unreachable_goal_is_reported():
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--goal", "20", "0", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 1
    assert "from the goal" in out.stdout


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(pytest.main([__file__]))
