"""Piles: logs as specified, settling and stillness, target unoccluded, determinism, spawn."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.sim.bullet import import_pybullet
from craneassist.sim.config import LogConfig, PileConfig, SimConfig
from craneassist.sim.library import load_library
from craneassist.sim.pile_geometry import (
    log_yaws,
    occlusion_matrix,
    pile_to_world,
    select_target,
    world_to_pile,
)
from craneassist.sim.piles import (
    Pile,
    configure_physics,
    generate_pile,
    spawn_pile,
    stillness,
)

LC = LogConfig()
PC = PileConfig()

p = import_pybullet()


@pytest.fixture(scope="module")
def fresh_piles():
    """One freshly generated pile of each size 2-5 (no capture: it is tested elsewhere)."""
    return {n: generate_pile(100 + n, n, capture=False) for n in range(2, 6)}


@pytest.fixture(scope="module")
def eval_by_size():
    lib = load_library("eval")
    return {n: next(pl for pl in lib if pl.n_logs == n) for n in range(2, 6)}


def _client():
    c = p.connect(p.DIRECT)
    configure_physics(p, c)
    return c


def _pose(q):
    return np.array(
        [np.concatenate(p.getBasePositionAndOrientation(b, physicsClientId=q[0])) for b in q[1]]
    )


def _quat_eq(a, b, tol):
    # q and -q are the same rotation
    return np.all(np.minimum(np.abs(a - b).max(1), np.abs(a + b).max(1)) < tol)


def test_fresh_piles_settled_within_the_limit(fresh_piles):
    for n, pl in fresh_piles.items():
        assert pl.n_logs == n and pl.log_poses.shape == (n, 7)
        assert 0 < pl.settle_time <= PC.settle_time
        # each log rests on something: not far above the terrain under it
        r = LC.thickness / np.sqrt(2)
        ground = pl.terrain.height_at(pl.log_poses[:, 0], pl.log_poses[:, 1])
        assert np.all(pl.log_poses[:, 2] > ground - 0.05)
        assert np.all(pl.log_poses[:, 2] < ground + 2 * r * n + 0.3)
        greys = pl.greys
        assert np.all((0 <= greys) & (greys <= 1))


def test_log_mass_and_dimensions(fresh_piles):
    pl = fresh_piles[3]
    c = _client()
    try:
        sp = spawn_pile(p, c, pl)
        for b in sp.log_ids:
            assert p.getDynamicsInfo(b, -1, physicsClientId=c)[0] == pytest.approx(LC.mass)
        # one log alone, axis along x: its collision box is 3.5 m x 0.2 m x 0.2 m
        from craneassist.sim.logs import create_log

        b = create_log(p, c, (0, 0, 20), (0, 0, 0, 1), 0.5, LC)
        lo, hi = (np.array(v) for v in p.getAABB(b, physicsClientId=c))
        ext = hi - lo
        margin = 0.02  # Bullet pads AABBs by its collision margin
        assert ext[0] == pytest.approx(3.5, abs=margin + 0.02)
        assert ext[1] == pytest.approx(0.2, abs=margin + 0.02)
        assert ext[2] == pytest.approx(0.2, abs=margin + 0.02)
    finally:
        p.disconnect(c)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_piles_stay_still_for_10_s_after_spawn(eval_by_size, n):
    """Nothing touching it, a pile spawned into a fresh client keeps its mean log speed,
    averaged over 10 s, below 5e-3 m/s, at the origin (where generation verified it: no
    log drifts 5 cm) and at a moved, turned pose (PyBullet's contact jitter depends on
    the pose; over all 80 shipped piles 78 stay within 5 cm there, so 10 cm here)."""
    pl = eval_by_size[n]
    for origin, yaw, drift_max in (((0.0, 0.0, 0.0), 0.0, 0.05), ((-2.0, 5.0, 0.7), 2.0, 0.10)):
        c = _client()
        try:
            sp = spawn_pile(p, c, pl, origin=origin, yaw=yaw)
            windows, drift = stillness(p, c, sp.log_ids, 10.0, 60.0)
            assert windows.mean() < PC.settle_speed
            assert drift < drift_max
            assert np.median(windows) < PC.settle_speed
        finally:
            p.disconnect(c)


def test_settled_pile_stays_still_in_its_own_client():
    """In the generating client itself (no respawn), the settled pile stays still 10 s."""
    import craneassist.sim.piles as piles

    seen = {}
    real = piles.settle

    def settle_then_watch(p_, client, ids, cfg, hz):
        t = real(p_, client, ids, cfg, hz)
        if t is not None:
            seen["windows"], seen["drift"] = stillness(p_, client, ids, 10.0, hz)
        return t

    piles.settle = settle_then_watch
    try:
        piles.generate_pile(31, 4, SimConfig(pile=PileConfig(verify_time=0.0)), capture=False)
    finally:
        piles.settle = real
    assert seen["windows"].mean() < PC.settle_speed and seen["drift"] < 0.05


def test_target_is_unoccluded_and_nearest(fresh_piles, eval_by_size):
    for pl in [*fresh_piles.values(), *eval_by_size.values()]:
        occ = occlusion_matrix(pl.log_poses)
        assert not occ[:, pl.target_index].any()
        com = pl.log_poses[:, :3].mean(0)
        d = np.linalg.norm(pl.log_poses[:, :3] - com, axis=1)
        free = ~occ.any(axis=0)
        assert d[pl.target_index] == pytest.approx(d[free].min())
        assert np.allclose(pl.target[:3], pl.log_poses[pl.target_index, :3])
        assert pl.target[3] == pytest.approx(
            log_yaws(pl.log_poses[pl.target_index : pl.target_index + 1])[0]
        )


def _pose_yaw(x, y, z, yaw):
    return [x, y, z, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]


def test_occlusion_definition_on_built_cases():
    # a log crossing above another occludes it; the lower one does not occlude the upper
    crossing = np.array([_pose_yaw(0, 0, 0.1, 0.0), _pose_yaw(0, 0, 0.3, np.pi / 2)])
    occ = occlusion_matrix(crossing)
    assert occ[1, 0] and not occ[0, 1]
    # side by side, touching, same height: no occlusion either way
    side = np.array([_pose_yaw(0, 0, 0.1, 0.0), _pose_yaw(0, 0.2, 0.1, 0.0)])
    assert not occlusion_matrix(side).any()
    # far apart: nothing
    apart = np.array([_pose_yaw(0, 0, 0.1, 0.0), _pose_yaw(0, 3, 0.5, 0.0)])
    assert not occlusion_matrix(apart).any()
    # the target of the crossing pair is the upper log (the lower one is covered)
    assert select_target(crossing) == 1
    # end of a log lying on the middle of another, at an angle: still occluded
    end_on = np.array([_pose_yaw(0, 0, 0.1, 0.0), _pose_yaw(1.6, 1.4, 0.25, 1.2)])
    assert occlusion_matrix(end_on)[1, 0]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6))
def test_selected_target_is_never_occluded(seed, n):
    rng = np.random.default_rng(seed)
    poses = np.array(
        [
            _pose_yaw(*rng.normal(0, 0.5, 2), rng.uniform(0.1, 1.0), rng.normal(0, 0.6))
            for _ in range(n)
        ]
    )
    k = select_target(poses)
    occ = occlusion_matrix(poses)
    if k < 0:
        assert occ.any(axis=0).all()
    else:
        assert not occ[:, k].any()


def test_same_seed_same_pile():
    a = generate_pile(7, 3, capture=False)
    b = generate_pile(7, 3, capture=False)
    assert np.array_equal(a.log_poses, b.log_poses)
    assert np.array_equal(a.terrain.heights, b.terrain.heights)
    assert np.array_equal(a.greys, b.greys) and a.target_index == b.target_index
    c = generate_pile(8, 3, capture=False)
    assert not np.allclose(a.log_poses, c.log_poses)


def test_spawn_reproduces_poses_exactly(fresh_piles):
    pl = fresh_piles[5]
    for origin, yaw in (((0.0, 0.0, 0.0), 0.0), ((4.0, -3.0, -0.5), -2.3)):
        c = _client()
        try:
            sp = spawn_pile(p, c, pl, origin=origin, yaw=yaw)
            world = _pose((c, sp.log_ids))
            back = world_to_pile(world, origin, yaw)
            assert np.abs(back[:, :3] - pl.log_poses[:, :3]).max() < 1e-9
            assert _quat_eq(back[:, 3:], pl.log_poses[:, 3:], 1e-9)
            expect = pile_to_world(pl.log_poses, origin, yaw)
            assert np.abs(world[:, :3] - expect[:, :3]).max() < 1e-9
            # the target pose moved with the pile
            t = pl.target
            cy, sy = np.cos(yaw), np.sin(yaw)
            assert sp.target[:3] == pytest.approx(
                [
                    origin[0] + cy * t[0] - sy * t[1],
                    origin[1] + sy * t[0] + cy * t[1],
                    origin[2] + t[2],
                ]
            )
            assert sp.target_id == sp.log_ids[pl.target_index]
            # the terrain turned with the logs: ground under the first log matches
            x, y = expect[0, 0], expect[0, 1]
            for b in sp.log_ids:
                p.removeBody(b, physicsClientId=c)
            hit = p.rayTest([x, y, 10], [x, y, -10], physicsClientId=c)[0]
            lx, ly = pl.log_poses[0, :2]
            assert hit[3][2] - origin[2] == pytest.approx(
                float(pl.terrain.height_at(lx, ly)), abs=1e-6
            )
        finally:
            p.disconnect(c)


def test_spawn_is_fast(fresh_piles):
    import time

    c = _client()
    try:
        times = []
        for _ in range(10):
            t0 = time.perf_counter()
            sp = spawn_pile(p, c, fresh_piles[5])
            times.append(time.perf_counter() - t0)
            for b in sp.body_ids:
                p.removeBody(b, physicsClientId=c)
        assert np.median(times) < 0.05  # no settling: a few ms
    finally:
        p.disconnect(c)


def test_bad_input(fresh_piles):
    pl = fresh_piles[2]
    c = _client()
    try:
        with pytest.raises(InvalidInput, match="origin"):
            spawn_pile(p, c, pl, origin=(0.0, float("nan"), 0.0))
        with pytest.raises(InvalidInput, match="origin"):
            spawn_pile(p, c, pl, origin=(0.0, 0.0))
    finally:
        p.disconnect(c)
    with pytest.raises(InvalidInput, match="log_poses"):
        Pile(0, 2, pl.terrain, np.zeros((3, 7)), pl.greys, pl.target, 0)
    with pytest.raises(InvalidInput, match="target_index"):
        Pile(0, 2, pl.terrain, pl.log_poses, pl.greys, pl.target, 5)
    with pytest.raises(InvalidInput, match="seed"):
        generate_pile(-1, 2)
    with pytest.raises(InvalidInput, match="n_logs"):
        generate_pile(1, 0)
    assert isinstance(SimConfig().pile, PileConfig)


def test_render_pile_shows_the_pile_with_its_target_tinted(eval_by_size, tmp_path):
    from craneassist.sim.pile_render import render_pile, render_pile_png

    pl = eval_by_size[3]
    rgb = render_pile(pl, 96, 72)
    assert rgb.shape == (72, 96, 3) and rgb.dtype == np.uint8
    red = (rgb[:, :, 0] > rgb[:, :, 1] + 60) & (rgb[:, :, 0] > rgb[:, :, 2] + 60)
    assert red.any()  # the target log, tinted red
    out = render_pile_png(pl, tmp_path / "pile.png", width=160)
    assert out.is_file() and out.stat().st_size > 1000
