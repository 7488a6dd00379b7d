"""GeoFence: zone files, barrier geometry, identity far away, zero violations in closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.bridge.config import FenceConfig
from craneassist.bridge.geofence import Box, Cylinder, GeoFence
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

ZONES = Path(__file__).resolve().parents[1] / "examples" / "zones.toml"
DT = 0.05


def terrain(x: float, y: float) -> float:
    return 0.3 * math.sin(0.7 * x) * math.cos(0.5 * y)


@pytest.fixture(scope="module")
def fence() -> GeoFence:
    return GeoFence.from_file(ZONES, terrain=terrain)


def test_zone_file_loads(fence):
    assert [k.name for k in fence.keepouts] == ["cab", "tree", "person"]
    assert isinstance(fence.keepouts[1], Cylinder) and fence.keepouts[1].radius == 0.6
    assert fence.max_reach == 8.0 and fence.ground_clearance == 0.3
    assert fence.config.gamma == 2.0


@pytest.mark.parametrize(
    "text, match",
    [
        ("[reach\nmax = 8", "malformed TOML"),
        ("[reach]\nmax = 'far'", "reach.*finite number"),
        ("[[keepout]]\nname='a'\nkind='sphere'", "kind must be 'box', 'urdf_box' or 'cylinder'"),
        ("[[keepout]]\nname='a'\nkind='box'\nmin=[0,0,0]", "lacks field 'max'"),
        ("[[keepout]]\nname='a'\nkind='box'\nmin=[0,0,0]\nmax=[1,-1,1]", "must exceed min"),
        ("[[keepout]]\nname='t'\nkind='cylinder'\ncenter=[0,0]\nradius=-1", "radius must be > 0"),
        (
            "[[keepout]]\nname='t'\nkind='cylinder'\ncenter=[0,0,0]\nradius=1",
            "center must have shape",
        ),
        ("[[keepout]]\nname='c'\nkind='urdf_box'\nlink='pillar'", "moves with a joint"),
        ("[[keepout]]\nname='c'\nkind='urdf_box'\nlink='cabin'", "no link 'cabin'"),
        ("[[keepout]]\nname='c'\nkind='urdf_box'\nbox=3", "2 axis-aligned collision boxes"),
        ("[walls]\nx=1", "unknown sections"),
        ("[fence]\ngamma = 50.0", "gamma"),
    ],
)
def test_malformed_zone_file_is_a_clear_error(tmp_path, text, match):
    p = tmp_path / "zones.toml"
    p.write_text(text)
    with pytest.raises(InvalidInput, match=match):
        GeoFence.from_file(p)


def test_missing_file_and_yaml_without_pyyaml(tmp_path):
    with pytest.raises(InvalidInput, match="not found"):
        GeoFence.from_file(tmp_path / "nope.toml")


def test_signed_distances():
    b = Box("b", [0, 0, 0], [1, 2, 3])
    d, g = b.signed_distance(np.array([2.0, 1.0, 1.0]))
    assert d == pytest.approx(1.0) and np.allclose(g, [1, 0, 0])
    d, g = b.signed_distance(np.array([0.5, 1.0, 2.9]))
    assert d == pytest.approx(-0.1) and np.allclose(g, [0, 0, 1])
    d, _ = b.signed_distance(np.array([2.0, 3.0, 1.0]))
    assert d == pytest.approx(math.sqrt(2))
    c = Cylinder("c", [0, 0], 1.0, [0, 2])
    d, g = c.signed_distance(np.array([3.0, 0.0, 1.0]))
    assert d == pytest.approx(2.0) and np.allclose(g, [1, 0, 0])
    d, g = c.signed_distance(np.array([4.0, 0.0, 6.0]))
    assert d == pytest.approx(5.0) and np.allclose(g, [0.6, 0, 0.8])
    d, g = c.signed_distance(np.array([0.0, 0.2, 1.9]))
    assert d == pytest.approx(-0.1) and np.allclose(g, [0, 0, 1])


def test_barrier_gradients_match_finite_differences(fence):
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = rng.uniform([-7, -7, 0.5], [7, 7, 6])
        bars = fence.barriers(p)
        for i, (_, h, g) in enumerate(bars):
            e = 1e-6
            num = np.array([(fence.barriers(p + e * np.eye(3)[k])[i][1] - h) / e for k in range(3)])
            assert np.allclose(num, g, atol=1e-3), (bars[i][0], num, g)


def test_push_into_cab_slows_smoothly_and_holds(fence):
    p = np.array([6.4, 0.0, 1.5])  # in front of the cab's +x face (x = 3.4)
    speeds = []
    for _ in range(200):
        res = fence.filter(TipCommand(v_tip=(-1.0, 0.0, 0.0)), p)
        speeds.append(-res.cmd.v_tip[0])
        p = p + DT * res.cmd.v_tip
        assert not fence.violations(p)
    assert speeds[0] == 1.0  # far away: untouched
    assert p[0] > 3.4 + 0.15 - 1e-3  # held at the margin
    assert speeds[-1] < 1e-3
    assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:]))  # slows monotonically
    assert max(abs(b - a) for a, b in zip(speeds, speeds[1:])) <= 2.0 * DT + 1e-9  # no jumps


def test_tangential_motion_along_a_wall_is_kept(fence):
    p = np.array([3.4 + 0.15, 0.0, 1.5])  # exactly at the inflated cab wall
    res = fence.filter(TipCommand(v_tip=(-0.5, 0.4, 0.1)), p)
    np.testing.assert_allclose(res.cmd.v_tip, [0.0, 0.4, 0.1], atol=1e-7)
    assert res.limited and res.active == ("cab",)


def test_rotate_and_grip_pass_through(fence):
    res = fence.filter(TipCommand(v_tip=(-1, 0, 0), rotate=0.3, grip=-0.7), [3.7, 0, 1.5])
    assert res.limited and res.cmd.rotate == 0.3 and res.cmd.grip == -0.7


# -- laws ----------------------------------------------------------------------------------
coord = st.floats(-9.0, 9.0, allow_nan=False)
speed = st.floats(-1.5, 1.5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(coord, coord, st.floats(0.0, 8.0), speed, speed, speed)
def test_identity_where_no_constraint_is_near(fence, x, y, z, vx, vy, vz):
    v = np.array([vx, vy, vz])
    bars = fence.barriers([x, y, z])
    if min(h for _, h, _ in bars) * fence.config.gamma <= np.linalg.norm(v) + 1e-9:
        return  # near a boundary: not this law's business
    res = fence.filter(TipCommand(v_tip=v), [x, y, z])
    assert not res.limited
    assert np.array_equal(res.cmd.v_tip, v)


def _adversary(kind: int, p: np.ndarray, fence: GeoFence, rng: np.random.Generator) -> np.ndarray:
    """Commands that try hard to get into a keep-out volume."""
    target = min(fence.keepouts, key=lambda k: k.signed_distance(p)[0])
    d, g = target.signed_distance(p)
    if kind == 0:  # straight in, full speed
        return -1.5 * g
    if kind == 1:  # in, with a random sideways slide
        return -1.2 * g + rng.normal(0, 0.8, 3)
    if kind == 2:  # bang-bang chatter at the boundary
        return (-1.5 if rng.random() < 0.7 else 1.5) * g
    return rng.uniform(-1.5, 1.5, 3)  # random


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 3))
def test_point_tip_never_enters_a_keepout_in_closed_loop(fence, seed, kind):
    rng = np.random.default_rng(seed)
    while True:  # a random admissible start
        p = rng.uniform([-6, -6, 0.5], [6, 6, 5.0])
        if min(h for _, h, _ in fence.barriers(p)) > 0:
            break
    for _ in range(90):  # 120 examples x 90 = 10,800 commands
        res = fence.filter(TipCommand(v_tip=_adversary(kind, p, fence, rng)), p)
        p = p + DT * res.cmd.v_tip
        inside = [k.name for k in fence.keepouts if k.signed_distance(p)[0] < 0]
        assert not inside, f"tip entered {inside} at {p}"
        assert fence.ground_clearance is None or p[2] - terrain(p[0], p[1]) > 0.3 - 0.02
        assert np.hypot(p[0], p[1]) < 8.0 + 0.01


def test_infeasible_constraints_stop_the_tip():
    f = GeoFence(
        [Box("a", [-1, -1, 0], [0, 1, 3]), Box("b", [0.4, -1, 0], [1.4, 1, 3])],
        config=FenceConfig(margin=0.25),
    )
    p = np.array([0.2, 0.0, 1.0])  # inside both inflated boxes
    res = f.filter(TipCommand(v_tip=(1.0, 0.0, 0.0)), p)
    assert res.limited and (not res.feasible or res.cmd.v_tip[0] <= 0.0)


@pytest.fixture(scope="module")
def crane_and_resolver():
    resolver_mod = pytest.importorskip("craneassist.kinematics.resolver")
    from craneassist.kinematics.crane_model import CraneModel

    crane = CraneModel.default()
    return crane, resolver_mod.CartesianResolver(crane)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 3))
def test_crane_tip_never_enters_a_keepout_in_closed_loop(fence, crane_and_resolver, seed, kind):
    """The tip moves through the crane's kinematics: q += qdot * dt with qdot from the
    resolver, which gets the fence's barrier rows as extra constraints (A v_tip <= b)."""
    crane, resolver = crane_and_resolver
    rng = np.random.default_rng(seed)
    while True:
        q = rng.uniform(crane.lower, crane.upper)
        p = crane.tip_position(q)
        if min(h for _, h, _ in fence.barriers(p)) > 0:
            break
    for _ in range(100):  # 100 examples x 100 = 10,000 commands
        res = fence.filter(TipCommand(v_tip=_adversary(kind, p, fence, rng)), p)
        A, b = fence.constraints(p)
        qdot = resolver.solve(q, res.cmd.v_tip, A, b).qdot
        q = q + DT * qdot
        p = crane.tip_position(q)
        inside = [k.name for k in fence.keepouts if k.signed_distance(p)[0] < 0]
        assert not inside, f"tip entered {inside} at {p} (q = {q})"


@settings(max_examples=200, deadline=None)
@given(coord, coord, st.floats(-0.5, 8.0), speed, speed, speed)
def test_constraints_frozen_at_a_tip_filter_exactly_like_the_fence(fence, x, y, z, vx, vy, vz):
    """``fence.at(tip)`` (what the mixer computes once per state update) gives the same
    command, binding names and feasibility as ``fence.filter(cmd, tip)``, and its plain-Python
    row check agrees with ``A v <= b + tolerance``."""
    p = np.array([x, y, z])
    cmd = TipCommand(v_tip=[vx, vy, vz], rotate=0.3, grip=-0.2)
    at = fence.at(p)
    A, b = fence.constraints(p)
    np.testing.assert_array_equal(at.A, A)
    np.testing.assert_array_equal(at.b, b)
    assert at.admits(cmd.v_tip) == bool(np.all(A @ cmd.v_tip <= b + fence.config.tolerance))
    mine, ref = at.filter(cmd), fence.filter(cmd, p)
    assert (mine.limited, mine.active, mine.feasible) == (ref.limited, ref.active, ref.feasible)
    np.testing.assert_allclose(mine.cmd.v_tip, ref.cmd.v_tip, atol=1e-9)


def test_mixer_filters_at_the_newest_tip_and_a_new_fence_applies_at_once(fence):
    from craneassist.bridge import Arbiter, Mixer

    m = Mixer(Arbiter(), fence)
    push = TipCommand(v_tip=[-0.8, 0.0, 0.0])  # towards the cab (x 1.8-3.4 m, z 1.3-2.7 m)
    m.arbiter.submit("operator", push, 0.0, deadman=True)
    assert m.output(0.0).active == ("no-state",)  # no tip yet: zero, never unchecked
    far, near = (6.0, -3.0, 2.5), (3.6, 0.0, 2.0)
    for i, tip in enumerate([far, near, far, near]):
        m.update_tip(tip)
        out = m.output(0.01 * (i + 1))
        ref = fence.filter(push, tip)
        assert out.limited == ref.limited
        np.testing.assert_allclose(out.cmd.v_tip, ref.cmd.v_tip, atol=1e-9)
    assert out.limited  # near the cab the push is cut
    m.fence = None  # no fence: the command passes untouched
    assert not m.output(0.06).limited
    m.fence = fence  # back: applies at the known tip at once, without a new state
    assert m.output(0.07).limited
    with pytest.raises(InvalidInput):
        m.update_tip([1.0, float("nan"), 0.0])
    assert m.output(0.08).limited  # a bad tip is refused and the last good one stays
