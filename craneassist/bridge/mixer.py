"""The mixer's logic, network-free: Arbiter then GeoFence, one call per command or tick.

The Zenoh mixer node and the in-process demo both run this, so the two cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.bridge.arbiter import Arbiter, Arbitration
from craneassist.bridge.geofence import GeoFence
from craneassist.kinematics.types import TipCommand


@dataclass(frozen=True)
class MixerOutput:
    """What goes on ``cmd/out``: the filtered command, who drove, and whether a filter cut in."""

    cmd: TipCommand
    source: str
    limited: bool
    arbitration: Arbitration
    active: tuple[str, ...] = ()


class Mixer:
    """Arbiter + optional GeoFence. ``tip`` is the newest tip position [m] the mixer knows.

    With a fence but no tip position yet, the output is zero: the fence cannot vouch for a
    command it cannot check.
    """

    def __init__(self, arbiter: Arbiter | None = None, fence: GeoFence | None = None):
        self.arbiter = arbiter or Arbiter()
        self.fence = fence
        self.tip: np.ndarray | None = None

    def update_tip(self, tip) -> None:
        self.tip = np.asarray(tip, dtype=float).copy()

    def output(self, t: float) -> MixerOutput:
        """The command to publish at time ``t`` [s] (receiver clock)."""
        arb = self.arbiter.output(t)
        cmd = arb.cmd
        if self.fence is None or arb.source == "none":
            return MixerOutput(cmd, arb.source, False, arb)
        if self.tip is None:
            return MixerOutput(TipCommand(rotate=cmd.rotate, grip=cmd.grip), arb.source, True, arb, ("no-state",))
        res = self.fence.filter(cmd, self.tip)
        return MixerOutput(res.cmd, arb.source, res.limited, arb, res.active)
