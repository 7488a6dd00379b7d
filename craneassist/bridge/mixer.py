"""The mixer's logic, network-free: Arbiter then GeoFence, one call per command or tick.

The Zenoh mixer node and the in-process demo both run this, so the two cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.bridge.arbiter import Arbiter, Arbitration
from craneassist.bridge.geofence import FenceAt, GeoFence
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
    command it cannot check. The fence's constraints are computed when the tip position
    arrives (:meth:`update_tip`, at the state rate), not again for every command.
    """

    def __init__(self, arbiter: Arbiter | None = None, fence: GeoFence | None = None):
        self.arbiter = arbiter or Arbiter()
        self._fence = fence
        self.tip: np.ndarray | None = None
        self._at: FenceAt | None = None

    @property
    def fence(self) -> GeoFence | None:
        return self._fence

    @fence.setter
    def fence(self, fence: GeoFence | None) -> None:
        self._fence = fence
        self._at = fence.at(self.tip) if fence is not None and self.tip is not None else None

    def update_tip(self, tip) -> None:
        at = self._fence.at(tip) if self._fence is not None else None  # validates tip first
        self.tip = np.asarray(tip, dtype=float).copy()
        self._at = at

    def output(self, t: float) -> MixerOutput:
        """The command to publish at time ``t`` [s] (receiver clock)."""
        arb = self.arbiter.output(t)
        cmd = arb.cmd
        if self._fence is None or arb.source == "none":
            return MixerOutput(cmd, arb.source, False, arb)
        if self._at is None:
            return MixerOutput(
                TipCommand(rotate=cmd.rotate, grip=cmd.grip), arb.source, True, arb, ("no-state",)
            )
        res = self._at.filter(cmd)
        return MixerOutput(res.cmd, arb.source, res.limited, arb, res.active)
