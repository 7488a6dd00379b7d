r"""The parts of the crane the fence keeps out of the zones, as balls with positions and
Jacobians at the joint positions q, from the URDF through Pinocchio.

- **The grapple.** It hangs from the tip on two passive swing hinges whose limits
  (±1.2 and ±1.75 rad on the bundled crane) let it swing past horizontal, and an operator
  who reverses the tip at full speed swings it that far. Whatever its swing, the point
  between its jaws lies within the pendulum length L of the tip (the distances from the tip
  through the swing hinges, the rotator and the grapple head to that point, summed): the
  fence keeps the ball of radius L around the tip clear. L is 0.70 m on the bundled crane.
  This ball holds the tip too.
- **The booms.** Each boom link (main boom, outer boom, telescope) is the capsule around its
  collision box: the segment along the box's long axis, radius half the diagonal of its
  cross-section. The fence covers it with balls on the segment every ``spacing`` [m] (ends
  included), of the capsule's radius plus half their gap: every point of the capsule lies
  within that of a ball's centre.

:meth:`CraneBodies.points` gives every ball's centre (m, 3) [m] and its Jacobian
(m, 3, 4) [m/rad, m/m] with respect to the joints (a)-(d); :meth:`CraneBodies.segments`
the capsules themselves, for exact clearance checks.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from craneassist.errors import InvalidInput

if TYPE_CHECKING:
    from craneassist.kinematics.crane_model import CraneModel

#: The boom links of the bundled crane, root first: (body name, URDF link).
BOOM_LINKS = (
    ("main_boom", "main_boom_link"),
    ("outer_boom", "outer_boom_link"),
    ("telescope", "telescope_link"),
)
#: The grapple's head link, the end of the pendulum below the tip.
GRAPPLE_LINK = "grapple_head"
#: The point between the jaws in the grapple head's frame [m] (as the simulator's
#: ``craneassist.sim.state.GRAPPLE_POINT``).
GRAPPLE_POINT = (0.0, 0.0, -0.30)
#: Body name of the grapple's ball.
GRAPPLE = "grapple"
GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class Capsule:
    """A segment ``a``-``b`` in a link's frame [m] swept by a ball of ``radius`` [m]."""

    name: str
    link: str
    a: np.ndarray
    b: np.ndarray
    radius: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.b - self.a))


def _urdf(path: str | Path) -> ET.Element:
    try:
        return ET.parse(str(path)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InvalidInput(f"cannot read URDF {path}: {exc}") from None


def _xyz(el: ET.Element | None, attr: str = "xyz") -> np.ndarray:
    text = el.get(attr, "0 0 0") if el is not None else "0 0 0"
    return np.array([float(v) for v in text.split()])


def link_capsule(urdf: str | Path, name: str, link: str) -> Capsule:
    """The capsule around the first collision box of ``link`` in ``urdf``."""
    root = _urdf(urdf)
    for ln in root.iter("link"):
        if ln.get("name") != link:
            continue
        for col in ln.iter("collision"):
            box = col.find("geometry/box")
            if box is None:
                continue
            origin = col.find("origin")
            if np.any(_xyz(origin, "rpy") != 0.0):
                raise InvalidInput(f"link {link!r}: a rotated collision box is not supported")
            c = _xyz(origin)
            size = np.array([float(v) for v in box.get("size").split()])
            k = int(np.argmax(size))
            half = np.zeros(3)
            half[k] = size[k] / 2
            cross = np.delete(size, k)
            return Capsule(name, link, c - half, c + half, float(np.linalg.norm(cross) / 2))
        raise InvalidInput(f"link {link!r} of {urdf} has no collision box")
    raise InvalidInput(f"URDF {urdf} has no link {link!r}")


def pendulum_range(
    urdf: str | Path,
    tip_link: str,
    swing_joints: tuple[str, ...],
    end_link: str = GRAPPLE_LINK,
    point=GRAPPLE_POINT,
) -> tuple[float, float]:
    """(least, largest) distance [m] from ``tip_link``'s origin to ``point`` in
    ``end_link``'s frame as the swing hinges turn: with a the joint offsets from the tip to
    the last swing hinge and b the rest of the chain to the point (rigid but for a rotator
    about its own axis), the distance lies in [|b - a|, a + b] (triangle inequality)."""
    root = _urdf(urdf)
    parent_of = {}
    for j in root.iter("joint"):
        child = j.find("child").get("link")
        parent_of[child] = (j.find("parent").get("link"), j.find("origin"), j.get("name"))
    offsets, link = [("point", float(np.linalg.norm(point)))], end_link
    while link != tip_link:
        if link not in parent_of:
            raise InvalidInput(f"link {end_link!r} does not hang below {tip_link!r} in {urdf}")
        link, origin, name = parent_of[link]
        offsets.append((name, float(np.linalg.norm(_xyz(origin)))))
    offsets.reverse()  # tip first
    names = [n for n, _ in offsets]
    last = max((names.index(j) for j in swing_joints if j in names), default=0)
    a = sum(d for _, d in offsets[: last + 1])
    b = sum(d for _, d in offsets[last + 1 :])
    return abs(b - a), a + b


def swing_ball(
    tip, grapple, v_rel, spare: float, lmin: float, lmax: float
) -> tuple[np.ndarray, float]:
    """A ball (centre [m], radius [m]) that holds the grapple point from now until the crane
    has stopped, from its measured position ``grapple`` and velocity relative to the tip
    ``v_rel`` [m/s].

    The grapple is a pendulum on the tip. Its energy per mass ½|v_rel|² + g L (1 - cos θ)
    (θ its angle from the vertical, L = ``lmax``) is ½ν²; an acceleration a of the tip
    changes ν by at most |a| per second, so ν grows by at most ``spare`` [m/s], the speed
    the tip can still gain and shed (the caller's bound), and the swing stays within
    θ_max, 1 - cos θ_max = ν_max² / (2 g L). The point then lies at [lmin, lmax] from the
    tip within θ_max of straight down: the ball is the smallest on the vertical through the
    tip that holds that region (the ball of radius L around the tip from θ_max = 90°).
    With ``grapple`` None (unknown) it is that ball of radius L.
    """
    tip = np.asarray(tip, dtype=float)
    if grapple is None or v_rel is None:
        return tip.copy(), float(lmax)
    r = np.asarray(grapple, dtype=float) - tip
    ell = max(float(np.linalg.norm(r)), 1e-9)
    cos_t = min(1.0, max(-1.0, -r[2] / ell))
    nu = math.sqrt(float(np.dot(v_rel, v_rel)) + 2.0 * GRAVITY * lmax * (1.0 - cos_t))
    lift = (nu + spare) ** 2 / (2.0 * GRAVITY * lmax)
    if lift >= 1.0:
        return tip.copy(), float(lmax)
    c, s_ = 1.0 - lift, math.sqrt(1.0 - (1.0 - lift) ** 2)
    # the region's extreme points in (horizontal, depth): on the axis at lmin and lmax,
    # the rim at both distances; the best centre depth is found on a fine grid
    pts = np.array([[0.0, lmin], [0.0, lmax], [lmin * s_, lmin * c], [lmax * s_, lmax * c]])
    depths = np.linspace(lmin * c, lmax, 41)
    radii = np.max(np.hypot(pts[None, :, 0], pts[None, :, 1] - depths[:, None]), axis=1)
    k = int(np.argmin(radii))
    return tip - np.array([0.0, 0.0, depths[k]]), float(radii[k])


class CraneBodies:
    """The grapple's ball and the booms' balls of a crane (see the module docstring).

    Args:
        crane: the crane model (Pinocchio, joints (a)-(d)).
        spacing: largest gap between the balls along a boom [m].
        links: (body name, URDF link) of each boom link.
        grapple_point: the point between the jaws in the grapple head's frame [m].

    Attributes:
        names: one label per ball, e.g. ``"grapple"``, ``"main_boom[3]"``.
        body: the body each ball belongs to (``"grapple"``, ``"main_boom"``, ...).
        radius: (m,) ball radii [m].
        grapple_length: L, the pendulum length bound [m].
        grapple_reach: (least, largest) distance of the grapple point from the tip [m].
        capsules: the boom capsules.
    """

    def __init__(
        self,
        crane: CraneModel,
        spacing: float = 0.25,
        links=BOOM_LINKS,
        grapple_point=GRAPPLE_POINT,
    ):
        import pinocchio as pin

        if not (math.isfinite(spacing) and spacing > 0.0):
            raise InvalidInput(f"ball spacing must be > 0 m, got {spacing!r}")
        self._pin = pin
        self.crane = crane
        model = crane.model
        self._model, self._data = model, model.createData()
        urdf = crane.urdf_path
        tip = crane.roles.tip_frame
        self.grapple_reach = pendulum_range(
            urdf, tip, tuple(crane.roles.swing), GRAPPLE_LINK, grapple_point
        )
        self.grapple_length = self.grapple_reach[1]
        self._idx_q = [model.joints[model.getJointId(j)].idx_q for j in crane.joint_names]
        self._idx_v = [model.joints[model.getJointId(j)].idx_v for j in crane.joint_names]
        self.capsules = tuple(link_capsule(urdf, name, link) for name, link in links)
        # per frame: (frame id, local offsets (n, 3)); the grapple's ball sits on the tip frame
        groups = [(model.getFrameId(tip), np.zeros((1, 3)))]
        names, body, radius = [GRAPPLE], [GRAPPLE], [self.grapple_length]
        for cap in self.capsules:
            n = max(1, math.ceil(cap.length / spacing))
            t = np.linspace(0.0, 1.0, n + 1)
            groups.append((model.getFrameId(cap.link), cap.a + t[:, None] * (cap.b - cap.a)))
            names += [f"{cap.name}[{i}]" for i in range(n + 1)]
            body += [cap.name] * (n + 1)
            radius += [cap.radius + 0.5 * cap.length / n] * (n + 1)
        self._groups = groups
        self._cap_frames = [model.getFrameId(cap.link) for cap in self.capsules]
        self.names: tuple[str, ...] = tuple(names)
        self.body: tuple[str, ...] = tuple(body)
        self.radius = np.array(radius)
        self.radius.setflags(write=False)
        self._q = np.zeros(model.nq)

    def __len__(self) -> int:
        return len(self.names)

    def _forward(self, q) -> None:
        pin = self._pin
        self._q[self._idx_q] = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self._model, self._data, self._q)
        pin.updateFramePlacements(self._model, self._data)

    def points(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Ball centres (m, 3) [m], world frame, and their Jacobians (m, 3, 4) with respect
        to the joints (a)-(d) [m/rad, m/m] at joint positions ``q``."""
        pin = self._pin
        self._forward(q)
        P, J = [], []
        for fid, off in self._groups:
            M = self._data.oMf[fid]
            J6 = pin.getFrameJacobian(
                self._model, self._data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )[:, self._idx_v]
            r = off @ M.rotation.T  # offsets in world axes (n, 3)
            P.append(M.translation[None, :] + r)
            Jv, Jw = J6[:3], J6[3:]
            # v = Jv qd + (Jw qd) x r = (Jv - [r]x Jw) qd, column by column
            wx, wy, wz = Jw[0][None, :], Jw[1][None, :], Jw[2][None, :]
            rx, ry, rz = r[:, 0:1], r[:, 1:2], r[:, 2:3]
            cross = np.stack([wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx], axis=1)
            J.append(Jv[None, :, :] + cross)
        return np.concatenate(P), np.concatenate(J)

    def segments(self, q) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
        """Each boom capsule at ``q``: name -> (end a, end b [m], world frame; radius [m])."""
        self._forward(q)
        out = {}
        for cap, fid in zip(self.capsules, self._cap_frames):
            M = self._data.oMf[fid]
            out[cap.name] = (
                M.translation + M.rotation @ cap.a,
                M.translation + M.rotation @ cap.b,
                cap.radius,
            )
        return out
