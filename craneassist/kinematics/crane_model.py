"""The crane's kinematics: a Pinocchio model of joints (a)-(d) and the crane tip."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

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
        if not np.all(np.isfinite(self.lower) & np.isfinite(self.upper) & (self.upper > self.lower)):
            raise InvalidInput(f"crane joints need finite limits with lower < upper: {self.lower}, {self.upper}")
        self._identity = bool(np.array_equal(self._perm, np.arange(4)))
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
                self.joint_names[i], float(q[i]), float(self.lower[i]), float(self.upper[i]), tolerance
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
