"""The simulated machine: the bundled crane in PyBullet, its joint drives and its load cell.

Joints (a)-(d), the rotator (e) and the two jaws (f) are hydraulic cylinders modelled as
velocity constraints with force limits (the URDF efforts). The swing hinges (g, h) are
passive: a velocity motor with target 0 and a small force limit is Coulomb friction, and
a viscous torque applied every physics step is the damping that makes a swing decay
without freezing the grapple at a tilt. A joint force/torque sensor on the upper swing
hinge weighs everything below it (swing link, rotator, grapple and its load): the load cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import CraneModel
from craneassist.sim.config import MachineConfig

GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class MachineIndex:
    """PyBullet joint/link indices of the machine (a link's index is its parent joint's)."""

    crane: tuple[int, int, int, int]  # (a)-(d)
    tip: int  # the fixed crane-tip link
    swing: tuple[int, int]  # (g, h)
    rotator: int  # (e); also the grapple head's link index
    jaws: tuple[int, int]  # (f) left, right
    names: dict  # joint name -> index

    @property
    def state_joints(self) -> list[int]:
        """Joints read every control step, in one batched call: a-d, g, h, e, f, f."""
        return [*self.crane, *self.swing, self.rotator, *self.jaws]

    @property
    def driven(self) -> list[int]:
        """Joints driven by velocity motors: a-d, e, f, f."""
        return [*self.crane, self.rotator, *self.jaws]

    @property
    def grapple_links(self) -> tuple[int, int, int]:
        """Links that touch logs: head, left jaw, right jaw."""
        return (self.rotator, *self.jaws)


def configure_physics(p, client: int, machine: MachineConfig | None = None) -> None:
    """Gravity, time step and contact solver of the world (so a pile settles as it will
    stay), and deterministic pair ordering."""
    machine = machine or MachineConfig()
    p.setGravity(0, 0, -GRAVITY, physicsClientId=client)
    p.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / machine.physics_hz,
        numSolverIterations=machine.solver_iterations,
        solverResidualThreshold=machine.solver_residual,
        enableConeFriction=int(machine.cone_friction),
        numSubSteps=0,
        deterministicOverlappingPairs=1,
        physicsClientId=client,
    )


def load_crane(p, client: int, crane: CraneModel, cfg: MachineConfig) -> tuple[int, MachineIndex]:
    """Load the crane URDF into ``client`` with its base fixed; returns (body id, indices).

    Sets the drives' force limits, the jaws' friction, the swing hinges' friction motors and
    the load-cell sensor. Joint positions are left at zero (see :func:`reset_joints`).
    """
    body = p.loadURDF(
        str(crane.urdf_path),
        useFixedBase=True,
        flags=p.URDF_USE_INERTIA_FROM_FILE,
        physicsClientId=client,
    )
    names = {
        p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
        for j in range(p.getNumJoints(body, physicsClientId=client))
    }
    roles = crane.roles
    try:
        idx = MachineIndex(
            crane=tuple(names[n] for n in roles.crane),
            tip=names[_joint_of_link(p, client, body, roles.tip_frame)],
            swing=tuple(names[n] for n in roles.swing),
            rotator=names[roles.rotator],
            jaws=tuple(names[n] for n in roles.jaws),
            names=names,
        )
    except KeyError as exc:
        raise InvalidInput(f"crane URDF lacks joint {exc}; its joints are {sorted(names)}") from exc
    # URDF links start with the default damping 0.04 (a drag on everything); the cylinders
    # and hinges carry their own friction, so remove it.
    for j in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    for j in idx.grapple_links:
        p.changeDynamics(body, j, lateralFriction=cfg.jaw_friction, physicsClientId=client)
    # Make the URDF limits hard constraints (PyBullet does not enforce them by default).
    for j in [*idx.driven, *idx.swing]:
        info = p.getJointInfo(body, j, physicsClientId=client)
        p.changeDynamics(
            body, j, jointLowerLimit=info[8], jointUpperLimit=info[9], physicsClientId=client
        )
    p.enableJointForceTorqueSensor(body, idx.swing[0], True, physicsClientId=client)
    # Vehicle-crane collisions off: the forwarder (base, -1) never touches its crane.
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        p.setCollisionFilterPair(body, body, -1, j, 0, physicsClientId=client)
    return body, idx


def _joint_of_link(p, client: int, body: int, link: str) -> str:
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        if info[12].decode() == link:
            return info[1].decode()
    raise InvalidInput(f"crane URDF has no link {link!r}")


def drive_forces(p, client: int, body: int, idx: MachineIndex, cfg: MachineConfig) -> list[float]:
    """Force limits of the driven joints [N or N m]: URDF efforts, jaws per ``cfg``."""
    forces = [p.getJointInfo(body, j, physicsClientId=client)[10] for j in idx.driven]
    forces[-2:] = [cfg.jaw_force, cfg.jaw_force]
    return forces


def set_swing_friction(p, client: int, body: int, idx: MachineIndex, cfg: MachineConfig) -> None:
    """Coulomb friction of the passive swing hinges: a zero-velocity motor with a small force."""
    p.setJointMotorControlArray(
        body,
        list(idx.swing),
        p.VELOCITY_CONTROL,
        targetVelocities=[0.0, 0.0],
        forces=[cfg.swing_friction, cfg.swing_friction],
        physicsClientId=client,
    )


def empty_weight(p, client: int, body: int, idx: MachineIndex) -> float:
    """Weight hanging from the load cell with nothing in the grapple [N]."""
    n = p.getNumJoints(body, physicsClientId=client)
    parent = {j: p.getJointInfo(body, j, physicsClientId=client)[16] for j in range(n)}

    def hangs(j: int) -> bool:
        while j != -1 and j != idx.swing[0]:
            j = parent[j]
        return j == idx.swing[0]

    below = [j for j in range(n) if hangs(j)]
    mass = sum(p.getDynamicsInfo(body, j, physicsClientId=client)[0] for j in below)
    return mass * GRAVITY


def rotation_matrix(p, quat) -> np.ndarray:
    """3x3 rotation matrix of a PyBullet quaternion (x, y, z, w)."""
    return np.asarray(p.getMatrixFromQuaternion(quat), dtype=float).reshape(3, 3)
