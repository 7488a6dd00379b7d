"""What the agent observes and what the env reports: the one owner of their layout.

The observation is a dict: ``"state"``, the scalars named in :attr:`ObservationLayout.scalars`
(the paper's 16, then a variant's extras), and ``"camera"``, the virtual camera's channels
(:attr:`ObservationLayout.camera_shape`, absent for a camera-less variant). The env builds the
scalars with :func:`state_vector`, the servo expert reads them by name
(:meth:`ObservationLayout.index`, :meth:`ObservationLayout.group`), and the network scales them
by :attr:`ObservationLayout.scales`. :data:`INFO_FIELDS` describes every field of the env's
``info`` dict.

A checkpoint records the layout it was trained on as :meth:`ObservationLayout.record`
(``{"channels": [...], "state": n}``); :meth:`ObservationLayout.from_record` reads it back.

An asymmetric critic's privileged inputs (read by the value head only, never by the agent) are
a third key, :data:`PRIVILEGED_KEY`: :func:`privileged_inputs` of the yaw error
(:func:`yaw_error`), added by :class:`craneassist.sim.env.CriticObservation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from craneassist._numpy import clip
from craneassist.errors import InvalidInput, UnknownName
from craneassist.kinematics.types import wrap_half_pi
from craneassist.sim.config import ObservationConfig

#: the observation key of an asymmetric critic's privileged inputs
PRIVILEGED_KEY = "critic"
#: how many privileged inputs :func:`privileged_inputs` gives per state
N_PRIVILEGED = 2


def yaw_error(info: dict) -> float:
    """The grapple's yaw error to the target [rad] from the env's ``info``: target yaw minus
    grapple yaw, unwrapped (what the servo expert turns by and the demonstrations record)."""
    return float(info["target"][3]) - float(info["grapple_yaw"])


def privileged_inputs(yaw_err) -> np.ndarray:
    """An asymmetric critic's privileged inputs, (n, 2) float32: (sin 2e, cos 2e) of each
    state's yaw error e [rad] (:func:`yaw_error`; a log looks the same turned by pi), the
    target the cloning's yaw probe regresses."""
    e = 2.0 * np.asarray(yaw_err, dtype=np.float64).reshape(-1)
    return np.stack([np.sin(e), np.cos(e)], axis=1).astype(np.float32)


#: The paper's 16 scalars in order, with their unit and network input scale.
#: ``rel``: grapple position minus the target position [m]; ``vel``/``speed``: grapple velocity
#: and its norm [m/s]; rotator, swing and jaw terms are divided by their limits (in [-1, 1]);
#: ``load``: (load-cell weight - empty grapple weight) / empty weight. Scales (not learned) keep
#: the network's tanh heads out of saturation: position / 5, velocity and speed / 3, the scaled
#: terms as they are, load / 3.
PAPER_SCALARS: tuple[tuple[str, float], ...] = (
    ("rel_x", 0.2),
    ("rel_y", 0.2),
    ("rel_z", 0.2),
    ("vel_x", 1 / 3),
    ("vel_y", 1 / 3),
    ("vel_z", 1 / 3),
    ("speed", 1 / 3),
    ("rotator_angle", 1.0),
    ("rotator_speed", 1.0),
    ("swing1_angle", 1.0),
    ("swing1_speed", 1.0),
    ("swing2_angle", 1.0),
    ("swing2_speed", 1.0),
    ("jaw_opening", 1.0),
    ("jaw_speed", 1.0),
    ("load", 1 / 3),
)
#: Extra scalars of the ablation variants, already in [-1, 1] (scale 1): the yaw error to the
#: target / (pi / 2) (``+target_angle``), then crane joints (a)-(d) scaled to their range
#: (``+joint_angles``).
TARGET_ANGLE = ("target_angle",)
JOINT_ANGLES = ("joint_a", "joint_b", "joint_c", "joint_d")
#: Consecutive scalars read as one vector.
GROUPS: dict[str, tuple[str, ...]] = {
    "rel": ("rel_x", "rel_y", "rel_z"),
    "vel": ("vel_x", "vel_y", "vel_z"),
    "joints": JOINT_ANGLES,
}
#: The channels :class:`craneassist.vcam.VirtualCamera` renders, in its order.
CAMERA_CHANNELS = ("depth", "grey")
#: Pixels per side of the paper's camera image.
CAMERA_RESOLUTION = 64


@dataclass(frozen=True)
class ObservationLayout:
    """Names, order and scales of the observation's scalars, and the camera's shape.

    Attributes:
        scalars: names of the ``"state"`` entries, in order.
        scales: network input scale of each scalar (same length as ``scalars``).
        channels: camera channels in the observation, a subset of :data:`CAMERA_CHANNELS` in
            its order; empty: no ``"camera"`` key.
        resolution: camera pixels per side.
    """

    scalars: tuple[str, ...]
    scales: tuple[float, ...]
    channels: tuple[str, ...] = CAMERA_CHANNELS
    resolution: int = CAMERA_RESOLUTION

    def __post_init__(self) -> None:
        if len(self.scales) != len(self.scalars):
            raise InvalidInput(f"{len(self.scalars)} scalars but {len(self.scales)} scales")
        if len(set(self.scalars)) != len(self.scalars):
            raise InvalidInput(f"scalar names repeat: {self.scalars}")
        bad = [c for c in self.channels if c not in CAMERA_CHANNELS]
        if bad or list(self.channels) != [c for c in CAMERA_CHANNELS if c in self.channels]:
            raise InvalidInput(
                f"channels must be a subset of {CAMERA_CHANNELS} in that order, got {self.channels}"
            )

    @classmethod
    def from_config(
        cls, obs: ObservationConfig | None = None, resolution: int = CAMERA_RESOLUTION
    ) -> ObservationLayout:
        """The layout of the observation variant ``obs`` (default: the paper's)."""
        obs = obs or ObservationConfig()
        names = [n for n, _ in PAPER_SCALARS]
        scales = [s for _, s in PAPER_SCALARS]
        extra = (TARGET_ANGLE if obs.target_angle else ()) + (
            JOINT_ANGLES if obs.joint_angles else ()
        )
        channels = tuple(c for c, on in zip(CAMERA_CHANNELS, (obs.depth, obs.grey)) if on)
        return cls(
            scalars=tuple(names) + extra,
            scales=tuple(scales) + (1.0,) * len(extra),
            channels=channels,
            resolution=int(resolution),
        )

    @classmethod
    def from_record(cls, record: dict, resolution: int = CAMERA_RESOLUTION) -> ObservationLayout:
        """The layout a checkpoint's record ``{"channels": [...], "state": n}`` describes."""
        n = record.get("state")
        variants = [
            cls.from_config(ObservationConfig(target_angle=t, joint_angles=j), resolution)
            for t in (False, True)
            for j in (False, True)
        ]
        layout = next((v for v in variants if v.n_state == n), None)
        if layout is None:
            sizes = ", ".join(str(k) for k in sorted(v.n_state for v in variants))
            raise InvalidInput(f"no observation layout has {n!r} scalars ({sizes})")
        return cls(layout.scalars, layout.scales, tuple(record.get("channels", ())), resolution)

    @property
    def n_state(self) -> int:
        """Number of scalars."""
        return len(self.scalars)

    @property
    def camera_shape(self) -> tuple[int, int, int] | None:
        """(channels, resolution, resolution) of ``"camera"``, or None without a camera."""
        if not self.channels:
            return None
        return (len(self.channels), self.resolution, self.resolution)

    @property
    def channel_rows(self) -> list[int]:
        """Rows of the rendered (2, res, res) image that make up ``"camera"``."""
        return [CAMERA_CHANNELS.index(c) for c in self.channels]

    def index(self, name: str) -> int:
        """Position of scalar ``name`` in ``"state"``."""
        try:
            return self.scalars.index(name)
        except ValueError:
            raise UnknownName("observation scalar", name, list(self.scalars)) from None

    def group(self, name: str) -> slice:
        """Slice of the consecutive scalars of group ``name`` (:data:`GROUPS`: rel, vel, joints)."""
        if name not in GROUPS:
            raise UnknownName("observation group", name, sorted(GROUPS))
        first = self.index(GROUPS[name][0])
        return slice(first, first + len(GROUPS[name]))

    def record(self) -> dict:
        """What a checkpoint stores and must match: ``{"channels": [...], "state": n}``."""
        return {"channels": list(self.channels), "state": self.n_state}


#: The paper's layout: camera depth + grey (2 x 64 x 64) and the 16 scalars.
PAPER_LAYOUT = ObservationLayout.from_config(ObservationConfig())


def state_vector(
    st,
    target: np.ndarray,
    limits: dict,
    cfg: ObservationConfig,
    joint_range: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The ``"state"`` scalars (float32) in the order of ``ObservationLayout.from_config(cfg)``.

    Args:
        st: the world's state (:class:`craneassist.sim.world.WorldState`).
        target: target grasp pose (x, y, z [m], yaw [rad]).
        limits: the world's observation scales (:attr:`craneassist.sim.world.World.limits`).
        cfg: the observation variant.
        joint_range: crane joints' (lower, upper) limits, needed by ``joint_angles``.
    """
    m = limits
    rel = st.grapple_pos - target[:3]
    vel = st.grapple_vel
    unscaled = np.concatenate([rel, vel, [np.linalg.norm(vel)]])
    scaled = np.array(
        [
            st.rotator_angle / m["rotator_angle"],
            st.rotator_speed / m["rotator_speed"],
            st.swing_angles[0] / m["swing_angles"][0],
            st.swing_speeds[0] / cfg.swing_speed_limit,
            st.swing_angles[1] / m["swing_angles"][1],
            st.swing_speeds[1] / cfg.swing_speed_limit,
            st.jaw_opening / m["jaw_opening"],
            st.jaw_speed / m["jaw_speed"],
        ]
    )
    parts = [
        clip(unscaled, -cfg.clip, cfg.clip),
        clip(scaled, -1.0, 1.0),
        [min(max(st.load, -cfg.clip), cfg.clip)],
    ]
    if cfg.target_angle:
        parts.append([wrap_half_pi(st.grapple_yaw - target[3]) / (math.pi / 2)])
    if cfg.joint_angles:
        if joint_range is None:
            raise InvalidInput("the joint_angles variant needs the crane's joint_range")
        lo, hi = joint_range
        parts.append(clip(2 * (st.q - lo) / (hi - lo) - 1, -1, 1))
    return np.concatenate(parts).astype(np.float32)


@dataclass(frozen=True)
class InfoField:
    """One field of the env's ``info`` dict.

    Attributes:
        shape: array shape, () for a number; None where it varies (``log_poses``: (n, 7)).
        kind: "float", "int" or "bool".
        per_step: changes within an episode (False: fixed at reset).
        recorded: a study recording keeps it at every step
            (:mod:`craneassist.studies.recording`).
        doc: what it is, with its unit.
    """

    shape: tuple[int, ...] | None
    kind: str
    per_step: bool
    recorded: bool
    doc: str


#: Every field of the env's ``info`` after ``reset`` and ``step`` (``is_success`` only on the
#: last step of an episode; ``grasp_pose`` None until stage 3).
INFO_FIELDS: dict[str, InfoField] = {
    "stage": InfoField((), "int", True, True, "grasp-cycle stage 1-3 of the guide reward"),
    "n_grasped": InfoField((), "int", True, True, "logs held"),
    "r_target": InfoField((), "float", True, True, "target reward term (on success only)"),
    "r_guide": InfoField((), "float", True, True, "guide reward term"),
    "r_energy": InfoField((), "float", True, True, "energy reward term (<= 0)"),
    "target": InfoField((4,), "float", False, True, "target grasp pose x, y, z [m], yaw [rad]"),
    "grasp_pose": InfoField(
        (4,), "float", True, False, "grapple x, y, z [m], yaw [rad] when stage 3 began, or None"
    ),
    "grapple_pos": InfoField((3,), "float", True, True, "point between the jaws [m]"),
    "grasp_point": InfoField((3,), "float", True, True, "centre of the closed jaws' hull [m]"),
    "grapple_yaw": InfoField((), "float", True, True, "grapple heading [rad]"),
    "jaw_opening": InfoField((), "float", True, False, "mean jaw angle [rad]"),
    "jaw_open_fraction": InfoField((), "float", True, True, "0 closed .. 1 open"),
    "grapple_vel": InfoField((3,), "float", True, True, "grapple velocity [m/s]"),
    "head_contact": InfoField((), "bool", True, True, "grapple head touches a log or the ground"),
    "log_poses": InfoField(None, "float", True, False, "(n, 7) log positions [m], quaternions"),
    "tip": InfoField((3,), "float", True, True, "crane tip [m]"),
    "lift_required": InfoField((), "float", False, False, "lift needed for success [m]"),
    "difficulty": InfoField((), "float", False, False, "episode difficulty in [0, 1]"),
    "n_logs": InfoField((), "int", False, False, "logs in the pile"),
    "pile_seed": InfoField((), "int", False, False, "the pile's generation seed"),
    "steps": InfoField((), "int", True, False, "steps into the episode"),
    "is_success": InfoField((), "bool", True, False, "the episode ended in success (last step)"),
}
#: The info fields a study recording keeps at every step, in its order.
RECORDED_INFO: tuple[str, ...] = tuple(k for k, f in INFO_FIELDS.items() if f.recorded)
