"""A log: two overlapping square cuboids, the second turned 45 degrees about the long axis."""

from __future__ import annotations

import numpy as np

from craneassist.sim.config import LogConfig


def log_inertia(cfg: LogConfig) -> tuple[float, float, float]:
    """Principal inertia of the log's body about its centre [kg m^2], long axis x.

    The two cuboids emulate a round log of 0.2 m diameter. PyBullet would take the
    compound's bounding box (roll inertia about 2x too big), so we set the inertia of a
    solid cylinder of the same mass and length, radius thickness / sqrt(2) (0.1 m).
    """
    r = cfg.thickness / np.sqrt(2)  # 0.1 m radius for the paper's sqrt(2)/10 m cuboids
    m, length = cfg.mass, cfg.length
    roll = 0.5 * m * r**2
    pitch = m * (3 * r**2 + length**2) / 12
    return (roll, pitch, pitch)


def create_log(p, client: int, position, orientation, grey: float, cfg: LogConfig) -> int:
    """Create one log body in a PyBullet client; returns its body id.

    Args:
        p: the ``pybullet`` module.
        client: physics client id.
        position: (3,) centre [m]; orientation: (4,) quaternion xyzw.
        grey: grey level in [0, 1] for its colour.
    """
    half = [cfg.length / 2, cfg.thickness / 2, cfg.thickness / 2]
    q45 = p.getQuaternionFromEuler([np.pi / 4, 0, 0])
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX, p.GEOM_BOX],
        halfExtents=[half, half],
        collisionFramePositions=[[0, 0, 0], [0, 0, 0]],
        collisionFrameOrientations=[[0, 0, 0, 1], q45],
        physicsClientId=client,
    )
    rgba = [grey, grey, grey, 1.0]
    vis = p.createVisualShapeArray(
        [p.GEOM_BOX, p.GEOM_BOX],
        halfExtents=[half, half],
        rgbaColors=[rgba, rgba],
        visualFramePositions=[[0, 0, 0], [0, 0, 0]],
        visualFrameOrientations=[[0, 0, 0, 1], q45],
        physicsClientId=client,
    )
    body = p.createMultiBody(
        baseMass=cfg.mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(position),
        baseOrientation=list(orientation),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        localInertiaDiagonal=log_inertia(cfg),
        lateralFriction=cfg.lateral_friction,
        physicsClientId=client,
    )
    return body
