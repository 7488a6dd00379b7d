"""Terrain patches: relief range and mean, rim at 0, determinism, PyBullet agreement, apron."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.sim.bullet import import_pybullet
from craneassist.sim.config import TerrainConfig
from craneassist.sim.terrain import (
    Terrain,
    create_apron_body,
    create_terrain_body,
    generate_heights,
    generate_terrain,
)

CFG = TerrainConfig()

p = import_pybullet()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_relief_within_range_and_rim_at_zero(seed):
    h = generate_heights(np.random.default_rng(seed), CFG)
    assert h.shape == (CFG.grid, CFG.grid)
    relief = h.max() - h.min()
    assert CFG.relief_min - 1e-9 <= relief <= CFG.relief_max + 1e-9
    rim = np.concatenate([h[0], h[-1], h[:, 0], h[:, -1]])
    assert np.allclose(rim, 0.0)


def test_mean_relief_near_paper_value():
    reliefs = [generate_terrain(np.random.default_rng(s)).relief for s in range(400)]
    assert abs(np.mean(reliefs) - CFG.relief_mean) < 0.02
    assert min(reliefs) < 0.28 and max(reliefs) > 0.6  # the range is used, not one value


def test_deterministic_and_seed_dependent():
    a = generate_heights(np.random.default_rng(5))
    b = generate_heights(np.random.default_rng(5))
    c = generate_heights(np.random.default_rng(6))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("yaw", [0.0, 0.9])
def test_pybullet_heightfield_matches_height_at(yaw):
    t = generate_terrain(np.random.default_rng(11))
    client = p.connect(p.DIRECT)
    try:
        origin = (1.5, -2.0, 0.4)
        create_terrain_body(p, client, t, origin=origin, yaw=yaw)
        local = np.random.default_rng(0).uniform(-2.45, 2.45, (300, 2))
        c, s = np.cos(yaw), np.sin(yaw)
        wx = origin[0] + c * local[:, 0] - s * local[:, 1]
        wy = origin[1] + s * local[:, 0] + c * local[:, 1]
        hits = p.rayTestBatch(
            [[x, y, 5] for x, y in zip(wx, wy, strict=False)],
            [[x, y, -5] for x, y in zip(wx, wy, strict=False)],
            physicsClientId=client,
        )
        assert all(h[0] >= 0 for h in hits)
        z = np.array([h[3][2] for h in hits]) - origin[2]
        assert np.abs(z - t.height_at(local[:, 0], local[:, 1])).max() < 1e-5
    finally:
        p.disconnect(client)


def test_apron_covers_the_reach_flush_with_the_rim():
    t = generate_terrain(np.random.default_rng(3))
    client = p.connect(p.DIRECT)
    try:
        origin = (0.0, 6.0, -0.5)  # a pile beside the vehicle, below the vehicle's ground
        create_terrain_body(p, client, t, origin=origin)
        create_apron_body(p, client, t.size, CFG.apron_half, origin=origin)
        # every point within 8 m of the slew axis (the origin) has ground under it
        rng = np.random.default_rng(1)
        r = 8.0 * np.sqrt(rng.uniform(0, 1, 2000))
        a = rng.uniform(0, 2 * np.pi, 2000)
        xs, ys = r * np.cos(a), r * np.sin(a)
        hits = p.rayTestBatch(
            [[x, y, 5] for x, y in zip(xs, ys, strict=False)],
            [[x, y, -5] for x, y in zip(xs, ys, strict=False)],
            physicsClientId=client,
        )
        assert all(h[0] >= 0 for h in hits)
        z = np.array([h[3][2] for h in hits]) - origin[2]
        expected = t.height_at(xs - origin[0], ys - origin[1])
        assert np.abs(z - expected).max() < 1e-5  # rim and apron at the pile frame's z = 0
    finally:
        p.disconnect(client)


def test_bad_input():
    with pytest.raises(InvalidInput, match="grid"):
        generate_heights(np.random.default_rng(0), TerrainConfig(grid=2))
    with pytest.raises(InvalidInput, match="relief_mean"):
        generate_heights(np.random.default_rng(0), TerrainConfig(relief_mean=0.9))
    with pytest.raises(InvalidInput, match="finite"):
        Terrain(np.full((4, 4), np.nan), 5.0)
    with pytest.raises(InvalidInput, match="square"):
        Terrain(np.zeros((4, 5)), 5.0)
