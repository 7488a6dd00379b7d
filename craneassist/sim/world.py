"""The simulated world: a fixed forwarder with its crane, a pile of logs, a plain step API.

One :class:`World` owns one PyBullet DIRECT client. Each control step (20 Hz) applies the
last :class:`~craneassist.kinematics.types.TipCommand` through the Cartesian resolver as
joint-velocity targets and runs ``physics_hz / control_hz`` physics steps (60 Hz).
The gymnasium environment is a thin layer on this object.

Example::

    with World() as world:
        world.reset()
        world.apply(TipCommand(v_tip=(0.0, 0.0, -0.3), grip=-1.0))
        state = world.step()
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import CraneModel, bundled_urdf
from craneassist.kinematics.resolver import CartesianResolver, ResolverConfig
from craneassist.kinematics.types import TipCommand, as_vector
from craneassist.sim import machine as mach
from craneassist.sim.bullet import import_pybullet
from craneassist.sim.config import SimConfig
from craneassist.sim.grapple import grapple_contacts
from craneassist.sim.logs import create_log
from craneassist.sim.shortcuts import Shortcuts
from craneassist.sim.state import GRAPPLE_POINT, GRASP_DEPTH, WorldState

__all__ = ["World", "WorldState", "make_crane"]

#: A driven joint this close to a limit is at its end stop [rad or m] ...
END_STOP_BAND = 0.005
#: ... which holds this many times the cylinder's force limit.
END_STOP_GAIN = 20.0
#: Rows of the driven joints (a-d, e, f, f) in MachineIndex.state_joints (a-d, g, h, e, f, f).
_DRIVEN_OF_STATE = [0, 1, 2, 3, 6, 7, 8]
#: Position-hold gain of joints (a)-(e) [1/s] and the largest reference lead [rad or m].
HOLD_GAIN = 4.0
HOLD_BAND = 0.05


def make_crane(config: SimConfig) -> tuple[CraneModel, CartesianResolver]:
    """The crane model and the resolver of ``config.crane`` (see :class:`CraneConfig`)."""
    cc, m = config.crane, config.machine
    crane = CraneModel(cc.urdf or bundled_urdf(), cc.roles)
    dt = 1.0 / m.control_hz
    rc = cc.resolver
    if rc is None:
        rc = ResolverConfig(dt=dt, max_joint_speed=m.max_joint_speed)
    elif abs(rc.dt - dt) > 1e-12 or rc.max_joint_speed != m.max_joint_speed:
        raise InvalidInput(
            f"crane.resolver needs dt = 1 / control_hz = {dt} s and max_joint_speed = "
            f"{m.max_joint_speed} (the machine's), got dt = {rc.dt}, "
            f"max_joint_speed = {rc.max_joint_speed}"
        )
    hydraulics = None
    if cc.hydraulics is not None:
        from craneassist.kinematics.hydraulics import HydraulicModel

        if cc.hydraulics == "default":
            if cc.urdf is not None:
                raise InvalidInput(
                    "crane.hydraulics 'default' describes the bundled crane; give the TOML "
                    f"file of the crane in {cc.urdf}"
                )
            hydraulics = HydraulicModel.default()
        else:
            hydraulics = HydraulicModel.from_file(cc.hydraulics, crane)
    return crane, CartesianResolver(crane, cc.solver, rc, hydraulics=hydraulics)


class World:
    """A forwarder crane over a pile of logs in PyBullet, stepped at the control rate.

    Args:
        config: every number of the simulator (:class:`SimConfig`).
        seed: seeds :attr:`rng` (log colours of :meth:`add_logs`); the physics itself is
            deterministic, so the same seed and actions give the same states.
    """

    def __init__(self, config: SimConfig | None = None, seed: int = 0):
        #: the pybullet module this world calls (a benchmark may put a timing proxy here)
        self.bullet = import_pybullet()
        self.config = config if config is not None else SimConfig()
        m = self.config.machine
        ratio = m.physics_hz / m.control_hz
        if not (m.physics_hz > 0 and m.control_hz > 0 and abs(ratio - round(ratio)) < 1e-9):
            raise InvalidInput(
                f"physics_hz ({m.physics_hz}) must be a positive multiple of "
                f"control_hz ({m.control_hz})"
            )
        self.substeps = int(round(ratio))
        self.dt = 1.0 / m.control_hz
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.crane, self.resolver = make_crane(self.config)
        self.client = self.bullet.connect(self.bullet.DIRECT)
        self.crane_id = -1
        self.ground_ids: list[int] = []
        self.log_ids: list[int] = []
        self.joint_index: dict[str, int] = {}
        q0 = (
            self.crane.neutral() if m.start_q is None else self.crane.check_configuration(m.start_q)
        )
        self.start_q = q0
        self.start_tip_xy = self.crane.tip_position(q0)[:2].copy()
        self._state: WorldState | None = None
        self._closed = False
        sc = self.config.shortcuts
        self._shortcuts = None
        if sc.freeze_logs:
            self._shortcuts = Shortcuts(self.bullet, self.client, sc)

    # -- episode ------------------------------------------------------------------------
    def reset(self, pile=None, pile_pose=None, q0=None) -> WorldState:
        """Start afresh: crane at ``q0`` (default: the start configuration), grapple open and
        hanging still, and ``pile`` (a ``piles.Pile``) spawned at ``pile_pose`` =
        (x, y, z, yaw) [m, rad]; no pile gives an empty world on a ground plane at z = 0.
        """
        p, c = self.bullet, self.client
        m = self.config.machine
        q0 = self.start_q if q0 is None else self.crane.check_configuration(q0)
        p.resetSimulation(physicsClientId=c)
        mach.configure_physics(p, c, m)
        plane_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        colour = [*self.config.terrain.colour, 1.0]
        plane_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[40, 40, 0.001], rgbaColor=colour, physicsClientId=c
        )
        # The plane lies under everything: at z = 0, or at a pile's rim if that is lower.
        # With a pile, its apron is the ground out to 16 m; the plane only catches what falls
        # off, below the deepest dip of the patch (relief <= relief_max under the rim).
        plane_z = 0.0
        if pile_pose is not None:
            rim = float(as_vector(pile_pose, 4, "pile_pose")[2])
            plane_z = min(0.0, rim - self.config.terrain.relief_max - 0.1)
        plane = p.createMultiBody(0, plane_col, plane_vis, [0, 0, plane_z], physicsClientId=c)
        p.changeDynamics(
            plane, -1, lateralFriction=self.config.terrain.lateral_friction, physicsClientId=c
        )
        self.ground_ids = [plane]
        self.crane_id, self._idx = mach.load_crane(p, c, self.crane, m)
        self.joint_index = dict(self._idx.names)
        idx = self._idx
        for j, v in zip(idx.crane, q0, strict=True):
            p.resetJointState(self.crane_id, j, float(v), physicsClientId=c)
        lim = [p.getJointInfo(self.crane_id, j, physicsClientId=c)[8:10] for j in idx.driven]
        self._lower = np.array([a for a, _ in lim])
        self._upper = np.array([b for _, b in lim])
        for j in idx.jaws:
            p.resetJointState(self.crane_id, j, float(self._upper[-1]), physicsClientId=c)
        self._swing_limits = tuple(
            float(p.getJointInfo(self.crane_id, j, physicsClientId=c)[9]) for j in idx.swing
        )
        # Hang the grapple plumb: swing angles that undo the boom tip's pitch and roll.
        tip_q = p.getLinkState(self.crane_id, idx.tip, physicsClientId=c)[5]
        v = mach.rotation_matrix(p, tip_q).T @ np.array([0.0, 0.0, 1.0])
        swing = (math.atan2(-v[1], v[2]), math.asin(max(-1.0, min(1.0, v[0]))))
        for j, a in zip(idx.swing, swing, strict=True):
            p.resetJointState(self.crane_id, j, a, physicsClientId=c)
        self._efforts = np.array(mach.drive_forces(p, c, self.crane_id, idx, m))
        self._forces = self._efforts.tolist()
        # what every control step reuses: index lists, end-stop bands, held forces
        self._state_joints = list(idx.state_joints)
        self._driven = list(idx.driven)
        self._link_pair = [idx.tip, idx.rotator]
        self._bounds = np.stack([self._lower, self._upper])  # (2, 7)
        self._limits = {
            "rotator_angle": float(self._upper[4]),
            "rotator_speed": float(m.rotator_speed),
            "swing_angles": self._swing_limits,
            "jaw_opening": float(self._upper[5]),
            "jaw_speed": float(m.jaw_speed),
        }
        self._stop_lo = self._lower + END_STOP_BAND
        self._stop_hi = self._upper - END_STOP_BAND
        self._stop_efforts = self._efforts * END_STOP_GAIN
        self._targets = [0.0] * len(idx.driven)
        self._cmd = np.zeros(len(idx.driven))
        self._ref = np.array([*q0, 0.0])  # (a)-(e)
        mach.set_swing_friction(p, c, self.crane_id, idx, m)
        if m.swing_damping > 0:
            for j in idx.swing:
                p.changeDynamics(self.crane_id, j, jointDamping=m.swing_damping, physicsClientId=c)
        self._drive()
        self._w_empty = mach.empty_weight(p, c, self.crane_id, idx)
        self.log_ids = []
        self.pile = None
        self.t = 0.0
        if pile is not None:
            self._spawn_pile(pile, pile_pose)
        if self._shortcuts is not None:
            self._shortcuts.reset(self.log_ids)
        self._state = None
        return self.state()

    def _spawn_pile(self, pile, pile_pose) -> None:
        from craneassist.sim import piles

        pose = (0.0, 0.0, 0.0, 0.0)
        if pile_pose is not None:
            pose = tuple(as_vector(pile_pose, 4, "pile_pose"))
        x, y, z, yaw = pose
        spawned = piles.spawn_pile(self.bullet, self.client, pile, (x, y, z), yaw, cfg=self.config)
        self.pile = spawned
        self.ground_ids.append(spawned.terrain_id)
        if spawned.apron_id is not None:
            self.ground_ids.append(spawned.apron_id)
        for g in self.ground_ids[1:]:
            self.bullet.setCollisionFilterPair(
                g, self.crane_id, -1, -1, 0, physicsClientId=self.client
            )
        for b in spawned.log_ids:
            self._register_log(int(b))

    def add_logs(self, poses, greys=None) -> list[int]:
        """Add logs at ``poses`` ((n, 7): position [m] + quaternion xyzw) with grey levels
        ``greys`` ((n,) in [0, 1]; default drawn from :attr:`rng`); returns their body ids."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7 or not np.all(np.isfinite(poses)):
            raise InvalidInput(f"poses must be a finite (n, 7) array, got shape {poses.shape}")
        lc = self.config.log
        if greys is None:
            noise = self.rng.standard_normal(len(poses))
            greys = np.clip(lc.grey * (1 + lc.grey_variation * noise), 0, 1)
        greys = np.asarray(greys, dtype=float)
        if greys.shape != (len(poses),):
            raise InvalidInput(f"greys must have shape ({len(poses)},), got {greys.shape}")
        ids = []
        for pose, g in zip(poses, greys, strict=True):
            b = create_log(self.bullet, self.client, pose[:3], pose[3:], float(g), lc)
            self._register_log(b)
            ids.append(b)
        if self._shortcuts is not None:  # a log dropped on a frozen pile must move it
            self._shortcuts.unfreeze()
        self._state = None
        return ids

    def _register_log(self, body: int) -> None:
        p, c = self.bullet, self.client
        # Vehicle-log collisions off: a pile placed across the forwarder is not pushed away.
        p.setCollisionFilterPair(body, self.crane_id, -1, -1, 0, physicsClientId=c)
        self.log_ids.append(body)

    # -- control ------------------------------------------------------------------------
    def apply(self, cmd: TipCommand):
        """Set the joint-velocity targets from ``cmd`` (held until the next ``apply``).

        The tip velocity goes through the resolver (targets within +-max_joint_speed);
        ``rotate`` and ``grip`` scale the rotator and jaw speeds. Returns the resolution.
        """
        if not isinstance(cmd, TipCommand):
            raise InvalidInput(f"apply() needs a TipCommand, got {type(cmd).__name__}")
        if self.crane_id < 0:
            raise InvalidInput("call reset() before apply()")
        m = self.config.machine
        vmax = m.max_joint_speed
        q = np.minimum(np.maximum(self.state().q, self.crane.lower), self.crane.upper)
        res = self.resolver.solve(q, cmd.v_tip)
        qdot = res.qdot  # the resolver keeps |qdot| <= max_joint_speed (make_crane)
        rot = float(min(max(cmd.rotate * m.rotator_speed, -vmax), vmax))
        jaw = float(min(max(-cmd.grip * m.jaw_speed, -vmax), vmax))
        self._cmd = np.array([*qdot.tolist(), rot, jaw, jaw])
        return res

    @property
    def limits(self) -> dict:
        """Scales of the grapple's observations: rotator angle [rad] and speed [rad/s], each swing
        angle [rad], jaw opening [rad] and jaw speed [rad/s] (the joints' limits)."""
        if self.crane_id < 0:
            raise InvalidInput("call reset() before limits: the crane is not loaded yet")
        return dict(self._limits)  # a copy: the env reads it several times a step

    def _driven_positions(self, st: WorldState) -> np.ndarray:
        return self._driven_pos  # a-d, e, f, f as state() last read them

    def _set_targets(self, pos: np.ndarray) -> None:
        """Velocity targets and force limits for the next physics steps."""
        k = len(self._ref)
        targets = self._cmd.copy()
        # Joints (a)-(e) track an integrated reference, so a zero command holds still under
        # load instead of creeping as the velocity constraint leaves residual errors.
        targets[:k] += HOLD_GAIN * (self._ref - pos[:k])
        # Cylinder end stops: PyBullet's limit constraints give way to strong motors (their
        # impulse is capped), so no target may carry a joint past its limit within a step.
        # (np.clip's semantics, without its per-call overhead)
        lo, hi = (self._bounds - pos) / self.dt
        targets = np.minimum(np.maximum(targets, lo), hi)
        self._targets = targets.tolist()
        # At an end stop the stop itself holds: a stiff constraint instead of the cylinder's
        # force limit, so an external load (the grapple pressed on the ground) cannot push a
        # joint through its limit.
        at_stop = (pos <= self._stop_lo) | (pos >= self._stop_hi)
        self._forces = np.where(at_stop, self._stop_efforts, self._efforts).tolist()
        self._drive()

    def _drive(self) -> None:
        self.bullet.setJointMotorControlArray(
            self.crane_id,
            self._driven,
            self.bullet.VELOCITY_CONTROL,
            targetVelocities=self._targets,
            forces=self._forces,
            physicsClientId=self.client,
        )

    def step(self) -> WorldState:
        """One control step: ``substeps`` physics steps at ``physics_hz``; returns the state."""
        if self.crane_id < 0:
            raise InvalidInput("call reset() before step()")
        p, c = self.bullet, self.client
        st = self.state()
        if self._shortcuts is not None:
            self._shortcuts.before_step(self.crane_id, self._idx.grapple_links)
        pos = self._driven_positions(st)
        self._set_targets(pos)
        for _ in range(self.substeps):
            p.stepSimulation(physicsClientId=c)
        # Advance the cylinders' position references (what a closed-loop valve tracks),
        # never more than HOLD_BAND from where the joint really is (no wind-up when stalled).
        ref = self._ref + self._cmd[: len(self._ref)] * self.dt
        k = len(self._ref)
        ref = np.minimum(np.maximum(ref, pos[:k] - HOLD_BAND), pos[:k] + HOLD_BAND)
        self._ref = np.minimum(np.maximum(ref, self._lower[:k]), self._upper[:k])
        self.t += self.dt
        self._state = None
        return self.state()

    # -- observation --------------------------------------------------------------------
    def state(self) -> WorldState:
        """The current :class:`WorldState` (computed once per step, then cached)."""
        if self._state is not None:
            return self._state
        if self.crane_id < 0:
            raise InvalidInput("call reset() before state()")
        p, c, b = self.bullet, self.client, self.crane_id
        js = p.getJointStates(b, self._state_joints, physicsClientId=c)
        pos = np.array([s[0] for s in js])
        vel = np.array([s[1] for s in js])
        self._driven_pos = pos[_DRIVEN_OF_STATE]
        tip_ls, head_ls = p.getLinkStates(
            b, self._link_pair, computeLinkVelocity=1, physicsClientId=c
        )
        m9 = p.getMatrixFromQuaternion(head_ls[5])  # row-major, as mach.rotation_matrix
        R = np.array(m9).reshape(3, 3)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = m9
        hx, hy, hz = head_ls[4]
        gx, gy, gz = GRAPPLE_POINT
        gp = np.array(
            [
                hx + (r00 * gx + r01 * gy + r02 * gz),
                hy + (r10 * gx + r11 * gy + r12 * gz),
                hz + (r20 * gx + r21 * gy + r22 * gz),
            ]
        )
        # velocity of the grapple point: v_com + omega x (gp - com)
        cx, cy, cz = head_ls[0]
        rx, ry, rz = gp[0] - cx, gp[1] - cy, gp[2] - cz
        wx, wy, wz = head_ls[7]
        vx, vy, vz = head_ls[6]
        gv = np.array([vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx])
        fx, fy, fz = js[4][2][:3]
        force = math.sqrt(fx * fx + fy * fy + fz * fz)
        power = float(sum(abs(js[i][3] * js[i][1]) for i in _DRIVEN_OF_STATE))
        load = (force - self._w_empty) / self._w_empty
        if self.log_ids:
            rows = []
            for lb in self.log_ids:
                lp, lq = p.getBasePositionAndOrientation(lb, physicsClientId=c)
                rows.append(lp + lq)
            log_poses = np.array(rows, dtype=float)
        else:
            log_poses = np.empty((0, 7))
        held, head_contact, jaw_contact = self._contacts(log_poses, gp, R)
        self._state = WorldState(
            t=self.t,
            q=pos[:4],
            qdot=vel[:4],
            tip=np.array(tip_ls[4]),
            tip_vel=np.array(tip_ls[6]),
            grapple_pos=gp,
            grapple_vel=gv,
            grapple_yaw=math.atan2(r10, r00),
            grapple_tilt=math.acos(max(-1.0, min(1.0, r22))),
            grasp_point=gp - GRASP_DEPTH * R[:, 2],
            rotator_angle=float(pos[6]),
            rotator_speed=float(vel[6]),
            swing_angles=pos[4:6],
            swing_speeds=vel[4:6],
            jaw_opening=float(0.5 * (pos[7] + pos[8])),
            jaw_speed=float(0.5 * (vel[7] + vel[8])),
            load=float(load),
            log_poses=log_poses,
            logs_in_grapple=held,
            head_contact=head_contact,
            jaw_contact=jaw_contact,
            power=power,
        )
        return self._state

    def _contacts(self, log_poses: np.ndarray, gp: np.ndarray, R: np.ndarray):
        head, jl, jr = self._idx.grapple_links
        return grapple_contacts(
            self.bullet,
            self.client,
            self.crane_id,
            (head, jl, jr),
            self.log_ids,
            self.ground_ids,
            log_poses,
            gp,
            R[:, 2],
            self.config.log.length / 2,
        )

    # -- rendering and lifetime -----------------------------------------------------------
    def render_rgb(
        self,
        eye=(2.0, -7.0, 5.0),
        target=(6.0, 0.0, 1.0),
        size: tuple[int, int] = (320, 240),
        fov: float = 50.0,
    ) -> np.ndarray:
        """The scene seen from ``eye`` looking at ``target`` [m]: (h, w, 3) uint8 RGB."""
        p, c = self.bullet, self.client
        w, h = int(size[0]), int(size[1])
        if w <= 0 or h <= 0:
            raise InvalidInput(f"size must be positive, got {size}")
        view = p.computeViewMatrix(list(eye), list(target), [0, 0, 1], physicsClientId=c)
        proj = p.computeProjectionMatrixFOV(fov, w / h, 0.05, 100.0, physicsClientId=c)
        img = p.getCameraImage(
            w,
            h,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=1,
            lightDirection=[1, -1, 2],
            physicsClientId=c,
        )
        return np.asarray(img[2], dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    def render_png(
        self,
        path: str | Path,
        eye=(2.0, -7.0, 5.0),
        target=(6.0, 0.0, 1.0),
        size: tuple[int, int] = (800, 600),
        fov: float = 50.0,
    ) -> Path:
        """Render the scene (see :meth:`render_rgb`) to a PNG file; returns its path."""
        import imageio.v3 as iio

        rgb = self.render_rgb(eye, target, size, fov)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(path, rgb)
        return path

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if not getattr(self, "_closed", True):
            self._closed = True
            try:
                self.bullet.disconnect(physicsClientId=self.client)
            except Exception:  # already gone (interpreter shutdown)
                pass

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
