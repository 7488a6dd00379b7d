"""The riskiest link: does the simulated grapple really close on and lift logs?

Each test drives the real PyBullet world with scripted tip commands: descend with the
grapple open and aligned, stop on head contact or at the jaws' reach, close, lift.
"""

from __future__ import annotations

import numpy as np
import pytest

from craneassist.kinematics.types import TipCommand
from craneassist.sim.world import World

LOG_RATIO = 112.0 / 249.0  # load-cell reading per held log
#: Hinge height above the ground to stop at: the open tips (0.96 m below the hinge) clear it,
#: and closing brings them to 1.04 m below, under the centre of a log lying there.
STOP_HEIGHT = 1.05


def ik(crane, target, q) -> np.ndarray:
    """Crane joints that put the tip at ``target`` (damped Newton steps, within limits)."""
    q = np.array(q, dtype=float)
    for _ in range(200):
        p, J = crane.tip_kinematics(q)
        e = np.asarray(target) - p
        if np.linalg.norm(e) < 1e-6:
            break
        q = np.clip(
            q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e), crane.lower, crane.upper
        )
    return q


def settle(world: World, steps: int = 30):
    for _ in range(steps):
        world.apply(TipCommand.zero())
        s = world.step()
    return s


def grasp_and_lift(world: World, ground_z: float, xy=None, lift: float = 1.1, hold_steps: int = 60):
    """Scripted grasp; returns (state after close, states during the hold, lift of each log)."""
    s = world.state()
    for _ in range(200):  # descend, open, steering the grapple over xy
        v = np.array([0.0, 0.0, -0.5])
        if xy is not None:
            v[:2] = np.clip(2.0 * (np.asarray(xy) - s.grapple_pos[:2]), -0.3, 0.3)
        world.apply(TipCommand(v_tip=v, grip=-1.0))
        s = world.step()
        # not on jaw contact: the jaws land on neighbouring logs
        if s.head_contact or s.grapple_pos[2] < ground_z + STOP_HEIGHT:
            break
    for _ in range(40):  # close: 0.683 rad at 0.6 rad/s takes 1.1 s; jaws stall on logs/ground
        world.apply(TipCommand(grip=1.0))
        s = world.step()
    closed = s
    z0 = s.log_poses[:, 2].copy()
    for _ in range(200):  # lift at 0.5 m/s, keeping the grip
        world.apply(TipCommand(v_tip=(0.0, 0.0, 0.5), grip=1.0))
        s = world.step()
        held = list(s.logs_in_grapple)
        if held and np.min(s.log_poses[held, 2] - z0[held]) > lift:
            break
    hold = []
    for _ in range(hold_steps):
        world.apply(TipCommand(grip=1.0))
        hold.append(world.step())
    return closed, hold, s.log_poses[:, 2] - z0


@pytest.fixture(scope="module")
def world():
    with World(seed=0) as w:
        yield w


def test_five_logs_lifted_at_full_reach_and_held(world):
    q0 = ik(world.crane, (7.7, 0.0, 1.9), world.crane.neutral())
    s = world.reset(q0=q0)
    x, y = s.grapple_pos[:2]
    ident = [0.0, 0.0, 0.0, 1.0]
    # three logs side by side along the grapple's x axis, two on top in the grooves
    poses = [[x, y + dy, 0.1, *ident] for dy in (-0.205, 0.0, 0.205)]
    poses += [[x, y + dy, 0.29, *ident] for dy in (-0.1025, 0.1025)]
    world.add_logs(poses)
    settle(world)
    _, hold, _ = grasp_and_lift(world, ground_z=0.0, hold_steps=60)  # 60 steps = 3 s
    z_start = np.array([0.1, 0.1, 0.1, 0.29, 0.29])
    for st in hold:
        reach = float(np.hypot(*st.tip[:2]))
        assert 7.5 <= reach <= 8.0, reach
        assert st.logs_in_grapple == (0, 1, 2, 3, 4), (st.t, st.logs_in_grapple)
    end = hold[-1]
    # every log still 1.1 m up (none slid out or passed through the jaws during the 3 s)
    assert np.all(end.log_poses[:, 2] - z_start > 1.05), end.log_poses[:, 2]
    # all five logs between the jaws: within the jaw width of the grapple axis
    r = end.log_poses[:, :2] - end.grapple_pos[:2]
    assert np.all(np.abs(r @ [-np.sin(end.grapple_yaw), np.cos(end.grapple_yaw)]) < 0.5)
    # load cell: 5 * 112 / 249 = 2.249; the hold is quasi-static, so dynamic loads are small
    loads = np.array([st.load for st in hold[-10:]])
    assert np.all(np.abs(loads - 5 * LOG_RATIO) < 0.05 * 5 * LOG_RATIO), loads


@pytest.mark.parametrize("n_logs", [1, 3])
def test_load_cell_reads_zero_empty_and_n_logs_held(world, n_logs):
    s = world.reset()
    s = settle(world, 20)
    # empty grapple hanging still: the sensor weighs exactly the 249 kg below the swing hinge
    assert abs(s.load) < 0.01, s.load
    x, y = s.grapple_pos[:2]
    ident = [0.0, 0.0, 0.0, 1.0]
    dys = {1: [0.0], 3: [-0.105, 0.105, 0.0]}[n_logs]
    zs = {1: [0.1], 3: [0.1, 0.1, 0.29]}[n_logs]
    world.add_logs([[x, y + dy, z, *ident] for dy, z in zip(dys, zs)])
    settle(world, 20)
    _, hold, _ = grasp_and_lift(world, ground_z=0.0, lift=0.5, hold_steps=60)
    assert len(hold[-1].logs_in_grapple) == n_logs
    # The sensor reads the quasi-static weight plus the dynamic forces of a load that still
    # settles in the jaws (a slip jolts it, up to ~40 % for one step): median within 2 %,
    # all but one reading of the last 0.5 s within 12 %, and none off by half.
    loads = np.array([st.load for st in hold[-10:]])
    expect = n_logs * LOG_RATIO
    assert abs(np.median(loads) - expect) < 0.02 * expect, loads
    assert np.sum(np.abs(loads - expect) >= 0.12 * expect) <= 1, loads
    assert np.all(np.abs(loads - expect) < 0.5 * expect), loads


def _pile(rng, n: int) -> list[list[float]]:
    """A stack of n logs dropped from above, offsets ~ N(0, 0.15 m), yaw ~ N(0, 0.1 rad)."""
    poses = []
    for k in range(n):
        dx, dy = rng.normal(0.0, 0.15, 2)
        yaw = rng.normal(0.0, 0.1)
        poses.append([6.2 + dx, dy, 0.12 + 0.25 * k, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    return poses


@pytest.mark.parametrize("n_logs", [2, 3, 4, 5])
def test_scripted_grasp_of_pile_lifts_logs(world, n_logs):
    world.reset()
    world.add_logs(_pile(np.random.default_rng(n_logs), n_logs))
    s = settle(world, 60)  # 3 s: the pile comes to rest
    speeds = []
    # aim at the pile's centre of mass; the start grapple yaw (0) is within 0.3 rad of the logs'
    com = s.log_poses[:, :2].mean(axis=0)
    _, hold, lift = grasp_and_lift(world, ground_z=0.0, xy=com, lift=1.1, hold_steps=20)
    end = hold[-1]
    held = list(end.logs_in_grapple)
    assert len(held) >= 1, lift
    assert np.all(lift[held] > 1.0), lift
    speeds = [st.load for st in hold]
    assert end.load > 0.8 * len(held) * LOG_RATIO, (end.load, held, speeds)
