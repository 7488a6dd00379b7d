"""The crane's parts as the fence sees them: balls that cover the boom links' collision
boxes, exact Jacobians, and a grapple that never leaves its pendulum's range or its swing
ball in the simulated world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from craneassist.bridge.bodies import GRAPPLE_POINT, CraneBodies, pendulum_range, swing_ball


@pytest.fixture(scope="module")
def bodies() -> CraneBodies:
    from craneassist.kinematics.crane_model import CraneModel

    return CraneBodies(CraneModel.default())


def test_grapple_point_is_the_simulators():
    from craneassist.sim.state import GRAPPLE_POINT as SIM

    assert tuple(GRAPPLE_POINT) == tuple(SIM)


def test_pendulum_range_of_the_bundled_crane(bodies):
    lo, hi = bodies.grapple_reach
    assert hi == pytest.approx(0.05 + 0.35 + 0.30) and lo == pytest.approx(0.65 - 0.05)
    assert bodies.grapple_length == hi
    urdf, roles = bodies.crane.urdf_path, bodies.crane.roles
    assert pendulum_range(urdf, roles.tip_frame, tuple(roles.swing)) == (lo, hi)


def test_ball_jacobians_match_finite_differences(bodies):
    rng = np.random.default_rng(0)
    c = bodies.crane
    for _ in range(20):
        q = rng.uniform(c.lower, c.upper)
        P, J = bodies.points(q)
        np.testing.assert_allclose(P[0], c.tip_position(q), atol=1e-12)  # the grapple's ball
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = 1e-7
            num = (bodies.points(q + dq)[0] - P) / 1e-7
            np.testing.assert_allclose(num, J[:, :, j], atol=1e-5)


def test_capsules_hold_their_collision_boxes_and_balls_cover_the_capsules(bodies):
    """Each capsule runs along its link's box with the box's cross-section inside its
    radius; every point of a capsule lies in one of its link's balls."""
    import xml.etree.ElementTree as ET

    root = ET.parse(str(bodies.crane.urdf_path)).getroot()
    for cap in bodies.capsules:
        box = next(ln for ln in root.iter("link") if ln.get("name") == cap.link).find(
            "collision/geometry/box"
        )
        size = sorted(float(v) for v in box.get("size").split())
        assert cap.length == pytest.approx(size[2])
        assert cap.radius == pytest.approx(math.hypot(size[0], size[1]) / 2)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(bodies.crane.lower, bodies.crane.upper)
        P, _ = bodies.points(q)
        for name, (a, b, r) in bodies.segments(q).items():
            mine = [i for i, n in enumerate(bodies.body) if n == name]
            # random points of the capsule: on the axis, then up to r off it
            t = rng.uniform(0, 1, 3000)[:, None]
            off = rng.normal(size=(3000, 3))
            off *= (r * rng.uniform(0, 1, (3000, 1)) ** (1 / 3)) / np.linalg.norm(off, axis=1)[
                :, None
            ]
            pts = a + t * (b - a) + off
            dist = np.linalg.norm(pts[:, None, :] - P[mine][None], axis=2)
            assert np.all(np.any(dist <= bodies.radius[mine][None, :] + 1e-9, axis=1)), name


def test_the_grapple_stays_in_its_pendulum_range_and_its_swing_ball():
    """In the simulated world, driven hard: the grapple point is always between the pendulum's
    least and largest length from the tip, and where the tip's acceleration is capped the swing
    ball computed at a state holds the grapple one horizon later."""
    from craneassist.bridge.crane_fence import CraneFence
    from craneassist.kinematics.types import TipCommand
    from craneassist.sim.world import World

    fence = CraneFence.from_file(
        __import__("pathlib").Path(__file__).resolve().parents[1] / "examples" / "zones.toml"
    )
    lo, hi = fence.bodies.grapple_reach
    rng = np.random.default_rng(5)
    cap = fence.config.acceleration * fence.config.tick
    misses = checked = 0
    with World() as w:
        st = w.reset()
        v = np.zeros(3)
        for k in range(600):
            if k % 150 == 0:
                st = w.reset()
                v = np.zeros(3)
            ell = float(np.linalg.norm(st.grapple_pos - st.tip))
            assert lo - 1e-3 <= ell <= hi + 1e-3, ell
            if k % 150 < 100:  # whipped: full speed, reversed often
                if k % 7 == 0:
                    v = rng.uniform(-4.0, 4.0, 3)
                w.apply(TipCommand(v_tip=v))
                st = w.step()
                continue
            # capped: the command changes by at most `cap` per axis and tick
            P, J = fence.bodies.points(st.q)
            a = fence.decelerations(st.q)
            centre, radius = fence.grapple_ball(
                J[0], P[0], st.qdot, a, st.grapple_pos, st.grapple_vel
            )
            target = rng.uniform(-1.5, 1.5, 3)
            v = v + np.clip(target - v, -cap, cap)
            w.apply(TipCommand(v_tip=v))
            st = w.step()
            checked += 1
            misses += (
                float(np.linalg.norm(st.grapple_pos - (centre + (st.tip - P[0])))) > radius + 1e-3
            )
    assert checked >= 150 and misses == 0


def test_swing_ball_without_a_measured_grapple_is_the_pendulums_reach():
    c, r = swing_ball([1.0, 2.0, 3.0], None, None, 0.0, 0.6, 0.7)
    assert c.tolist() == [1.0, 2.0, 3.0] and r == 0.7
    c, r = swing_ball([0, 0, 3], [0, 0, 2.3], [0, 0, 0], 0.0, 0.6, 0.7)  # hanging still
    assert r < 0.06 and c[2] == pytest.approx(2.35, abs=0.01)
    _, r_fast = swing_ball([0, 0, 3], [0, 0, 2.3], [0, 0, 0], 2.0, 0.6, 0.7)
    _, r_faster = swing_ball([0, 0, 3], [0, 0, 2.3], [0, 0, 0], 5.0, 0.6, 0.7)
    assert r < r_fast < r_faster == 0.7  # past 90 degrees: the whole ball of radius L
    assert math.isfinite(r_fast)
