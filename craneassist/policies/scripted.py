"""The scripted expert: a privileged grasp sequence through the same TipCommand path.

It reads the target pose and the grapple's state from the env's ``info`` (privileged: the
learned agent never sees the target yaw) and runs four phases. Each command is computed
from the current state; the only memory is the phase itself and two stall counters, so it
can also label states another policy visits (DAgger):

1. approach: move the grasp point to a hover point above the target along a path in
   cylindrical coordinates about the slew axis (slew angle, radius, height: the crane
   swings round instead of cutting across the vehicle), with a braking speed profile
   and swing damping; open the grapple; turn the rotator so that the grapple keeps the
   target yaw in the world as the crane slews (a log looks the same turned by pi; of the
   two headings it takes the one that keeps the rotator inside its range);
2. descend: keep the horizontal servo and go down until the grasp point reaches the
   target height, the grapple head touches a log, or the grapple stops sinking;
3. close: hold still and close until the jaws stall on the logs or shut;
4. lift: raise the tip and keep squeezing; if it comes up empty, open and start again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand, wrap_half_pi, wrap_pi
from craneassist.policies.base import Policy

PHASES = ("approach", "descend", "close", "lift")


@dataclass(frozen=True)
class ScriptedConfig:
    """Gains and thresholds of the expert (SI units)."""

    speed: float = 5.0  # largest horizontal speed of the grapple it asks for [m/s]
    slew_rate: float = 0.8  # largest slew rate it asks for (joints clip at 1 rad/s) [rad/s]
    accel: float = 3.0  # braking deceleration of the horizontal speed profile [m/s^2]
    gain: float = 1.8  # horizontal position gain near the goal [1/s]
    # The grapple is a pendulum: period ~2.2 s at 20 Hz, i.e. omega^2 = g / L with L = 1.2 m
    # below the tip. The expert steers the pendulum's bob (the point L below the tip on the
    # grapple's axis): wanted bob acceleration a = velocity_gain * (v_profile - v_bob),
    # at most max_accel; the tip must then lead the bob by a / omega^2, and it tracks that
    # lead with tip_gain (this also damps the swing).
    pendulum_length: float = 1.2  # [m]
    near_distance: float = 0.6  # within this, servo the grasp point rather than the bob [m]
    velocity_gain: float = 4.0  # [1/s]
    max_accel: float = 4.0  # [m/s^2]
    tip_gain: float = 6.0  # [1/s]
    vertical_speed: float = 1.5  # largest vertical speed in the approach [m/s]
    vertical_gain: float = 2.5  # [1/s]
    hover: float = 0.45  # approach height of the grasp point above the target [m] ...
    hover_far: float = 0.5  # ... plus this much when 2 m or more away (clear the pile) [m]
    descend_speed: float = 0.8  # [m/s]
    descend_min_speed: float = 0.25  # speed of the last centimetres of the descent [m/s]
    descend_gain: float = 2.0  # descent speed per metre above the stop height [1/s]
    rotate_gain: float = 3.0  # rotator command per rad of yaw error
    rotator_limit: float = math.pi  # rotator range +- [rad]
    rotator_margin: float = 0.25  # keep this far inside it [rad]
    xy_tolerance: float = 0.15  # start descending within this horizontal error [m]
    yaw_tolerance: float = 0.08  # ... and this yaw error [rad]
    open_fraction: float = 0.85  # ... with the grapple at least this open
    calm_offset: float = 0.2  # ... and the grasp point this close to plumb (swing calm) [m]
    abort_xy: float = 0.35  # back to the approach when the descent drifts this far [m]
    close_depth: float = 0.05  # stop descending this far above the target's centre [m]
    close_push: float = 0.3  # descent speed while closing, until at the target depth [m/s]
    sink_steps: int = 3  # grasp point not sinking for this many ticks: resting on logs
    stall_steps: int = 2  # jaws not moving for this many ticks: stalled on the logs
    stall_open: float = 0.6  # ... which counts only below this open fraction
    lift_speed: float = 1.2  # [m/s]
    retry_height: float = 0.5  # lifted this far with nothing held: open and try again [m]


def aligning_turn(yaw_err: float, rotator_angles, bound: float) -> float:
    """Of the turns yaw_err + k pi [rad] that align the grapple with a log (it looks the same
    turned by pi), the shortest, with a penalty of 100 per rad by which the rotator would end
    up beyond +-``bound`` from any of ``rotator_angles`` (its angle now, and later ones)."""
    base = wrap_half_pi(yaw_err)
    best, best_cost = base, math.inf
    for k in (-2, -1, 0, 1, 2):
        turn = base + k * math.pi
        over = sum(max(0.0, abs(r + turn) - bound) for r in rotator_angles)
        cost = abs(turn) + 100.0 * over
        if cost < best_cost:
            best, best_cost = turn, cost
    return best


def rotator_goal(
    target_yaw: float,
    grapple_yaw: float,
    tip_angle: float,
    goal_angle: float,
    limit: float = math.pi,
    margin: float = 0.25,
) -> float:
    """The yaw change [rad] that aligns the grapple with a log of yaw ``target_yaw``.

    The rotator angle is about grapple_yaw - tip_angle (the grapple yaws with the slew);
    the log looks the same turned by pi, so the grapple may turn to target_yaw + k pi. Of
    those it takes the smallest turn whose rotator angle stays inside +-(limit - margin)
    now and also once the crane has slewed to ``goal_angle`` (the tip's slew angle above
    the target), so the rotator never runs into its end stop on the way.
    """
    r = wrap_pi(grapple_yaw - tip_angle)
    to_go = wrap_pi(goal_angle - tip_angle)
    return aligning_turn(target_yaw - grapple_yaw, (r, r - to_go), limit - margin)


def cylindrical_velocity(
    p: np.ndarray,
    goal: np.ndarray,
    speed: float,
    accel: float,
    gain: float,
    slew_rate: float = math.inf,
) -> np.ndarray:
    """Horizontal velocity (2,) [m/s] that brings ``p`` (x, y) to ``goal`` along an arc about
    the slew axis (z through the origin): the error in (arc length, radius) drives a speed
    min(speed, sqrt(2 accel |e|), gain |e|) along the error, turned back into x, y, and
    slowed so that the slew rate (tangential speed / radius) stays below ``slew_rate``."""
    rho = float(math.hypot(p[0], p[1]))
    rho_g = float(math.hypot(goal[0], goal[1]))
    if rho < 0.5 or rho_g < 0.5:  # near the axis polar coordinates mean nothing: go straight
        e = goal - p
        n = float(np.linalg.norm(e))
        s = min(speed, math.sqrt(2 * accel * n), gain * n)
        return e * (s / n) if n > 1e-9 else np.zeros(2)
    phi, phi_g = math.atan2(p[1], p[0]), math.atan2(goal[1], goal[0])
    e = np.array([rho * wrap_pi(phi_g - phi), rho_g - rho])
    n = float(np.linalg.norm(e))
    if n < 1e-9:
        return np.zeros(2)
    s = min(speed, math.sqrt(2 * accel * n), gain * n)
    et, er = e * (s / n)
    if abs(et) > slew_rate * rho:
        k = slew_rate * rho / abs(et)
        et, er = et * k, er * k
    c, si = math.cos(phi), math.sin(phi)
    return np.array([er * c - et * si, er * si + et * c])


class ScriptedExpert(Policy):
    """Privileged grasp sequence; needs the env's ``info``.

    Args:
        config: gains and thresholds (:class:`ScriptedConfig`).
        tip_speed: the tip speed a full-scale action means [m/s] (the env's
            ``EnvConfig.tip_speed``; default: its default), used by :meth:`predict`.
    """

    #: control period [s] (20 Hz)
    dt: float = 0.05

    def __init__(self, config: ScriptedConfig | None = None, tip_speed: float | None = None):
        from craneassist.sim.config import EnvConfig

        self.config = config or ScriptedConfig()
        self.tip_speed = float(EnvConfig().tip_speed if tip_speed is None else tip_speed)
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self._stalled = 0
        self._last_open: float | None = None
        self._low = math.inf
        self._sink = 0
        self._lift_z0: float | None = None
        self._last_bob: np.ndarray | None = None

    def _to(self, phase: str) -> None:
        self.phase = phase
        self._stalled = 0
        self._sink = 0
        self._low = math.inf
        self._lift_z0 = None

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        if info is None or "target" not in info:
            raise InvalidInput(
                "the scripted expert needs the env's info (target pose, grapple state)"
            )
        c = self.config
        target = np.asarray(info["target"], dtype=float)
        gp = np.asarray(info["grasp_point"], dtype=float)
        tip = np.asarray(info["tip"], dtype=float)
        yaw = float(info["grapple_yaw"])
        open_frac = float(info["jaw_open_fraction"])
        held = int(info.get("n_grasped", 0))
        tip_angle = math.atan2(tip[1], tip[0])
        goal_angle = math.atan2(target[1], target[0])
        turn = rotator_goal(
            target[3], yaw, tip_angle, goal_angle, c.rotator_limit, c.rotator_margin
        )
        yaw_err = abs(wrap_half_pi(target[3] - yaw))
        horiz = float(np.hypot(*(gp[:2] - target[:2])))

        # -- phase transitions, from the state (memory only where the state is ambiguous) --
        swing_off = float(np.hypot(*(gp[:2] - tip[:2])))  # grasp point off plumb [m]
        if self.phase == "approach":
            if (
                horiz < c.xy_tolerance
                and yaw_err < c.yaw_tolerance
                and open_frac > c.open_fraction
                and swing_off < c.calm_offset
            ):
                self._to("descend")
        elif self.phase == "descend":
            if horiz > c.abort_xy:
                self._to("approach")
            else:
                # resting on the logs: the grasp point stopped sinking
                self._sink = self._sink + 1 if gp[2] > self._low - 0.01 else 0
                self._low = min(self._low, gp[2])
                if (
                    gp[2] - target[2] < c.close_depth
                    or info.get("head_contact")
                    or self._sink >= c.sink_steps
                ):
                    self._to("close")
        if self.phase == "close":
            moving = self._last_open is None or abs(open_frac - self._last_open) > 0.004
            self._stalled = 0 if moving else self._stalled + 1
            if open_frac < 0.02 or (self._stalled >= c.stall_steps and open_frac < c.stall_open):
                self._to("lift")
        if self.phase == "lift":
            if self._lift_z0 is None:
                self._lift_z0 = float(gp[2])
            if held == 0 and gp[2] - self._lift_z0 > c.retry_height:
                self._to("approach")
        self._last_open = open_frac

        # -- the command of the phase --------------------------------------------------------
        # the pendulum's bob and its velocity (differenced: one tick of memory)
        arm = gp - tip
        bob = tip[:2] + arm[:2] * (c.pendulum_length / max(0.3, float(np.linalg.norm(arm))))
        bob_vel = np.zeros(2) if self._last_bob is None else (bob - self._last_bob) / self.dt
        self._last_bob = bob
        w2 = 9.81 / c.pendulum_length

        def steer(v_want: np.ndarray) -> np.ndarray:
            """Tip velocity that gives the bob the velocity ``v_want`` (2,) [m/s]."""
            a = c.velocity_gain * (v_want - bob_vel)
            na = float(np.linalg.norm(a))
            if na > c.max_accel:
                a *= c.max_accel / na
            lead = bob + a / w2
            return bob_vel + c.tip_gain * (lead - tip[:2])

        v = np.zeros(3)
        rotate = 0.0
        if self.phase in ("approach", "descend"):
            # near the target, servo the grasp point itself: the swing hinges' friction can
            # hold the grapple at rest a little off plumb, where the bob is not the jaws' centre
            near = float(np.clip(1.0 - horiz / c.near_distance, 0.0, 1.0))
            point = bob + near * (gp[:2] - bob)
            want = cylindrical_velocity(point, target[:2], c.speed, c.accel, c.gain, c.slew_rate)
            v[:2] = steer(want)
            if self.phase == "approach":
                dz = target[2] + c.hover + c.hover_far * min(1.0, horiz / 2.0) - gp[2]
                v[2] = float(np.clip(c.vertical_gain * dz, -c.vertical_speed, c.vertical_speed))
            else:
                above = gp[2] - (target[2] + c.close_depth)
                v[2] = -float(
                    np.clip(
                        c.descend_gain * above + c.descend_min_speed,
                        c.descend_min_speed,
                        c.descend_speed,
                    )
                )
            # feed forward the slew rate the command causes (the grapple yaws with the crane)
            rho = max(0.5, float(math.hypot(tip[0], tip[1])))
            slew_rate = float(v[0] * -math.sin(tip_angle) + v[1] * math.cos(tip_angle)) / rho
            rotate = float(np.clip(c.rotate_gain * turn - slew_rate, -1.0, 1.0))
            grip = -1.0
        elif self.phase == "close":
            v[:2] = steer(np.zeros(2))
            # jaws resting on neighbouring logs: press on as they close, so that the tips slide
            # off them and down beside the target (until the head touches or it is deep enough)
            if gp[2] - target[2] > c.close_depth and not info.get("head_contact"):
                v[2] = -c.close_push
            grip = 1.0
        else:
            v[:2] = steer(np.zeros(2))
            v[2] = c.lift_speed
            grip = 1.0
        peak = float(np.max(np.abs(v)))
        if peak > self.tip_speed:  # scale, not clip: keep the direction
            v *= self.tip_speed / peak
        return TipCommand(v_tip=v, rotate=rotate, grip=grip)
