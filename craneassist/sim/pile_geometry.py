"""Pile geometry: log axes and headings, occlusion, the target log, pile <-> world frames.

Occlusion (used for the target): log ``j`` occludes log ``i`` when, at some point of
``i``'s axis, ``j``'s axis passes horizontally closer than ``2 r - overlap_tol`` (their
top-down footprints overlap by more than ``overlap_tol``; ``r`` = 0.1 m, the log radius)
*and* ``j``'s axis is higher there than ``i``'s. The target is the unoccluded log whose
centre is nearest the pile's combined centre of mass (equal masses: the mean of the log
centres).
"""

from __future__ import annotations

import numpy as np

from craneassist.sim.config import LogConfig

OVERLAP_TOL = 0.05  # footprints must overlap by more than this to count as occlusion [m]


def wrap_log_yaw(yaw: np.ndarray | float) -> np.ndarray:
    """Wrap a log heading to [-pi/2, pi/2): a log looks the same turned by pi."""
    return (np.asarray(yaw, dtype=np.float64) + np.pi / 2) % np.pi - np.pi / 2


def _rotmat(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) quaternions xyzw."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def log_axes(poses: np.ndarray) -> np.ndarray:
    """(n, 3) unit long axes (body x) of logs with (n, 7) poses."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    return _rotmat(poses[:, 3:])[:, :, 0]


def log_yaws(poses: np.ndarray) -> np.ndarray:
    """(n,) heading of each log's long axis in the horizontal plane, in [-pi/2, pi/2)."""
    ax = log_axes(poses)
    return wrap_log_yaw(np.arctan2(ax[:, 1], ax[:, 0]))


def occlusion_matrix(
    poses: np.ndarray,
    cfg: LogConfig | None = None,
    overlap_tol: float = OVERLAP_TOL,
    step: float = 0.05,
) -> np.ndarray:
    """``occ[j, i]`` is True when log ``j`` occludes log ``i`` from above.

    See the module docstring for the definition. ``i``'s axis is sampled every ``step``
    metres; log radius ``r = thickness / sqrt(2)``.

    Args:
        poses: (n, 7) log poses (xyz [m] + quaternion xyzw).
    """
    cfg = cfg or LogConfig()
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    n = len(poses)
    r = cfg.thickness / np.sqrt(2)
    reach = 2 * r - overlap_tol
    c = poses[:, :3]
    ax = log_axes(poses)
    half = cfg.length / 2
    a = c - half * ax  # (n, 3) axis ends
    b = c + half * ax
    k = max(2, int(np.ceil(cfg.length / step)) + 1)
    s = np.linspace(0.0, 1.0, k)
    occ = np.zeros((n, n), dtype=bool)
    for i in range(n):
        samples = a[i] + s[:, None] * (b[i] - a[i])  # (k, 3)
        for j in range(n):
            if i == j:
                continue
            d2 = b[j, :2] - a[j, :2]
            den = max(float(d2 @ d2), 1e-12)
            t = np.clip(((samples[:, :2] - a[j, :2]) @ d2) / den, 0.0, 1.0)
            pj = a[j] + t[:, None] * (b[j] - a[j])
            horiz = np.linalg.norm(pj[:, :2] - samples[:, :2], axis=1)
            occ[j, i] = bool(np.any((horiz < reach) & (pj[:, 2] > samples[:, 2])))
    return occ


def select_target(poses: np.ndarray, cfg: LogConfig | None = None) -> int:
    """Index of the unoccluded log nearest the combined centre of mass, or -1 if none is.

    Args:
        poses: (n, 7) log poses in any common frame.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    occluded = occlusion_matrix(poses, cfg).any(axis=0)
    if occluded.all():
        return -1
    com = poses[:, :3].mean(axis=0)
    dist = np.linalg.norm(poses[:, :3] - com, axis=1)
    dist[occluded] = np.inf
    return int(np.argmin(dist))


def target_pose(poses: np.ndarray, index: int) -> np.ndarray:
    """(4,) grasp pose (x, y, z [m], yaw [rad]) of log ``index``."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    return np.array([*poses[index, :3], log_yaws(poses[index : index + 1])[0]])


# --- frames ---------------------------------------------------------------------------


def pile_to_world(poses: np.ndarray, origin: tuple[float, float, float], yaw: float) -> np.ndarray:
    """(n, 7) poses in the pile frame -> world, for a pile frame at ``origin`` turned ``yaw``."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty_like(poses)
    out[:, 0] = origin[0] + c * poses[:, 0] - s * poses[:, 1]
    out[:, 1] = origin[1] + s * poses[:, 0] + c * poses[:, 1]
    out[:, 2] = origin[2] + poses[:, 2]
    # q_world = q_yaw * q_log (Hamilton product, xyzw)
    qz, qw = np.sin(yaw / 2), np.cos(yaw / 2)
    x, y, z, w = poses[:, 3], poses[:, 4], poses[:, 5], poses[:, 6]
    out[:, 3] = qw * x - qz * y
    out[:, 4] = qw * y + qz * x
    out[:, 5] = qw * z + qz * w
    out[:, 6] = qw * w - qz * z
    return out


def world_to_pile(poses: np.ndarray, origin: tuple[float, float, float], yaw: float) -> np.ndarray:
    """Inverse of :func:`pile_to_world`."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    shifted = poses.copy()
    shifted[:, :3] -= np.asarray(origin, dtype=np.float64)
    return pile_to_world(shifted, (0.0, 0.0, 0.0), -yaw)
