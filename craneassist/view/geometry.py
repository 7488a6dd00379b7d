"""What the 3D view draws, as plain arrays: crane boxes and link poses, logs, ground, zones.

Nothing here imports Rerun. The crane's shapes are the URDF's collision boxes (read through
Pinocchio's geometry model), each expressed in its link's frame. Link poses come from
Pinocchio's forward kinematics of the same URDF (:class:`CraneKinematics`): at the joint
positions of the PyBullet world of :mod:`craneassist.sim` (:func:`world_joint_positions`;
PyBullet's cached link states lag one physics step behind its joints), or at the joints a
crane reports on the wire. World frame, metres, quaternions (x, y, z, w).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput, require

#: A pose: position (3,) [m] and unit quaternion (4,) xyzw.
Pose = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class LinkBoxes:
    """The collision boxes of one link, in the link's frame.

    Attributes:
        link: URDF link name.
        centers: (k, 3) box centres [m].
        half_sizes: (k, 3) half extents [m].
        quaternions: (k, 4) box orientations, xyzw.
    """

    link: str
    centers: np.ndarray
    half_sizes: np.ndarray
    quaternions: np.ndarray


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (..., 4) xyzw: the rotation ``b`` then ``a``."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _urdf(urdf: str | Path | None) -> Path:
    if urdf is None:
        from craneassist.kinematics.crane_model import bundled_urdf

        return bundled_urdf()
    path = Path(urdf)
    if not path.is_file():
        raise InvalidInput(f"URDF file not found: {path}")
    return path


def crane_boxes(urdf: str | Path | None = None) -> dict[str, LinkBoxes]:
    """The collision boxes of every link of ``urdf`` (default: the bundled crane), by link.

    Links without a box collision shape are absent. Shapes other than boxes are skipped:
    the bundled crane has only boxes.
    """
    pin = require("pinocchio", "view")
    path = _urdf(urdf)
    model = pin.buildModelFromUrdf(str(path))
    geom = pin.buildGeomFromUrdf(model, str(path), pin.COLLISION)
    rows: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for go in geom.geometryObjects:
        half = getattr(go.geometry, "halfSide", None)
        if half is None:
            continue
        frame = model.frames[go.parentFrame]
        # a geometry's placement is in its parent joint's frame, as is the link's frame
        in_link = frame.placement.actInv(go.placement)
        quat = pin.Quaternion(in_link.rotation).coeffs()  # x, y, z, w
        rows.setdefault(frame.name, []).append(
            (np.array(in_link.translation), np.array(half), np.array(quat))
        )
    return {
        link: LinkBoxes(
            link,
            np.array([c for c, _, _ in r]),
            np.array([h for _, h, _ in r]),
            np.array([q for _, _, q in r]),
        )
        for link, r in rows.items()
    }


class CraneKinematics:
    """Link poses of the whole crane from what a crane reports on the wire.

    The wire carries joints (a)-(d), the grapple's heading and its opening, not the swing
    hinges: the grapple is drawn hanging plumb (the swing angles that undo the boom tip's
    pitch and roll), turned to the reported heading, jaws at the reported opening.

    Args:
        urdf: the crane's URDF (default: the bundled crane).
        roles: which joints play which role (default: the bundled crane's names).
    """

    def __init__(self, urdf: str | Path | None = None, roles=None):
        from craneassist.kinematics.crane_model import JointRoles

        self._pin = pin = require("pinocchio", "view")
        self.urdf = _urdf(urdf)
        self.roles = roles or JointRoles()
        self.model = pin.buildModelFromUrdf(str(self.urdf))
        self.data = self.model.createData()
        m = self.model

        def idx(name: str) -> int:
            if not m.existJointName(name):
                raise InvalidInput(f"URDF {self.urdf.name} has no joint {name!r}")
            return int(m.joints[m.getJointId(name)].idx_q)

        self._crane = [idx(n) for n in self.roles.crane]
        self._swing = [idx(n) for n in self.roles.swing]
        self._rotator = idx(self.roles.rotator)
        self._jaws = [idx(n) for n in self.roles.jaws]
        self._jaw_open = float(m.upperPositionLimit[self._jaws[0]])
        self._tip = m.getFrameId(self.roles.tip_frame)
        self._rotator_joint = m.getJointId(self.roles.rotator)
        self.links = [f.name for f in m.frames if f.type == pin.FrameType.BODY]
        self._frames = {n: m.getFrameId(n) for n in self.links}
        self._index = {
            n: int(m.joints[j].idx_q)
            for j, n in enumerate(m.names)
            if j > 0 and m.joints[j].nq == 1
        }

    def link_poses(
        self, q, grapple_yaw: float | None = None, grip_opening: float | None = None
    ) -> dict[str, Pose]:
        """World pose of every link for crane joints ``q`` (a)-(d) [rad, rad, rad, m].

        Args:
            q: the four crane joints.
            grapple_yaw: heading of the grapple's x axis [rad]; None: rotator at zero.
            grip_opening: jaw opening, 0 closed .. 1 open; None: open.
        """
        pin, m, d = self._pin, self.model, self.data
        qv = np.asarray(q, dtype=float).reshape(-1)
        if qv.shape[0] < 4 or not np.all(np.isfinite(qv[:4])):
            raise InvalidInput(f"q must hold the 4 crane joints, got {qv.tolist()}")
        full = pin.neutral(m)
        full[self._crane] = qv[:4]
        opening = 1.0 if grip_opening is None else min(max(float(grip_opening), 0.0), 1.0)
        full[self._jaws] = opening * self._jaw_open
        pin.framesForwardKinematics(m, d, full)
        # swing angles that hang the grapple plumb, as the simulator starts it
        v = d.oMf[self._tip].rotation.T @ np.array([0.0, 0.0, 1.0])
        full[self._swing[0]] = math.atan2(-v[1], v[2])
        full[self._swing[1]] = math.asin(max(-1.0, min(1.0, v[0])))
        if grapple_yaw is not None:
            pin.framesForwardKinematics(m, d, full)
            r = d.oMi[self._rotator_joint].rotation  # the grapple head's frame
            full[self._rotator] = float(grapple_yaw) - math.atan2(r[1, 0], r[0, 0])
        return self._poses(full)

    def joint_link_poses(self, positions: dict[str, float]) -> dict[str, Pose]:
        """World pose of every link for the joint positions ``positions`` (joint name ->
        [rad or m]); joints not named stay at zero."""
        full = self._pin.neutral(self.model)
        for name, value in positions.items():
            i = self._index.get(name)
            if i is not None:
                full[i] = float(value)
        return self._poses(full)

    def _poses(self, full: np.ndarray) -> dict[str, Pose]:
        pin, d = self._pin, self.data
        pin.framesForwardKinematics(self.model, d, full)
        out: dict[str, Pose] = {}
        for name, fid in self._frames.items():
            pl = d.oMf[fid]
            out[name] = (np.array(pl.translation), np.array(pin.Quaternion(pl.rotation).coeffs()))
        return out


def world_joint_positions(world) -> dict[str, float]:
    """Every one-degree-of-freedom joint of the crane in a :class:`craneassist.sim.world.World`
    (PyBullet) by name: its position after the last step [rad or m]. Only reads the world."""
    from craneassist.sim.bullet import import_pybullet

    p = import_pybullet()
    c, b = world.client, world.crane_id
    if b < 0:
        raise InvalidInput("the world has no crane yet: call reset() first")
    n = p.getNumJoints(b, physicsClientId=c)
    info = [p.getJointInfo(b, j, physicsClientId=c) for j in range(n)]
    moving = [j for j in range(n) if info[j][2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)]
    states = p.getJointStates(b, moving, physicsClientId=c)
    return {info[j][1].decode(): float(s[0]) for j, s in zip(moving, states, strict=True)}


def log_boxes(poses: np.ndarray, length: float, thickness: float):
    """The two cuboids of each log (the second turned 45 degrees about the long axis).

    Args:
        poses: (n, 7) log centres [m] and quaternions xyzw.
        length, thickness: log dimensions [m] (``LogConfig``).

    Returns:
        centers (2n, 3), half_sizes (2n, 3), quaternions (2n, 4): log i's boxes at 2i, 2i+1.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 7)
    n = len(poses)
    q45 = np.array([math.sin(math.pi / 8), 0.0, 0.0, math.cos(math.pi / 8)])
    quats = np.empty((2 * n, 4))
    quats[0::2] = poses[:, 3:]
    quats[1::2] = quat_mul(poses[:, 3:], q45)
    centers = np.repeat(poses[:, :3], 2, axis=0)
    half = np.tile([length / 2, thickness / 2, thickness / 2], (2 * n, 1))
    return centers, half, quats


def terrain_mesh(heights: np.ndarray, size: float, origin, yaw: float):
    """Triangle mesh of a heightfield patch placed at ``origin`` turned ``yaw`` [m, rad].

    Each grid cell is split along its (x+, y-) to (x-, y+) diagonal, as Bullet's heightfield
    is (rows of ``heights`` along y, columns along x, the patch centred on the origin).

    Returns:
        vertices (N*N, 3) [m], triangles (2 (N-1)^2, 3) vertex indices, normals (N*N, 3).
    """
    h = np.asarray(heights, dtype=float)
    n = h.shape[0]
    u = (np.arange(n) / (n - 1) - 0.5) * size
    x, y = np.meshgrid(u, u)  # x along columns, y along rows
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy, oz = (float(v) for v in origin)
    verts = np.stack([ox + c * x - s * y, oy + s * x + c * y, oz + h], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    v00 = (i * n + j).ravel()
    v10, v01, v11 = v00 + 1, v00 + n, v00 + n + 1
    tris = np.concatenate([np.stack([v00, v10, v01], 1), np.stack([v11, v01, v10], 1)])
    cell = size / (n - 1)
    dzdy, dzdx = np.gradient(h, cell)
    nx, ny = -dzdx, -dzdy  # pile-frame normals, turned by the yaw
    normals = np.stack([c * nx - s * ny, s * nx + c * ny, np.ones_like(h)], axis=-1).reshape(-1, 3)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return verts, tris.astype(np.uint32), normals


def apron_mesh(size: float, apron_half: float, origin, yaw: float):
    """The flat ground around a patch: a square ring from ``size / 2`` out to ``apron_half``
    [m] at the pile frame's z = 0, placed like the patch. Returns vertices (8, 3) and
    triangles (8, 3)."""
    a, b = float(apron_half), float(size) / 2
    ring = np.array([[-a, -a], [a, -a], [a, a], [-a, a], [-b, -b], [b, -b], [b, b], [-b, b]])
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy, oz = (float(v) for v in origin)
    verts = np.column_stack(
        [ox + c * ring[:, 0] - s * ring[:, 1], oy + s * ring[:, 0] + c * ring[:, 1], np.full(8, oz)]
    )
    tris = []
    for k in range(4):
        o0, o1, i0, i1 = k, (k + 1) % 4, 4 + k, 4 + (k + 1) % 4
        tris += [[o0, o1, i1], [o0, i1, i0]]
    return verts, np.array(tris, dtype=np.uint32)


def circle(center, radius: float, z: float, n: int = 96) -> np.ndarray:
    """(n + 1, 3) closed polyline of a horizontal circle [m]."""
    t = np.linspace(0.0, 2 * math.pi, n + 1)
    cx, cy = (float(v) for v in center)
    return np.column_stack([cx + radius * np.cos(t), cy + radius * np.sin(t), np.full(n + 1, z)])


class Path3D:
    """A polyline that grows one point per tick, keeping the newest ``max_points`` [m]."""

    def __init__(self, max_points: int = 4000):
        self.max_points = int(max_points)
        self._pts: list[np.ndarray] = []

    def clear(self) -> None:
        self._pts.clear()

    def add(self, p) -> np.ndarray:
        """Append point ``p`` (3,) and return the polyline so far, (k, 3)."""
        self._pts.append(np.asarray(p, dtype=float).reshape(3))
        if len(self._pts) > self.max_points:
            del self._pts[: len(self._pts) - self.max_points]
        return np.array(self._pts)
