"""Every number of the simulator, in one place, with the paper's values as defaults.

Each concern has its own frozen dataclass (terrain, logs, piles, machine, crane, physics shortcuts, episode);
``SimConfig`` nests them. Units are in each field's comment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from craneassist.kinematics.crane_model import JointRoles
from craneassist.kinematics.resolver import DEFAULT_SOLVER, ResolverConfig


@dataclass(frozen=True)
class TerrainConfig:
    size: float = 5.0  # side of the square terrain patch under a pile [m]
    grid: int = 16  # heightfield samples per side (cost grows fast with it; see bench sim)
    relief_min: float = 0.2  # smallest elevation difference (max - min) of a patch [m]
    relief_max: float = 0.8  # largest elevation difference of a patch [m]
    relief_mean: float = 0.4  # mean elevation difference [m]
    octaves: int = 2  # Perlin octaves
    base_cells: int = 2  # Perlin lattice cells per side of the patch at the lowest octave
    colour: tuple[float, float, float] = (0.55, 0.85, 0.35)  # one uniform bright ground colour
    lateral_friction: float = 0.8
    # Bullet rounds the logs' box corners by its collision margin, so the two-cuboid log
    # rolls like a cylinder; an octagonal prism of radius r = 0.1 m tips only above 22.5 deg.
    # Ground rolling friction restores that: Bullet combines it as rolling * log friction,
    # 0.05 * 0.8 = 0.04 m ~ r tan(22.5 deg) [m].
    rolling_friction: float = 0.05
    border: float = 1.0  # the relief fades to 0 (the rim height) over this outer band [m]
    apron_half: float = 16.0  # flat ground around the patch out to this from its centre [m]
    apron_thickness: float = 0.5  # depth of the apron boxes below the rim [m]


@dataclass(frozen=True)
class LogConfig:
    length: float = 3.5  # [m]
    thickness: float = math.sqrt(2) / 10  # side of each of the two square cuboids [m]
    mass: float = 112.0  # [kg]
    grey: float = 0.5  # mean grey level in [0, 1]
    grey_variation: float = 0.10  # relative std of a log's grey level (10 %)
    lateral_friction: float = 0.8  # log-log, log-ground and log-jaw friction


@dataclass(frozen=True)
class PileConfig:
    min_logs: int = 2
    max_logs: int = 5
    offset_std: float = 0.5  # horizontal displacement of each log ~ N(0, 0.5 m)
    yaw_std: float = 0.25  # yaw of each log ~ N(0, 0.25 rad)
    drop_gap: float = 0.25  # vertical gap between stacked logs at the drop [m]
    settle_time: float = 10.0  # a pile must settle within this [s]
    settle_speed: float = 5e-3  # mean log speed below which a pile counts as settled [m/s]
    settle_hold: float = 0.5  # the mean speed must stay below settle_speed this long [s]
    # After settling, the pile is spawned into a fresh client (as the world does) and must
    # stay still there for verify_time: the mean log speed averaged over it below
    # settle_speed and no log drifting more than verify_drift. 0 skips the check.
    verify_time: float = 10.0  # [s]
    verify_drift: float = 0.05  # [m]
    max_redraws: int = 20  # redraw a discarded pile at most this many times
    capture_resolution: int = 128  # pixels per side of the top-down RGB-D reconstruction
    capture_size: float = 15.0  # side of the reconstruction's square footprint [m]


@dataclass(frozen=True)
class MachineConfig:
    physics_hz: float = 60.0
    control_hz: float = 20.0
    max_joint_speed: float = 1.0  # joint velocity targets clipped to +-1 m/s or rad/s
    solver_iterations: int = 50  # most iterations of the contact solver per physics step
    # The solver stops before its last iteration once every constraint's velocity error is
    # below this [m/s] (PyBullet's default).
    solver_residual: float = 1e-7
    # Bullet's implicit friction cone (True, PyBullet's default) or the pyramid of two
    # friction directions (False: up to sqrt(2) more friction diagonally, cheaper to solve).
    cone_friction: bool = True
    swing_friction: float = 50.0  # Coulomb friction torque of each passive swing hinge [N m]
    jaw_speed: float = 1.0  # jaw angular speed at grip = +-1 [rad/s]
    rotator_speed: float = 1.0  # rotator speed at rotate = +-1 [rad/s]
    jaw_friction: float = 0.8  # lateral friction of the jaws and head
    jaw_force: float = 20000.0  # torque limit of each jaw's cylinder [N m] (20 kNm holds 5 logs)
    swing_damping: float = 200.0  # viscous damping of each swing hinge [N m s/rad]
    start_q: tuple[float, float, float, float] | None = (
        None  # crane start (a-d); None: crane.neutral()
    )


@dataclass(frozen=True)
class CraneConfig:
    """The crane the world loads and the resolver that turns tip commands into its joint speeds.

    ``resolver`` None is ``ResolverConfig(dt=1 / control_hz, max_joint_speed=max_joint_speed)``
    of the :class:`MachineConfig`; a given one must have that control period and joint speed
    bound (the world relies on its ``|qdot| <= max_joint_speed`` guarantee).

    ``hydraulics`` runs the crane under a hydraulic model (cylinder speeds through their lever
    arms and the pump's shared flow, :class:`craneassist.kinematics.HydraulicModel`):
    ``"default"`` for the bundled crane's, or the path of a TOML file (docs/hydraulics.md);
    None: joint speed limits only.
    """

    urdf: str | None = None  # crane URDF path; None: the bundled crane (kinematics.bundled_urdf)
    roles: JointRoles = field(default_factory=JointRoles)  # which URDF joints play (a)-(h)
    solver: str = DEFAULT_SOLVER  # resolver backend: "analytic" or a qpsolvers name
    resolver: ResolverConfig | None = None  # weights, damping, tolerances (see above)
    hydraulics: str | None = None  # "default", a TOML path, or None (see above)


@dataclass(frozen=True)
class ShortcutConfig:
    """Cheaper physics that changes the simulated world slightly; off by default.

    ``freeze_logs``: the logs of a pile spawned at reset sleep (PyBullet deactivation: no
    contacts with the terrain computed, no motion) until a grapple link comes within
    ``freeze_clearance`` of one of them; then they wake for the rest of the episode (PyBullet
    also wakes a sleeping log that something awake touches). A spawned pile is verified still,
    so this drops only its sub-millimetre creep and the log-terrain contacts that cost most of
    a physics step while the grapple is away. Measured with the scripted expert on the 80 piles
    of the bundled libraries: an env step about 13 % cheaper, success 71 against 73.
    """

    freeze_logs: bool = False
    freeze_clearance: float = 0.5  # [m]


@dataclass(frozen=True)
class EpisodeConfig:
    steps: int = 200  # actions per episode (10 s at 20 Hz)
    lift_height_d0: float = 0.25  # lift needed for success at d = 0 [m]
    lift_height_d1: float = 1.1  # lift needed for success at d = 1 [m]
    pile_z_min: float = -0.5  # pile height range at d = 1 [m]
    pile_z_max: float = 1.0
    # d = 1 pile centres: on either side of the vehicle (along x, slew axis at the origin),
    # at a horizontal radius in [min, max] from the slew axis, within +-sector of the +-y axis.
    pile_radius_min: float = 3.5  # [m]
    pile_radius_max: float = 7.5  # [m] (reach 8 m)
    pile_sector_half: float = math.radians(60.0)  # [rad]


@dataclass(frozen=True)
class SimConfig:
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    log: LogConfig = field(default_factory=LogConfig)
    pile: PileConfig = field(default_factory=PileConfig)
    machine: MachineConfig = field(default_factory=MachineConfig)
    crane: CraneConfig = field(default_factory=CraneConfig)
    shortcuts: ShortcutConfig = field(default_factory=ShortcutConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)


@dataclass(frozen=True)
class RewardConfig:
    """r = r_target + r_guide + r_energy (paper, sec. 2.5)."""

    grasp_weight: float = 25.0  # r_target = 25 G(x_grasp; 0.5 m) + 1.12 N_logs, on success only
    grasp_sigma: float = 0.5  # [m]
    per_log: float = 1.12  # reward per log held at success
    tilt_sigma: float = 0.2  # r_guide = r_stage G(tilt; 0.2) / N_steps [rad]
    approach_sigma: float = 1.0  # stage 1: proximity G(distance to the grasp point; sigma) [m]
    yaw_sigma: float = 0.3  # stage 1: alignment G(yaw error; sigma) [rad]
    stage2_radius: float = 0.35  # stage 2 starts within this of the grasp point [m]
    energy_weight: float = 2e-7  # r_energy = -w * summed actuator power [W] per step


@dataclass(frozen=True)
class ObservationConfig:
    """Which observations the agent gets: the paper's by default; flags make the ablations."""

    depth: bool = True  # camera channel 0 (the "-depth" ablation sets False)
    grey: bool = True  # camera channel 1 ("-grey")
    target_angle: bool = False  # append the yaw error to the target ("+target_angle")
    joint_angles: bool = False  # append crane joints a-d scaled to [-1, 1] ("+joint_angles")
    clip: float = 10.0  # unscaled scalars are clipped to [-clip, clip]
    swing_speed_limit: float = 3.0  # swing speed that maps to 1 [rad/s]

    @classmethod
    def variant(cls, name: str) -> ObservationConfig:
        """The paper's ablation variants by name: "", "+target_angle", "+joint_angles",
        "-depth", "-grey", "-cameras+target_angle"."""
        table = {
            "": {},
            "paper": {},
            "+target_angle": {"target_angle": True},
            "+joint_angles": {"joint_angles": True},
            "-depth": {"depth": False},
            "-grey": {"grey": False},
            "-cameras+target_angle": {"depth": False, "grey": False, "target_angle": True},
        }
        if name not in table:
            from craneassist.errors import UnknownName

            raise UnknownName("observation variant", name, [k for k in table if k])
        return cls(**table[name])


@dataclass(frozen=True)
class EnvConfig:
    """The grasping environment: the simulator, the episode, the reward and the observation."""

    sim: SimConfig = field(default_factory=SimConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    tip_speed: float = 4.0  # crane-tip speed of a full-scale action [m/s]
    pile_library: str | None = None  # None: a fresh pile per reset; "train"/"eval"/path: sample it
    difficulty: float = 1.0  # used when reset() gets no difficulty option
