"""Pile placement by difficulty and the lift height that counts as success."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.sim.config import EpisodeConfig, SimConfig
from craneassist.sim.placement import far_pose, lift_height, pile_pose

E = EpisodeConfig()
START = (6.2, 0.0)


def test_d0_is_just_under_the_grapple_start():
    for s in range(20):
        x, y, z, yaw = pile_pose(0.0, np.random.default_rng(s), START)
        assert (x, y, z, yaw) == (6.2, 0.0, 0.0, 0.0)


def test_d0_with_target_offset_puts_the_target_under_the_start():
    x, y, z, yaw = pile_pose(0.0, np.random.default_rng(0), START, target_xy=(0.3, -0.4))
    assert (x + 0.3, y - 0.4) == pytest.approx(START)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_d1_challenging_positions_beside_the_vehicle(seed):
    x, y, z, yaw = pile_pose(1.0, np.random.default_rng(seed), START, SimConfig())
    r = math.hypot(x, y)
    assert E.pile_radius_min - 1e-9 <= r <= E.pile_radius_max + 1e-9
    # angle from the +y or -y axis (the vehicle's sides) within the sector
    off = min(abs(math.atan2(x, y)), abs(math.atan2(x, -y)))
    assert off <= E.pile_sector_half + 1e-9
    assert E.pile_z_min <= z <= E.pile_z_max
    assert -math.pi <= yaw < math.pi


def test_d1_uses_both_sides_and_all_yaws():
    poses = np.array([far_pose(np.random.default_rng(s)) for s in range(400)])
    assert (poses[:, 1] > 0).mean() == pytest.approx(0.5, abs=0.08)
    assert poses[:, 3].min() < -2.5 and poses[:, 3].max() > 2.5
    assert poses[:, 2].min() < -0.4 and poses[:, 2].max() > 0.9


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_linear_interpolation_between_the_extremes(seed, d):
    far = np.array(far_pose(np.random.default_rng(seed)))
    near = np.array([*START, 0.0, 0.0])
    got = np.array(pile_pose(d, np.random.default_rng(seed), START))
    assert np.allclose(got, (1 - d) * near + d * far, atol=1e-12)


def test_lift_height():
    assert lift_height(0.0) == pytest.approx(0.25)
    assert lift_height(1.0) == pytest.approx(1.1)
    assert lift_height(0.5, SimConfig()) == pytest.approx(0.675)
    ds = np.linspace(0, 1, 11)
    assert np.allclose(np.diff([lift_height(d) for d in ds]), 0.085)


@pytest.mark.parametrize("d", [-0.1, 1.01, float("nan"), "hard"])
def test_bad_difficulty(d):
    with pytest.raises(InvalidInput, match="difficulty"):
        pile_pose(d, np.random.default_rng(0), START)
    with pytest.raises(InvalidInput, match="difficulty"):
        lift_height(d)


def test_bad_start():
    with pytest.raises(InvalidInput, match="start_xy"):
        pile_pose(0.5, np.random.default_rng(0), (1.0, float("inf")))
    with pytest.raises(InvalidInput, match="start_xy"):
        pile_pose(0.5, np.random.default_rng(0), (1.0, 2.0, 3.0))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5))
def test_the_target_not_the_pile_centre_lies_in_the_radius_range_at_d1(seed, tx, ty):
    from craneassist.sim.config import EpisodeConfig

    e = EpisodeConfig()
    x, y, z, yaw = pile_pose(1.0, np.random.default_rng(seed), (6.2, 0.0), target_xy=(tx, ty))
    gx = x + math.cos(yaw) * tx - math.sin(yaw) * ty
    gy = y + math.sin(yaw) * tx + math.cos(yaw) * ty
    assert e.pile_radius_min - 1e-9 <= math.hypot(gx, gy) <= e.pile_radius_max + 1e-9
