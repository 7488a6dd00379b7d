"""The fence's terrain: the height map is the simulator's heightfield where the world placed
it, its envelope bounds the ground under a disc from above, and it travels on the wire."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.bridge import schema
from craneassist.bridge.heightmap import MAX_GRID, HeightMap
from craneassist.errors import InvalidInput


@pytest.fixture(scope="module")
def pile():
    from craneassist.sim.library import load_library

    return load_library("eval")[3]


@pytest.fixture(scope="module")
def ground(pile) -> HeightMap:
    return HeightMap(pile.terrain.heights, pile.terrain.size, (5.0, 2.0, 0.3), 0.7)


def test_heights_are_the_simulators_heightfield(pile, ground):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 10, 3000), rng.uniform(-3, 7, 3000)
    u, v = ground.to_local(x, y)
    np.testing.assert_allclose(ground.height(x, y), pile.terrain.height_at(u, v) + 0.3, atol=1e-12)
    assert float(ground.height(30.0, 30.0)) == 0.3  # outside the patch: its rim
    assert HeightMap.flat(-0.4).height(np.array([1.0, 2.0]), np.array([0.0, 5.0])).tolist() == [
        -0.4,
        -0.4,
    ]


def test_heights_match_pybullet_under_a_spawned_pile(pile):
    """A ray cast straight down in the world finds the ground where the height map says."""
    from craneassist.sim.bullet import import_pybullet
    from craneassist.sim.world import World

    with World() as w:
        w.reset(pile=pile, pile_pose=(4.0, -3.0, 0.5, 1.1))
        hm = HeightMap(pile.terrain.heights, pile.terrain.size, w.pile.origin, w.pile.yaw)
        p, c = import_pybullet(), w.client
        rng = np.random.default_rng(2)
        pts = rng.uniform([1.5, -5.5], [6.5, -0.5], (200, 2))
        hits = p.rayTestBatch(
            [[x, y, 5.0] for x, y in pts], [[x, y, -5.0] for x, y in pts], physicsClientId=c
        )
        ground_ids = set(w.ground_ids)
        checked = 0
        for (x, y), hit in zip(pts, hits):
            if hit[0] in ground_ids:
                assert hit[3][2] == pytest.approx(float(hm.height(x, y)), abs=2e-3)
                checked += 1
        assert checked > 100  # most rays reach the ground (some end on a log)


@pytest.mark.parametrize("radius", [0.0, 0.3, 0.7, 1.5])
def test_envelope_bounds_the_ground_under_a_disc_from_above(ground, radius):
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 10, 600), rng.uniform(-3, 7, 600)
    zbar, _ = ground.envelope(x, y, radius)
    ang = rng.uniform(0, 2 * math.pi, (600, 200))
    r = radius * np.sqrt(rng.uniform(0, 1, (600, 200)))
    zs = ground.height(x[:, None] + r * np.cos(ang), y[:, None] + r * np.sin(ang)).max(axis=1)
    assert np.all(zs <= zbar + 1e-12)
    # and it is close: within a few cm of the sampled maximum on average
    assert float(np.mean(zbar - zs)) < 0.1


def test_envelope_gradient_matches_finite_differences(ground):
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 10, 500), rng.uniform(-3, 7, 500)
    z, g = ground.envelope(x, y, 0.7)
    e = 1e-6
    zx, _ = ground.envelope(x + e, y, 0.7)
    zy, _ = ground.envelope(x, y + e, 0.7)
    num = np.column_stack([(zx - z) / e, (zy - z) / e])
    near = np.abs(num - g).max(axis=1)
    assert np.percentile(near, 95) < 1e-4  # everywhere but where the winning cone switches
    assert np.all(np.linalg.norm(g, axis=1) <= ground.slope + 1e-9)


def test_flat_ground_envelope_is_level():
    z, g = HeightMap.flat(1.25).envelope(np.zeros(3), np.ones(3), 0.5)
    assert z.tolist() == [1.25] * 3 and not g.any()


def test_terrain_messages_round_trip(ground):
    stamp, back = schema.decode_terrain(schema.encode_terrain(ground, 12.5))
    assert stamp == 12.5 and back.origin == ground.origin and back.yaw == ground.yaw
    np.testing.assert_allclose(back.heights, ground.heights, atol=1e-5)
    assert len(schema.encode_terrain(ground, 0.0)) < schema.DEFAULT_LIMITS.max_json_bytes
    big = HeightMap(np.zeros((MAX_GRID, MAX_GRID)) - 0.12345, 5.0)
    assert len(schema.encode_terrain(big, 0.0)) < schema.DEFAULT_LIMITS.max_json_bytes
    _, flat = schema.decode_terrain(schema.encode_terrain(HeightMap.flat(0.5), 1.0))
    assert flat.is_flat and flat.rim == 0.5


@pytest.mark.parametrize(
    "text, why",
    [
        (b'{"stamp": 1, "flat": "low"}', "number"),
        (b'{"stamp": 1, "origin": [0, 0, 0], "yaw": 0, "size": 5}', "heights"),
        (b'{"stamp": 1, "origin": [0, 0], "yaw": 0, "size": 5, "heights": []}', "origin"),
        (b'{"stamp": 1, "origin": [0,0,0], "yaw": 0, "size": 5, "heights": [[0,0],[0,0]]}', "3.."),
        (b'{"stamp": 1, "origin": [0,0,0], "yaw": 0, "size": 5, "heights": [[0,0,0],[0,0],[0]]}', "rows"),
        (b'{"stamp": 1, "origin": [0,0,0], "yaw": 0, "size": -5, "heights": [[0,0,0],[0,0,0],[0,0,0]]}', "size"),
        (b'{"stamp": 1, "flat": 1e999}', "finite"),
        (b'{"stamp": 1, "flat": ' + b"9" * 400 + b"}", "range"),
        (b"[1, 2]", "object"),
    ],
)  # fmt: skip
def test_malformed_terrain_is_refused_naming_what_is_wrong(text, why):
    with pytest.raises(InvalidInput, match=why):
        schema.decode_terrain(text)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=8), c, max_size=5),
    max_leaves=30,
)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["origin", "yaw", "size", "heights", "flat", "stamp"]), json_values)
def test_any_field_holding_anything_decodes_or_raises_invalid_input(field, value):
    import json

    msg = {"stamp": 1.0, "origin": [0, 0, 0], "yaw": 0.0, "size": 5.0, "heights": [[0.0] * 3] * 3}
    msg[field] = value
    try:
        schema.decode_terrain(json.dumps(msg).encode())
    except InvalidInput:
        pass
