"""What the grapple touches and holds, read from PyBullet's contact points.

A log is held when it touches no ground, is joined to the grapple by a chain of contacts
(grapple link - log - log ...), and the grapple axis passes within :data:`HELD_RADIUS` of its
axis between its ends (so a log hanging off one jaw tip at its end does not count).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from craneassist.sim.machine import rotation_matrix

#: A log counts as held only if the grapple axis passes within this distance of its axis [m].
HELD_RADIUS = 0.65


def grapple_contacts(
    p,
    client: int,
    crane_id: int,
    grapple_links: tuple[int, int, int],
    log_ids: Sequence[int],
    ground_ids: Sequence[int],
    log_poses: np.ndarray,
    grapple_pos: np.ndarray,
    grapple_axis: np.ndarray,
    half_length: float,
) -> tuple[tuple[int, ...], bool, tuple[bool, bool]]:
    """(held logs, head contact, (left jaw contact, right jaw contact)) after a physics step.

    Args:
        p: the ``pybullet`` module; client: its client id; crane_id: the crane's body.
        grapple_links: the crane's link indices of the head, left jaw and right jaw.
        log_ids: the log bodies; held logs are returned as indices into it.
        ground_ids: bodies that count as ground (plane, terrain, apron).
        log_poses: (n, 7) poses of ``log_ids`` (xyz [m] + quaternion xyzw).
        grapple_pos: the point between the jaws [m]; grapple_axis: the grapple's z axis.
        half_length: half a log's length [m].
    """
    b = crane_id
    head, jl, jr = grapple_links
    index = {lb: i for i, lb in enumerate(log_ids)}
    ground = set(ground_ids)
    on_ground: set[int] = set()
    touching: set[int] = set()
    neighbours: dict[int, set[int]] = {}
    head_contact = False
    jaw_l = jaw_r = False
    # The crane's own contacts first: they decide head and jaw contact and which logs
    # touch the grapple. Only if some log does is the whole contact graph needed
    # (log-log chains, logs on the ground); most steps skip it.
    for cp in p.getContactPoints(bodyA=b, physicsClientId=client):
        a, bb, la = cp[1], cp[2], cp[3]
        lb_ = cp[4]
        if bb == b and a != b:
            a, bb, la, lb_ = bb, a, lb_, la
        if la == head:
            head_contact = True
        elif la == jl:
            jaw_l = True
        elif la == jr:
            jaw_r = True
        if la in (head, jl, jr) and bb in index:
            touching.add(index[bb])
    if not touching:
        return (), head_contact, (jaw_l, jaw_r)
    for cp in p.getContactPoints(physicsClientId=client):
        a, bb, la = cp[1], cp[2], cp[3]
        lb_ = cp[4]
        if bb == b and a != b:
            a, bb, la, lb_ = bb, a, lb_, la
        if a == b:
            continue  # counted above
        ia, ib = index.get(a), index.get(bb)
        if ia is not None and ib is not None:
            neighbours.setdefault(ia, set()).add(ib)
            neighbours.setdefault(ib, set()).add(ia)
        elif ia is not None and bb in ground:
            on_ground.add(ia)
        elif ib is not None and a in ground:
            on_ground.add(ib)
    reach = set(touching)
    frontier = list(touching)
    while frontier:
        i = frontier.pop()
        for k in neighbours.get(i, ()):
            if k not in reach:
                reach.add(k)
                frontier.append(k)
    held = []
    for i in sorted(reach - on_ground):
        centre = log_poses[i, :3]
        Rl = rotation_matrix(p, log_poses[i, 3:])
        d = line_distance(centre, Rl[:, 0], grapple_pos, grapple_axis, half_length)
        if d < HELD_RADIUS:
            held.append(i)
    return tuple(held), head_contact, (jaw_l, jaw_r)


def line_distance(
    c1: np.ndarray, u1: np.ndarray, c2: np.ndarray, u2: np.ndarray, half: float
) -> float:
    """Distance between the segment c1 + s u1 (|s| <= half) and the line c2 + t u2 [m]."""
    w = c1 - c2
    b = float(u1 @ u2)
    denom = 1.0 - b * b
    if denom < 1e-9:
        s = 0.0
    else:
        s = (b * float(u2 @ w) - float(u1 @ w)) / denom
    s = max(-half, min(half, s))
    pt = c1 + s * u1
    r = pt - c2
    return float(np.linalg.norm(r - (r @ u2) * u2))
