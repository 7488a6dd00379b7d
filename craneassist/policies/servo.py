"""The servo expert: a memoryless teacher that a network with the paper's inputs can copy.

The scripted expert (:mod:`craneassist.policies.scripted`) steers the pendulum along arcs
about the slew axis and keeps a phase in memory: it needs the crane's slew angle and its own
history, which the learned agent never sees, so a clone of it is confused about what to do
(docs/training.md). This teacher's command is a function of the agent's own observation
(the 16 scalars) and of one more number, the grapple's yaw error to the target log, which
the agent reads from its camera (the logs' orientation in the image). Nothing else is
privileged and nothing is remembered, so the imitation target is realisable and every state
the learner visits (DAgger) has one consistent label.

The phase is read from the state:

- jaws closing (jaw speed < 0): keep closing; jaws stalled part-open (on logs) or a load in
  the rotator: lift and keep squeezing; jaws shut on nothing: open and go back up;
- jaws open: servo the grapple above the target (straight line, braking profile, velocity
  damping), turn the rotator to the log's yaw once within 2 m of it (where the camera shows
  the target log; far away the yaw label would be a guess from a few pixels, and a teacher
  that aligns early makes "near the target" look like "aligned" to the learner: 97 % against
  95 % success on 100 d=1 episodes, and a clone that cannot hover misaligned), and when the
  grapple is above the target, aligned, open and calm, go down a funnel (the tolerances widen
  as it gets lower); close
  once at the target depth or resting on the logs (it stopped sinking, or the load cell
  reads the logs carrying it);
- optionally (``abort_open`` > 0, off by default): a close begun far beside or above the target,
  the jaws still wide and nothing in the load cell, is labelled "open again and approach". The
  teacher itself never begins one; the label is for the learner's own states under DAgger
  (it relabels about 0.02 % of them and changed nothing measurable, docs/training.md);
- optionally (``rest_xy_tolerance``, off by default): a grapple resting on the logs a little
  beside the funnel closes, so the label just outside the funnel's bottom edge is the same as
  just inside it, where a clone that averages a rise and a press-down otherwise stops with
  every output near zero (docs/training.md).

:data:`PRESETS` are the settings training uses (:func:`make_servo`); ``load("servo")`` is the
``"press"`` preset (:func:`teacher`); the training recipe's privileged teacher is the ``"edge"``
preset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput, UnknownName
from craneassist.kinematics.types import TipCommand, wrap_half_pi
from craneassist.policies.base import Policy
from craneassist.policies.scripted import aligning_turn
from craneassist.sim.observation import PAPER_LAYOUT, yaw_error

# where the teacher reads the paper's 16 scalars (the first 16 of every variant)
REL, VEL = PAPER_LAYOUT.group("rel"), PAPER_LAYOUT.group("vel")
ROTATOR, JAW = PAPER_LAYOUT.index("rotator_angle"), PAPER_LAYOUT.index("jaw_opening")
JAW_SPEED, LOAD = PAPER_LAYOUT.index("jaw_speed"), PAPER_LAYOUT.index("load")
N_SCALARS = PAPER_LAYOUT.n_state


@dataclass(frozen=True)
class ServoConfig:
    """Gains and thresholds (SI units; open fractions and the load in observation units)."""

    grasp_offset: float = 0.8  # the grasp point hangs this far below the grapple's origin [m]
    speed: float = 4.0  # largest horizontal speed asked for [m/s]
    accel: float = 2.0  # braking deceleration of the speed profile [m/s^2]
    gain: float = 1.5  # position gain near the goal [1/s]
    damping: float = 0.6  # tip command += damping * (wanted - grapple velocity)
    vertical_speed: float = 1.5  # [m/s]
    vertical_gain: float = 2.5  # [1/s]
    hover: float = 0.45  # approach height of the grasp point above the target [m] ...
    hover_far: float = 0.6  # ... plus this much when 2 m or more away [m]
    xy_tolerance: float = 0.15  # descend within this horizontal error at hover height [m] ...
    xy_tolerance_low: float = 0.3  # ... widening to this at the bottom [m]
    yaw_tolerance: float = 0.08  # [rad] at hover height ...
    yaw_tolerance_low: float = 0.2  # ... at the bottom [rad]
    calm_speed: float = 0.3  # and the grapple moving slower than this [m/s]
    open_fraction: float = 0.85  # and the jaws at least this open
    descend_speed: float = 0.8  # [m/s]
    descend_min_speed: float = 0.25  # [m/s]
    descend_gain: float = 2.0  # [1/s]
    close_depth: float = 0.05  # close this far above the target's centre [m] ...
    rest_height: float = 0.35  # ... or below this height when the grapple stops sinking
    rest_speed: float = 0.08  # (sinking slower than this [m/s]) ...
    rest_load: float = -0.15  # ... or the load cell reads the logs carrying the grapple
    close_push: float = 0.3  # descent speed while closing above the target depth [m/s] ...
    push_open: float = 0.6  # ... while the jaws are at least this open
    lifting_height: float = 0.5  # closing this high up: squeezing while lifting, keep lifting [m]
    jaw_moving: float = 0.3  # jaw speed (observation units) that counts as moving
    shut: float = 0.03  # open fraction below which the jaws are shut
    empty_height: float = 0.8  # shut and this high with no load: nothing held, open again [m]
    held_load: float = 0.15  # load above which logs hang in the grapple
    lift_speed: float = 1.5  # [m/s]
    reopen_speed: float = 0.3  # rise while the jaws open again [m/s]
    rotate_gain: float = 3.0  # rotator command per rad of yaw error ...
    rotate_near: float = 2.0  # ... only within this horizontal distance (0: everywhere) [m],
    rotate_ramp: float = 0.5  # ... ramping in over this distance (the camera sees the target) [m]
    rotator_limit: float = math.pi  # [rad]
    rotator_margin: float = 0.25  # [rad]
    # a close begun in the wrong place (jaws still wider than abort_open, no load, and the grapple
    # farther than abort_h from the target or higher than abort_dz): open again and re-approach.
    # The teacher never begins one; the label is for the learner's states (DAgger). 0: off
    abort_open: float = 0.0
    abort_h: float = 0.4  # [m]
    abort_dz: float = 0.45  # grasp point above the target [m]
    # below rest_height, stopped sinking, aligned within the yaw tolerance and the jaws open:
    # close within this horizontal distance of the target even outside the funnel's xy
    # tolerance (a grapple jammed against a neighbouring log no longer reaches the funnel).
    # 0: off, only the funnel's xy tolerance
    rest_xy_tolerance: float = 0.0


def config_from_json(text: str = "") -> ServoConfig:
    """A :class:`ServoConfig` with the fields of the JSON object ``text`` ("" : the default),
    e.g. ``'{"yaw_tolerance": 0.35}'``; a malformed object or unknown field is refused."""
    import json
    from dataclasses import fields

    if not text:
        return ServoConfig()
    try:
        kw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"expert_config must be a JSON object, got {text!r} ({exc})") from exc
    names = {f.name for f in fields(ServoConfig)}
    if not isinstance(kw, dict) or set(kw) - names:
        bad = sorted(set(kw) - names) if isinstance(kw, dict) else [str(kw)]
        raise UnknownName("ServoConfig field", bad[0], sorted(names))
    return ServoConfig(**{k: float(v) for k, v in kw.items()})


#: the phases of :func:`servo_command`, in the order ``craneassist train`` numbers them
PHASES = ("approach", "descend", "close", "lift", "reopen")


def rotator_turn(
    yaw_err: float, rotator: float, limit: float = math.pi, margin: float = 0.25
) -> float:
    """The smallest turn yaw_err + k pi [rad] that keeps the rotator within +-(limit - margin)."""
    return aligning_turn(yaw_err, (rotator,), limit - margin)


def servo_command(
    state: np.ndarray, yaw_err: float, c: ServoConfig = ServoConfig()
) -> tuple[np.ndarray, float, float, str]:
    """The teacher's law: (tip velocity (3,) [m/s], rotate, grip, phase name) from the 16
    observed scalars and the yaw error [rad] (target yaw - grapple yaw)."""
    s = np.asarray(state, dtype=float)
    rel, vel = s[REL], s[VEL]
    open_frac, jaw_speed, load = float(s[JAW]), float(s[JAW_SPEED]), float(s[LOAD])
    rotator = float(s[ROTATOR]) * c.rotator_limit
    h = float(math.hypot(rel[0], rel[1]))
    dz = float(rel[2]) - c.grasp_offset  # grasp point above the target [m]
    turn = rotator_turn(yaw_err, rotator, c.rotator_limit, c.rotator_margin)
    err = abs(wrap_half_pi(yaw_err))
    # the descent funnel at this height: its tolerances widen from hover height to the target
    low = float(np.clip(1.0 - dz / c.hover, 0.0, 1.0))  # 0 at hover height, 1 at the target
    xy_tol = c.xy_tolerance + low * (c.xy_tolerance_low - c.xy_tolerance)
    yaw_tol = c.yaw_tolerance + low * (c.yaw_tolerance_low - c.yaw_tolerance)

    def hold() -> np.ndarray:  # keep the tip over the grapple, damp its swing
        return -c.damping * vel[:2]

    def servo() -> np.ndarray:
        if h < 1e-9:
            want = np.zeros(2)
        else:
            want = -rel[:2] * (min(c.speed, math.sqrt(2 * c.accel * h), c.gain * h) / h)
        return want + c.damping * (want - vel[:2])

    v = np.zeros(3)
    rotate, grip = 0.0, -1.0
    closing = jaw_speed < -c.jaw_moving
    opening = jaw_speed > c.jaw_moving
    misplaced = (
        c.abort_open > 0.0
        and open_frac > c.abort_open
        and load < c.held_load
        and (h > c.abort_h or dz > c.abort_dz)
    )
    if closing:
        phase = "approach" if misplaced else "close"
    elif open_frac < c.shut:
        # shut: logs may still sit in the closed jaws; lift, and open again only once it is
        # clear of the pile with nothing in the load cell
        phase = "lift" if (dz < c.empty_height or load > c.held_load) else "reopen"
    elif open_frac < c.open_fraction:
        # stalled part-open: on the logs (or, misplaced, a close that should not have begun)
        phase = "reopen" if opening else ("approach" if misplaced else "lift")
    else:
        calm = float(np.linalg.norm(vel[:2])) < c.calm_speed
        resting = dz < c.rest_height and (vel[2] > -c.rest_speed or load < c.rest_load)
        if h < xy_tol and err < yaw_tol and (calm or low > 0.0):
            phase = "close" if (dz < c.close_depth or resting) else "descend"
        elif resting and h < c.rest_xy_tolerance and err < yaw_tol:
            phase = "close"
        else:
            phase = "approach"
    gate = 1.0
    if c.rotate_near > 0.0:
        gate = float(np.clip((c.rotate_near - h) / c.rotate_ramp, 0.0, 1.0))
    if phase == "approach":
        v[:2] = servo()
        dz_goal = c.hover + c.hover_far * min(1.0, h / 2.0)
        v[2] = float(np.clip(c.vertical_gain * (dz_goal - dz), -c.vertical_speed, c.vertical_speed))
        rotate = gate * float(np.clip(c.rotate_gain * turn, -1.0, 1.0))
    elif phase == "descend":
        v[:2] = servo()
        v[2] = -float(
            np.clip(
                c.descend_gain * (dz - c.close_depth) + c.descend_min_speed,
                c.descend_min_speed,
                c.descend_speed,
            )
        )
        rotate = float(np.clip(c.rotate_gain * turn, -1.0, 1.0))
    elif phase == "close":
        if dz > c.lifting_height:
            v[:2] = hold()
            v[2] = c.lift_speed  # squeezing tighter on the way up: keep lifting
        else:
            v[:2] = servo()  # stay over the target while the logs push the jaws about
        if dz <= c.lifting_height and dz > c.close_depth and open_frac > c.push_open:
            # the jaws' tips on neighbouring logs: press on while they are still wide
            v[2] = -c.close_push
        grip = 1.0
    elif phase == "lift":
        v[:2] = hold()
        v[2] = c.lift_speed
        grip = 1.0
    else:  # reopen: go up while the jaws open
        v[:2] = hold()
        v[2] = c.reopen_speed
        grip = -1.0
    return v, rotate, grip, phase


class ServoExpert(Policy):
    """Memoryless teacher; reads the 16 scalars from ``obs`` and the yaw error from ``info``.

    Args:
        config: gains and thresholds (:class:`ServoConfig`).
        tip_speed: the tip speed a full-scale action means [m/s] (default: the env's).
    """

    def __init__(self, config: ServoConfig | None = None, tip_speed: float | None = None):
        from craneassist.sim.config import EnvConfig

        self.config = config or ServoConfig()
        self.tip_speed = float(EnvConfig().tip_speed if tip_speed is None else tip_speed)
        self.phase = "approach"

    def reset(self) -> None:
        self.phase = "approach"

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        if info is None or "target" not in info or "grapple_yaw" not in info:
            raise InvalidInput("the servo expert needs the env's info (target yaw, grapple yaw)")
        state = obs["state"] if isinstance(obs, dict) else obs
        state = np.asarray(state, dtype=float)
        if state.ndim != 1 or state.shape[0] < N_SCALARS:
            raise InvalidInput(
                f"the servo expert needs the {N_SCALARS} observed scalars, got shape {state.shape}"
            )
        yaw_err = yaw_error(info)
        v, rotate, grip, self.phase = servo_command(state, yaw_err, self.config)
        peak = float(np.max(np.abs(v)))
        if peak > self.tip_speed:
            v *= self.tip_speed / peak
        return TipCommand(v_tip=v, rotate=rotate, grip=grip)


#: the yaw funnel loosened (0.35 rad at hover height, 0.5 rad at the bottom, against 0.08 and
#: 0.2): descending does not hinge on a yaw error that a network reads from its camera badly
LOOSE_YAW = {"yaw_tolerance": 0.35, "yaw_tolerance_low": 0.5}
#: a faster descent (2 m/s, never below 0.6 m/s, gain 4 /s, against 0.8, 0.25 and 2): the time
#: saved goes to a second try
FAST_DESCENT = {"descend_speed": 2.0, "descend_min_speed": 0.6, "descend_gain": 4.0}
#: while closing above the target depth, press down at 1 m/s until the jaws are 0.3 open
#: (against 0.3 m/s until 0.6): a jaw tip resting on a neighbouring log slides off it and the
#: grapple sinks onto the target instead of shutting above it
PRESS_CLOSE = {"close_push": 1.0, "push_open": 0.3}
#: at the funnel's bottom edge: close when resting on the logs within 0.4 m of the target
#: (against: close only inside the funnel, rise back to hover outside it): the labels have no
#: jump there for a clone to average into standing still
FUNNEL_EDGE = {"rest_xy_tolerance": 0.4}

#: The servo expert's presets for training configuration: name -> the :class:`ServoConfig`
#: fields it sets (each preset adds to the one before it).
#:
#: - ``"base"``: the defaults (:class:`ServoConfig`);
#: - ``"loose"``: + :data:`LOOSE_YAW`, the loosened yaw funnel;
#: - ``"fast"``: + :data:`FAST_DESCENT`, the faster descent;
#: - ``"press"``: + :data:`PRESS_CLOSE`, pressing down while the jaws close; registered as
#:   ``load("servo")``;
#: - ``"edge"``: + :data:`FUNNEL_EDGE`, the funnel's edge without a jump in the labels; the
#:   privileged teacher of the training recipe (``configs/recipe.json``).
PRESETS: dict[str, dict[str, float]] = {
    "base": {},
    "loose": {**LOOSE_YAW},
    "fast": {**LOOSE_YAW, **FAST_DESCENT},
    "press": {**LOOSE_YAW, **FAST_DESCENT, **PRESS_CLOSE},
    "edge": {**LOOSE_YAW, **FAST_DESCENT, **PRESS_CLOSE, **FUNNEL_EDGE},
}


def make_servo(
    preset: str, config: ServoConfig | None = None, tip_speed: float | None = None
) -> ServoExpert:
    """The servo expert with preset ``preset`` of :data:`PRESETS` ("base", "loose", "fast",
    "press", "edge") set over ``config`` (default :class:`ServoConfig`; its other fields are kept).

    Raises:
        UnknownName: no such preset.
    """
    from dataclasses import replace

    if preset not in PRESETS:
        raise UnknownName("servo preset", preset, list(PRESETS))
    return ServoExpert(replace(config or ServoConfig(), **PRESETS[preset]), tip_speed)


def teacher(config: ServoConfig | None = None, tip_speed: float | None = None) -> ServoExpert:
    """``load("servo")``: the privileged teacher of the training recipe, the "press" preset."""
    return make_servo("press", config, tip_speed)
