"""The mixer's logic, network-free: Arbiter then the fence, one call per command or tick.

The Zenoh mixer node and the in-process demo both run this, so the two cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.bridge.arbiter import Arbiter, Arbitration
from craneassist.bridge.crane_fence import CraneFence
from craneassist.bridge.geofence import FenceAt, GeoFence
from craneassist.errors import InvalidInput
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
    """Arbiter + optional fence: a :class:`~craneassist.bridge.geofence.GeoFence` (the tip) or
    a :class:`~craneassist.bridge.crane_fence.CraneFence` (the whole crane). ``tip`` is the
    newest tip position [m] the mixer knows.

    With a fence but no state yet, the output is zero: the fence cannot vouch for a command
    it cannot check; so too with a whole-crane fence whose zone file asks for the crane's
    terrain (``[ground] terrain = "wire"``) before that arrives (:meth:`update_terrain`).
    The fence's constraints are computed when a state arrives (:meth:`update_state`, or
    :meth:`update_tip` for a tip fence, at the state rate), not again for every command.
    """

    def __init__(self, arbiter: Arbiter | None = None, fence: GeoFence | CraneFence | None = None):
        self.arbiter = arbiter or Arbiter()
        self._fence = fence
        self.tip: np.ndarray | None = None
        self._state = None
        self._at: FenceAt | None = None
        self.terrain_known = False
        self._waiting = "no-state"

    @property
    def fence(self) -> GeoFence | CraneFence | None:
        return self._fence

    @fence.setter
    def fence(self, fence: GeoFence | CraneFence | None) -> None:
        self._fence = fence
        self._at = None
        if fence is not None:
            self._refresh()

    def _needs_terrain(self) -> bool:
        f = self._fence
        return isinstance(f, CraneFence) and f.zones.wire_terrain and not self.terrain_known

    def _refresh(self) -> None:
        f, st = self._fence, self._state
        if isinstance(f, CraneFence):
            if st is None or self._needs_terrain():
                self._at, self._waiting = None, ("no-terrain" if st is not None else "no-state")
                return
            self._at = f.at_state(st.q, st.qdot, st.load, st.grapple, st.grapple_vel)
        elif f is not None and self.tip is not None:
            self._at = f.at(self.tip)

    def update_tip(self, tip) -> None:
        """The newest tip position [m] (a tip fence's constraints there)."""
        if isinstance(self._fence, CraneFence):
            raise InvalidInput("a whole-crane fence needs the crane's state: use update_state")
        at = self._fence.at(tip) if self._fence is not None else None  # validates tip first
        self.tip = np.asarray(tip, dtype=float).copy()
        self._at = at

    def update_state(self, state) -> None:
        """The newest crane state (a :class:`~craneassist.bridge.schema.StateMsg`: joint
        positions and speeds, load, tip, the grapple where sent); :class:`InvalidInput` where
        the fence cannot use it (the last good state then stays)."""
        f = self._fence
        if isinstance(f, CraneFence):
            at = None
            if not self._needs_terrain():
                at = f.at_state(state.q, state.qdot, state.load, state.grapple, state.grapple_vel)
            self._state = state
            self.tip = np.asarray(state.tip, dtype=float).copy()
            self._at, self._waiting = at, "no-terrain"
        else:
            self.update_tip(state.tip)

    def update_terrain(self, terrain) -> None:
        """The crane's terrain (a :class:`~craneassist.bridge.heightmap.HeightMap`) for a
        whole-crane fence; a tip fence ignores it."""
        if isinstance(self._fence, CraneFence):
            self._fence = self._fence.with_terrain(terrain)
            self.terrain_known = True
            self._refresh()

    def output(self, t: float) -> MixerOutput:
        """The command to publish at time ``t`` [s] (receiver clock)."""
        arb = self.arbiter.output(t)
        cmd = arb.cmd
        if self._fence is None or arb.source == "none":
            return MixerOutput(cmd, arb.source, False, arb)
        if self._at is None:
            return MixerOutput(
                TipCommand(rotate=cmd.rotate, grip=cmd.grip),
                arb.source,
                True,
                arb,
                (self._waiting,),
            )
        res = self._at.filter(cmd)
        return MixerOutput(res.cmd, arb.source, res.limited, arb, res.active)
