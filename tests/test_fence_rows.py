"""The whole-crane fence's rows: barrier values and gradients, the reserve derived from the
timing and the drives, the zone file's crane settings, and the resolver that keeps the rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from craneassist.bridge.config import CraneFenceConfig
from craneassist.bridge.crane_fence import CraneFence, with_limit
from craneassist.bridge.geofence import GeoFence
from craneassist.bridge.heightmap import HeightMap
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

ROOT = Path(__file__).resolve().parents[1]
ZONES = ROOT / "examples" / "zones.toml"


@pytest.fixture(scope="module")
def fence() -> CraneFence:
    from craneassist.sim.library import load_library

    t = load_library("eval")[1].terrain
    return CraneFence.from_file(ZONES).with_terrain(HeightMap(t.heights, t.size, (5, 2, 0.2), 0.5))


def test_zone_file_settings_reach_the_fence():
    f = CraneFence.from_file(ZONES)
    assert f.zones.wire_terrain and f.config.transport == 0.005 and f.config.tracking == 0.05
    assert f.delay == 0.0 and f.for_mixer().delay == pytest.approx(0.05 + 0.005)
    assert f.horizon == pytest.approx(0.05) and f.for_mixer().horizon == pytest.approx(0.105)
    assert (ROOT / "craneassist/bridge/data/zones.toml").read_text() == ZONES.read_text()


@pytest.mark.parametrize(
    "text, match",
    [
        ("[crane]\nwheels = 4", "unknown \\[crane\\] settings"),
        ("[crane]\ntracking = -1", "tracking"),
        ("[crane]\ntransport = 'slow'", "finite number"),
        ("[ground]\nclearance = 0.3\nterrain = 'lidar'", "'flat' or 'wire'"),
    ],
)
def test_bad_crane_settings_are_clear_errors(tmp_path, text, match):
    p = tmp_path / "z.toml"
    p.write_text(text)
    with pytest.raises(InvalidInput, match=match):
        CraneFence.from_file(p)


def test_level_ground_height_from_the_zone_file(tmp_path):
    p = tmp_path / "z.toml"
    p.write_text("[ground]\nclearance = 0.2\nheight = 1.5\n")
    f = CraneFence.from_file(p)
    assert f.terrain.is_flat and f.terrain.rim == 1.5 and not f.zones.wire_terrain
    assert f.zones.terrain(3.0, 4.0) == 1.5  # the tip fence sees the same ground


def test_barrier_gradients_match_finite_differences(fence):
    rng = np.random.default_rng(0)
    c = fence.crane
    checked = 0
    for _ in range(10):
        q = rng.uniform(c.lower + 0.01, c.upper - 0.01)
        r = fence.rows(q)
        e = 1e-7
        num = np.column_stack([(fence.rows(q + e * np.eye(4)[j]).h - r.h) / e for j in range(4)])
        err = np.abs(num - r.G).max(axis=1)
        # a box's gradient jumps across its diagonals and the ground envelope's where its
        # winning cone changes: nearly every row is smooth where it is
        assert np.mean(err < 1e-4) > 0.97
        checked += len(r.h)
    assert checked > 1000


def test_reserve_is_the_drives_stopping_reserve(fence):
    """At rest each row's reserve is sum_j |G_j| (D_j(0) + tracking) plus the second-order term
    of its path, D_j the joint's travel when it speeds up towards the boundary for a horizon and
    then brakes; moving towards a zone adds its speed's travel and stopping distance; the
    mixer's fence, on older states, keeps more."""
    from craneassist.bridge.crane_fence import approach_reserve

    q = fence.crane.neutral()
    r = fence.rows(q)
    a = fence.decelerations(q)
    T = fence.horizon
    rest = approach_reserve(np.zeros(4), a, fence.max_speed, T)
    base = np.sum(np.abs(r.G) * (rest + fence.config.tracking), axis=1)
    assert np.all(r.reserve >= base - 1e-12) and np.all(r.reserve - base < 0.03)
    i = int(np.argmax(np.abs(r.G[:, 0])))  # the row the slew moves most
    qd = np.zeros(4)
    qd[0] = -np.sign(r.G[i, 0]) * 0.8  # slewing towards it at 0.8 rad/s
    moving = fence.rows(q, qd)
    u, aj = 0.8, a[0]
    travel = u * T + 0.5 * aj * T * T
    extra = abs(r.G[i, 0]) * (travel + (u + aj * T) ** 2 / (2 * aj) - rest[0])
    assert moving.reserve[i] - r.reserve[i] == pytest.approx(extra, rel=0.05)
    assert np.all(fence.for_mixer().rows(q).reserve > r.reserve)


def test_approach_reserve_is_the_farthest_a_drive_gets():
    """Against a brute-force integration: speeding up towards the boundary up to the speed
    limit for T, then braking to a stop."""
    from craneassist.bridge.crane_fence import approach_reserve

    rng = np.random.default_rng(9)
    for _ in range(300):
        u, a, vm, T = (
            rng.uniform(-1.5, 1.5),
            rng.uniform(0.5, 30),
            rng.uniform(0.5, 1.2),
            rng.uniform(0, 0.2),
        )
        t = np.linspace(0.0, T, 4001)
        v = np.minimum(u + a * t, max(vm, u))
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        worst = max(x.max(), 0.0) + max(v[-1], 0.0) ** 2 / (2 * a)
        got = float(approach_reserve(u, a, vm, T))
        assert worst - 1e-6 <= got <= worst + 1e-3 + 0.02 * worst


def test_slew_stopping_distance_matches_the_simulated_drive():
    """The deceleration the fence credits the slew drive with (effort over inertia, from the
    URDF by Pinocchio) gives the stopping distance the simulated crane shows, within its
    tracking band."""
    from craneassist.sim.world import World

    f = CraneFence.from_file(ZONES)
    with World() as w:
        st = w.reset()
        for _ in range(30):  # slew at full speed
            J = w.crane.tip_jacobian(st.q)
            w.apply(TipCommand(v_tip=J[:, 0]))
            st = w.step()
        q0, v0 = st.q.copy(), st.qdot[0]
        for _ in range(40):
            w.apply(TipCommand())
            st = w.step()
        travelled = st.q[0] - q0[0]
    a = f.decelerations(q0)[0]
    predicted = v0 * v0 / (2 * a)
    assert v0 > 0.9
    assert predicted <= travelled <= predicted + f.config.tracking + 0.01


def test_the_load_counts_up_to_the_rated_load(fence):
    q = fence.crane.neutral()
    empty, held, spike = (fence.decelerations(q, x) for x in (0.0, 1.0, 50.0))
    assert np.all(held < empty)
    rated = fence.config.rated_load / fence.config.hanging_mass
    np.testing.assert_allclose(spike, fence.decelerations(q, rated))


def test_far_from_every_zone_a_command_passes_unchanged(fence):
    q = np.array([-2.0, 0.9, -1.2, 0.3])  # high above the vehicle's far side
    at = fence.at_state(q)
    v = np.array([0.2, -0.1, 0.1])
    res = at.filter(TipCommand(v_tip=v, rotate=0.4))
    assert not res.limited and np.array_equal(res.cmd.v_tip, v) and res.cmd.rotate == 0.4


def test_rows_that_cannot_bind_are_left_out(fence):
    q = fence.crane.neutral()
    r = fence.rows(q)
    at = fence.at_state(q)
    gamma = fence.zones.config.gamma
    kept = set(at.names)
    for name, h, s, G in zip(r.names, r.h, r.reserve, r.G):
        can = gamma * max(h - s, 0.0) <= np.sum(np.abs(G) * fence.max_speed)
        assert (name in kept) == can


def test_the_resolver_keeps_the_joint_rows_exactly(fence):
    """Whatever it is asked, the resolver with the fence's limit answers joint velocities that
    approach no boundary faster than the rows allow."""
    from craneassist.kinematics.resolver import CartesianResolver

    plain = CartesianResolver(fence.crane)
    limit = fence.limit()
    guarded = with_limit(plain, limit)
    assert guarded.limits[-1] is limit and len(guarded.limits) == len(plain.limits) + 1
    rng = np.random.default_rng(2)
    worst = -np.inf
    for _ in range(300):
        q = rng.uniform(fence.crane.lower, fence.crane.upper)
        qd = rng.uniform(-1, 1, 4)
        at = fence.at_state(q, qd)
        limit.use(at)
        res = guarded.solve(q, rng.uniform(-4, 4, 3))
        if len(at.hq):
            worst = max(worst, float(np.max(at.G @ res.qdot - at.hq)))
    assert worst <= 1e-7


def test_near_a_keep_out_the_grapple_ball_shrinks_to_its_swing_and_the_tip_is_capped(fence):
    """With the measured grapple hanging still near the cab, its ball is the swing bound
    (much smaller than the pendulum's reach) and the command's speed change is capped."""
    from craneassist.benchmarks.bridge import BESIDE_CAB

    q = np.array(BESIDE_CAB)
    tip = fence.crane.tip_position(q)
    hang = tip - np.array([0.0, 0.0, 0.69])
    unknown = fence.rows(q)
    measured = fence.rows(q, np.zeros(4), 0.0, hang, np.zeros(3))
    i = unknown.names.index("grapple:cab")
    j = measured.names.index("grapple:cab")
    assert unknown.cap is None and measured.cap is not None
    assert measured.h[j] > unknown.h[i] + 0.3  # the ball shrank from 0.7 m to its swing
    at = fence.at_state(q, np.zeros(4), 0.0, hang, np.zeros(3))
    res = at.filter(TipCommand(v_tip=(3.0, -3.0, 2.0)))  # away from the cab, fast
    cap = fence.config.acceleration * fence.config.tick
    assert res.limited and np.all(np.abs(res.cmd.v_tip) <= cap + 1e-9)
    far = fence.rows(np.array([-2.0, 0.9, -1.2, 0.3]), np.zeros(4), 0.0, hang, np.zeros(3))
    assert far.cap is None  # far from every keep-out nothing is capped


def test_a_state_past_a_joint_limit_counts_as_at_the_limit(fence):
    q = fence.crane.upper + np.array([0.0, 0.0, 0.0, 0.06])
    np.testing.assert_allclose(fence.rows(q).h, fence.rows(fence.crane.upper).h)
    with pytest.raises(InvalidInput):
        fence.rows([0.0, float("nan"), 0.0, 0.0])


def test_config_refuses_nonsense():
    with pytest.raises(InvalidInput, match="spacing"):
        CraneFenceConfig(spacing=0.0)
    with pytest.raises(InvalidInput, match="transport"):
        CraneFenceConfig(transport=float("inf"))
    with pytest.raises(InvalidInput, match="zones must be a GeoFence"):
        CraneFence("zones.toml")  # type: ignore[arg-type]
    with pytest.raises(InvalidInput, match="delay"):
        CraneFence(GeoFence(), delay=-0.1)
