"""The crane's kinematics: a Pinocchio model of joints (a)-(d) and the crane tip."""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput, NotWithinConfigurationLimits
from craneassist.kinematics.types import as_vector

#: Accepted drift past a position limit [rad or m]: physics integration overshoots
#: limits by a few millimetres; beyond this a configuration is rejected.
LIMIT_TOLERANCE = 0.05


@dataclass(frozen=True)
class JointRoles:
    """Which URDF joints play the paper's roles (a)-(h), and which frame is the crane tip.

    Only (a)-(d) and ``tip_frame`` are needed for kinematics; the rest are used by the
    simulator. Another crane with the same roles plugs in by naming its joints here.
    """

    slew: str = "slew"  # (a)
    main_boom: str = "main_boom"  # (b)
    outer_boom: str = "outer_boom"  # (c)
    telescope: str = "telescope"  # (d)
    tip_frame: str = "crane_tip"
    rotator: str = "rotator"  # (e)
    jaws: tuple[str, ...] = ("jaw_left", "jaw_right")  # (f)
    swing: tuple[str, ...] = ("swing_x", "swing_y")  # (g, h)

    @property
    def crane(self) -> tuple[str, str, str, str]:
        return (self.slew, self.main_boom, self.outer_boom, self.telescope)


class SlewBoomChain:
    """Closed-form tip kinematics of the usual knuckle-boom layout, read off the Pinocchio model.

    The layout: a slew joint (a) about the world z axis; two boom joints (b), (c) about one
    common horizontal axis ``a``; a telescope (d); every joint frame translated, not
    rotated, from its parent; the tip frame on the telescope; the booms, the telescope and
    the tip in the vertical plane through the slew axis that ``a`` is normal to.

    In the slew frame, write vectors in the basis (``e_u``, ``a``, z) with ``e_u = a × z``:
    the boom plane is (U, Z) and the booms rotate it, ``(U, Z) -> (c U + s Z, c Z - s U)``.
    Then the tip Jacobian is ``J = R J_L`` with ``R = [g_u  g_a  z]`` (``e_u``, ``a`` turned
    by the slew) and ``J_L`` has rows ``U: (0, w_U, e_Z, d_U)``, ``A: (p_U, 0, 0, 0)``,
    ``Z: (0, -w_Z, -e_U, d_Z)``; :meth:`local` gives these numbers (the resolver's hot path
    works in this frame), :meth:`jacobian` the world Jacobian. They equal Pinocchio's to
    ~1e-15 (``tests/test_crane_model.py``); every constant comes from the model, so the
    URDF stays the one source of the crane's dimensions.

    Attributes:
        U2: Joint (b) from joint (a), along ``e_u`` [m].
        U3, Z3: Joint (c) from joint (b) at q_b = 0, (U, Z) [m].
        Ub, Zb: Tip from joint (c) at q_c = 0 and q_d = 0, (U, Z) [m].
        Ud, Zd: Telescope direction at q_c = 0, (U, Z) [-].
        eu: ``e_u`` in the slew frame at q_a = 0, (x, y) [-] (``a`` is ``z × e_u``).
    """

    __slots__ = ("U2", "U3", "Z3", "Ub", "Zb", "Ud", "Zd", "eu")
    U2: float
    U3: float
    Z3: float
    Ub: float
    Zb: float
    Ud: float
    Zd: float
    eu: tuple[float, float]

    @classmethod
    def from_model(cls, model, joint_names, tip_frame: str) -> SlewBoomChain | None:
        """The chain of a reduced model with joints (a)-(d) = ``joint_names``, or ``None``
        when the model has another layout (the resolver then asks Pinocchio)."""
        if model.njoints != 5 or list(model.parents) != [0, 0, 1, 2, 3]:
            return None
        if [model.getJointId(j) for j in joint_names] != [1, 2, 3, 4]:
            return None
        fid = model.getFrameId(tip_frame)
        if fid >= len(model.frames) or model.frames[fid].parentJoint != 4:
            return None
        eye = np.eye(3)
        if not all(np.array_equal(model.jointPlacements[i].rotation, eye) for i in range(1, 5)):
            return None
        axes = [ax for i in range(1, 5) if (ax := joint_axis(model.joints[i])) is not None]
        if len(axes) != 4:
            return None
        (k1, z), (k2, a), (k3, a3), (k4, d) = axes
        if (k1, k2, k3, k4) != ("R", "R", "R", "P") or z != (0.0, 0.0, 1.0) or a3 != a:
            return None
        if a[2] != 0.0 or abs(a[0] * a[0] + a[1] * a[1] - 1.0) > 1e-15:
            return None  # the boom axis must be a horizontal unit vector
        eu = (a[1], -a[0])  # a × z

        def uaz(x):
            x = [float(c) for c in x]
            return x[0] * eu[0] + x[1] * eu[1], x[0] * a[0] + x[1] * a[1], x[2]

        t2, t3 = model.jointPlacements[2].translation, model.jointPlacements[3].translation
        b = np.asarray(model.jointPlacements[4].translation) + np.asarray(
            model.frames[fid].placement.translation
        )
        (U2, A2, _), (U3, A3, Z3), (Ub, Ab, Zb), (Ud, Ad, Zd) = uaz(t2), uaz(t3), uaz(b), uaz(d)
        if A2 + A3 + Ab != 0.0 or Ad != 0.0:
            return None  # the tip or the telescope leaves the boom plane
        c = cls()
        c.U2, c.U3, c.Z3, c.Ub, c.Zb, c.Ud, c.Zd, c.eu = U2, U3, Z3, Ub, Zb, Ud, Zd, eu
        return c

    def local(self, q1: float, q2: float, q3: float) -> tuple[float, ...]:
        """(p_U, w_U, w_Z, e_U, e_Z, d_U, d_Z) of ``J_L`` (see the class docstring) [m, -].

        :class:`~craneassist.kinematics.tip.ChainTip` inlines these lines (the resolver's hot
        path): keep the two identical.
        """
        cb, sb = math.cos(q1), math.sin(q1)
        q12 = q1 + q2
        c, s = math.cos(q12), math.sin(q12)
        r3U = cb * self.U3 + sb * self.Z3  # joint (c) from joint (b)
        r3Z = cb * self.Z3 - sb * self.U3
        dU = c * self.Ud + s * self.Zd  # telescope direction
        dZ = c * self.Zd - s * self.Ud
        eU = c * self.Ub + s * self.Zb + q3 * dU  # tip from joint (c)
        eZ = c * self.Zb - s * self.Ub + q3 * dZ
        wU = r3Z + eZ  # a × (tip - joint (b)) = (w_U, -w_Z) in (U, Z)
        wZ = r3U + eU
        return self.U2 + wZ, wU, wZ, eU, eZ, dU, dZ

    def basis(self, q0: float) -> tuple[float, float]:
        """``g_u``, ``e_u`` turned by the slew angle ``q0``, (x, y); ``g_a = (-g_u,y, g_u,x)``."""
        ca, sa = math.cos(q0), math.sin(q0)
        eux, euy = self.eu
        return ca * eux - sa * euy, sa * eux + ca * euy

    def jacobian(self, q0: float, q1: float, q2: float, q3: float) -> np.ndarray:
        """d tip / d q in the world frame, shape (3, 4) [m/rad, m/m]."""
        pU, wU, wZ, eU, eZ, dU, dZ = self.local(q1, q2, q3)
        gux, guy = self.basis(q0)
        # Column k is U_k g_u + A_k g_a + Z_k z.
        return np.array(
            [
                [-pU * guy, wU * gux, eZ * gux, dU * gux],
                [pU * gux, wU * guy, eZ * guy, dU * guy],
                [0.0, -wZ, -eU, dZ],
            ]
        )


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def joint_axis(joint: Any) -> tuple[str, tuple[float, float, float]] | None:
    """("R" or "P", unit axis in the joint frame) of a 1-dof revolute or prismatic joint."""
    name = joint.shortname()
    for kind, prefix in (("R", "JointModelR"), ("P", "JointModelP")):
        if name in (prefix + "X", prefix + "Y", prefix + "Z"):
            return kind, _AXES[name[-1]]
    for kind, full in (("R", "JointModelRevoluteUnaligned"), ("P", "JointModelPrismaticUnaligned")):
        if name == full:
            x, y, z = (float(c) for c in joint.extract().axis)
            return kind, (x, y, z)
    return None


def bundled_urdf() -> Path:
    """Path of the bundled Cranab FC12-like crane on an Xt28-like forwarder."""
    return Path(str(resources.files("craneassist.kinematics") / "data" / "fc12_xt28.urdf"))


class CraneModel:
    """Kinematics of the four crane joints (a)-(d) and the crane tip.

    Every joint not in ``roles.crane`` (rotator, swing hinges, jaws) is locked at zero:
    they sit below the tip and do not move it.
    """

    def __init__(self, urdf_path: str | Path, roles: JointRoles | None = None):
        import pinocchio as pin

        self._pin = pin
        self.urdf_path = Path(urdf_path)
        if not self.urdf_path.is_file():
            raise InvalidInput(f"URDF file not found: {self.urdf_path}")
        self.roles = roles or JointRoles()
        try:
            full = pin.buildModelFromUrdf(str(self.urdf_path))
        except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError
            raise InvalidInput(f"cannot load URDF {self.urdf_path}: {exc}") from exc
        names = list(full.names)[1:]
        missing = [j for j in self.roles.crane if j not in names]
        if missing:
            raise InvalidInput(
                f"URDF {self.urdf_path.name} lacks the crane joints {missing}; "
                f"its joints are {names}. Map them with JointRoles(...)."
            )
        for j in self.roles.crane:
            if full.joints[full.getJointId(j)].nq != 1:
                raise InvalidInput(f"crane joint {j!r} must have one degree of freedom")
        if not full.existFrame(self.roles.tip_frame):
            raise InvalidInput(f"URDF {self.urdf_path.name} has no frame {self.roles.tip_frame!r}")
        lock = [full.getJointId(n) for n in names if n not in self.roles.crane]
        model = pin.buildReducedModel(full, lock, pin.neutral(full))
        # Reorder to the roles' order (a)-(d) whatever the URDF's order is.
        idx_q = [model.joints[model.getJointId(j)].idx_q for j in self.roles.crane]
        self._perm = np.array(idx_q)
        self.model = model
        self.data = model.createData()
        self._tip = model.getFrameId(self.roles.tip_frame)
        self.joint_names: tuple[str, ...] = tuple(self.roles.crane)
        self.lower = np.asarray(model.lowerPositionLimit)[self._perm].copy()
        self.upper = np.asarray(model.upperPositionLimit)[self._perm].copy()
        self.max_velocity = np.asarray(model.velocityLimit)[self._perm].copy()
        self.effort = np.asarray(model.effortLimit)[self._perm].copy()
        for a in (self.lower, self.upper, self.max_velocity, self.effort):
            a.setflags(write=False)
        if not np.all(
            np.isfinite(self.lower) & np.isfinite(self.upper) & (self.upper > self.lower)
        ):
            raise InvalidInput(
                f"crane joints need finite limits with lower < upper: {self.lower}, {self.upper}"
            )
        self._identity = bool(np.array_equal(self._perm, np.arange(4)))
        #: Closed-form Jacobian when the crane has the usual layout (else ``None``).
        self.chain: SlewBoomChain | None = SlewBoomChain.from_model(
            model, self.joint_names, self.roles.tip_frame
        )
        self._qbuf = np.zeros(model.nq)

    @classmethod
    def default(cls) -> CraneModel:
        """The bundled crane."""
        return cls(bundled_urdf())

    @classmethod
    def from_urdf(cls, path: str | Path, roles: JointRoles | None = None) -> CraneModel:
        """Another crane with the same joint roles; ``roles`` maps its joint names."""
        return cls(path, roles)

    # -- configuration ------------------------------------------------------------------
    def neutral(self) -> np.ndarray:
        """A valid start configuration: mid-slew, booms raised, telescope half out."""
        q = 0.5 * (self.lower + self.upper)
        q[0] = float(np.clip(0.0, self.lower[0], self.upper[0]))
        q[1] = self.lower[1] + 0.55 * (self.upper[1] - self.lower[1])
        q[2] = self.lower[2] + 0.55 * (self.upper[2] - self.lower[2])
        return q

    def check_configuration(self, q, tolerance: float = LIMIT_TOLERANCE) -> np.ndarray:
        """``q`` as a (4,) array, or an error naming the joint that is out of its limits."""
        q = as_vector(q, 4, "q")
        bad = np.flatnonzero((q < self.lower - tolerance) | (q > self.upper + tolerance))
        if bad.size:
            i = int(bad[0])
            raise NotWithinConfigurationLimits(
                self.joint_names[i],
                float(q[i]),
                float(self.lower[i]),
                float(self.upper[i]),
                tolerance,
            )
        return q

    def _full(self, q: np.ndarray) -> np.ndarray:
        if self._identity:
            return q
        self._qbuf[self._perm] = q
        return self._qbuf

    # -- kinematics ---------------------------------------------------------------------
    def tip_position(self, q) -> np.ndarray:
        """Crane-tip position in the world frame [m], shape (3,)."""
        q = as_vector(q, 4, "q")
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, self._full(q))
        return pin.updateFramePlacement(self.model, self.data, self._tip).translation.copy()

    def tip_jacobian(self, q) -> np.ndarray:
        """d tip / d q in the world frame, shape (3, 4) [m/rad, m/m]."""
        q = as_vector(q, 4, "q")
        return self.tip_kinematics(q)[1]

    def tip_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) and Jacobian (3, 4) in one pass; ``q`` must be a valid (4,) array.

        The hot path of the resolver: no input checks here.
        """
        pin = self._pin
        J6 = pin.computeFrameJacobian(
            self.model, self.data, self._full(q), self._tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        p = self.data.oMf[self._tip].translation.copy()
        J = J6[:3]
        if not self._identity:
            J = J[:, self._perm]
        return p, np.ascontiguousarray(J)

    def reach(self, q) -> float:
        """Horizontal distance of the tip from the slew axis [m]."""
        p = self.tip_position(q)
        return float(np.hypot(p[0], p[1]))

    def __repr__(self) -> str:
        return f"CraneModel({self.urdf_path.name!r}, joints={self.joint_names})"
