"""Every number of the simulator, in one place, with the paper's values as defaults.

Each concern has its own frozen dataclass (terrain, logs, piles, machine, episode);
``SimConfig`` nests them. Units are in each field's comment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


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
    max_redraws: int = 20  # redraw a discarded pile at most this many times
    capture_resolution: int = 128  # pixels per side of the top-down RGB-D reconstruction
    capture_size: float = 15.0  # side of the reconstruction's square footprint [m]


@dataclass(frozen=True)
class MachineConfig:
    physics_hz: float = 60.0
    control_hz: float = 20.0
    max_joint_speed: float = 1.0  # joint velocity targets clipped to +-1 m/s or rad/s
    solver_iterations: int = 50
    swing_friction: float = 1000.0  # friction torque of each passive swing hinge [N m]
    jaw_speed: float = 0.6  # jaw angular speed at grip = +-1 [rad/s]
    rotator_speed: float = 1.0  # rotator speed at rotate = +-1 [rad/s]
    jaw_friction: float = 0.8  # lateral friction of the jaws and head


@dataclass(frozen=True)
class EpisodeConfig:
    steps: int = 200  # actions per episode (10 s at 20 Hz)
    lift_height_d0: float = 0.25  # lift needed for success at d = 0 [m]
    lift_height_d1: float = 1.1  # lift needed for success at d = 1 [m]
    pile_z_min: float = -0.5  # pile height range at d = 1 [m]
    pile_z_max: float = 1.0


@dataclass(frozen=True)
class SimConfig:
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    log: LogConfig = field(default_factory=LogConfig)
    pile: PileConfig = field(default_factory=PileConfig)
    machine: MachineConfig = field(default_factory=MachineConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
