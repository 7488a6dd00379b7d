"""What an observer of the world reads after a step: :class:`WorldState`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Point between the jaws in the grapple-head frame: on the axis at jaw-hinge height [m].
GRAPPLE_POINT = (0.0, 0.0, -0.30)
#: Depth of the grasp point (centre of the closed jaws' hull) below grapple_pos [m].
GRASP_DEPTH = 0.8


@dataclass(frozen=True)
class WorldState:
    """Everything an observer of the world reads after a step (world frame, SI units).

    Attributes:
        t: simulated time since reset [s].
        q, qdot: crane joints (a)-(d) [rad, rad, rad, m] and their speeds, shape (4,).
        tip, tip_vel: crane tip [m] and its velocity [m/s], shape (3,).
        grapple_pos, grapple_vel: the point between the jaws at hinge height [m], [m/s].
        grapple_yaw: heading of the grapple's x axis (along a held log) [rad].
        grapple_tilt: angle of the grapple's z axis from vertical [rad].
        grasp_point: the centre of the closed jaws' hull, GRASP_DEPTH below grapple_pos
            along the grapple axis, where held logs gather [m].
        rotator_angle, rotator_speed: rotator (e) angle [rad] and speed [rad/s].
        swing_angles, swing_speeds: swing hinges (g, h) angles [rad], speeds [rad/s], (2,).
        jaw_opening, jaw_speed: mean jaw angle (0 closed .. 0.683 open) [rad], speed [rad/s].
        load: load-cell reading (w - w_empty) / w_empty; about N * 112 / 249 with N logs.
        log_poses: (n, 7) log positions [m] and quaternions (x, y, z, w).
        logs_in_grapple: indices into ``log_ids`` of the logs the grapple holds.
        head_contact: the grapple head touches a log or the ground.
        jaw_contact: each jaw touches anything, shape (2,).
        power: summed actuator power of the driven joints, sum |tau * qdot| [W].
    """

    t: float
    q: np.ndarray
    qdot: np.ndarray
    tip: np.ndarray
    tip_vel: np.ndarray
    grapple_pos: np.ndarray
    grapple_vel: np.ndarray
    grapple_yaw: float
    grapple_tilt: float
    grasp_point: np.ndarray
    rotator_angle: float
    rotator_speed: float
    swing_angles: np.ndarray
    swing_speeds: np.ndarray
    jaw_opening: float
    jaw_speed: float
    load: float
    log_poses: np.ndarray
    logs_in_grapple: tuple[int, ...]
    head_contact: bool
    jaw_contact: tuple[bool, bool]
    power: float
