"""The scripted expert: a privileged grasp sequence through the same TipCommand path.

It reads the target pose and the grapple's state from the env's ``info`` (privileged: the
learned agent never sees the target yaw) and runs four phases, each decided from the
current state so that it can also label states another policy visits (DAgger):

1. approach: servo the grasp point to a hover point above the target, open the grapple,
   turn the rotator to the target yaw (a log looks the same turned by pi);
2. descend: keep the xy servo and go down until the grasp point reaches the target
   height or the grapple head touches a log;
3. close: hold still and close until the jaws stall on the logs or shut;
4. lift: raise the tip and keep squeezing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand
from craneassist.policies.base import Policy

PHASES = ("approach", "descend", "close", "lift")


@dataclass(frozen=True)
class ScriptedConfig:
    hover: float = 0.9  # hover height of the grasp point above the target [m]
    gain: float = 1.6  # position servo gain [1/s]
    damping: float = 0.25  # grapple-velocity feedback against swing [s]
    speed: float = 1.0  # largest tip speed it commands [m/s]
    descend_speed: float = 0.6  # [m/s]
    rotate_gain: float = 3.0  # rotator command per rad of yaw error
    xy_tolerance: float = 0.12  # start descending within this horizontal error [m]
    yaw_tolerance: float = 0.08  # ... and this yaw error [rad]
    open_fraction: float = 0.85  # ... with the grapple at least this open
    close_depth: float = 0.05  # stop descending this far above the target's centre [m]
    stall_steps: int = 3  # jaws (or the descent) not moving for this many ticks: stalled
    lift_speed: float = 0.7  # [m/s]


def _wrap_half_pi(a: float) -> float:
    return (a + math.pi / 2) % math.pi - math.pi / 2


class ScriptedExpert(Policy):
    """Privileged grasp sequence; needs the env's ``info``."""

    def __init__(self, config: ScriptedConfig | None = None):
        self.config = config or ScriptedConfig()
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self._stalled = 0
        self._last_open = None
        self._low = math.inf
        self._stuck = 0

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        if info is None or "target" not in info:
            raise InvalidInput("the scripted expert needs the env's info (target pose, grapple state)")
        c = self.config
        target = np.asarray(info["target"], dtype=float)
        gp = np.asarray(info["grasp_point"], dtype=float)
        vel = np.asarray(info.get("grapple_vel", np.zeros(3)), dtype=float)
        yaw_err = _wrap_half_pi(target[3] - float(info["grapple_yaw"]))
        open_frac = float(info["jaw_open_fraction"])
        held = int(info.get("n_grasped", 0))

        # phase transitions, from the state (memory only where the state is ambiguous)
        if self.phase in ("approach", "descend") and held == 0:
            horiz = float(np.hypot(*(gp[:2] - target[:2])))
            ready = horiz < c.xy_tolerance and abs(yaw_err) < c.yaw_tolerance and open_frac > c.open_fraction
            if self.phase == "approach" and ready:
                self.phase = "descend"
            elif self.phase == "descend" and horiz > 3 * c.xy_tolerance:
                self.phase = "approach"
            if self.phase == "descend":
                # resting on the logs: the grasp point stopped sinking
                self._stuck = self._stuck + 1 if gp[2] > self._low - 0.01 else 0
                self._low = min(self._low, gp[2])
                if gp[2] - target[2] < c.close_depth or info.get("head_contact") or self._stuck >= c.stall_steps:
                    self.phase = "close"
        if self.phase == "close":
            moving = self._last_open is None or abs(open_frac - self._last_open) > 0.004
            self._stalled = 0 if moving else self._stalled + 1
            if open_frac < 0.02 or (self._stalled >= c.stall_steps and open_frac < 0.7):
                self.phase = "lift"
        self._last_open = open_frac

        rotate = float(np.clip(c.rotate_gain * yaw_err, -1, 1))
        if self.phase == "approach":
            goal = target[:3] + np.array([0.0, 0.0, c.hover])
            v = c.gain * (goal - gp) - c.damping * vel
            grip = -1.0
        elif self.phase == "descend":
            v = c.gain * (target[:3] - gp) - c.damping * vel
            v[2] = -c.descend_speed
            grip = -1.0
        elif self.phase == "close":
            v = np.zeros(3)
            rotate = 0.0
            grip = 1.0
        else:
            v = np.array([0.0, 0.0, c.lift_speed])
            rotate = 0.0
            grip = 1.0
        n = float(np.linalg.norm(v))
        if n > c.speed:
            v *= c.speed / n
        tip_speed = self.tip_speed
        v = np.clip(v, -tip_speed, tip_speed)
        return TipCommand(v_tip=v, rotate=rotate, grip=grip)
