"""The actuator side's safety, network-free: what a crane applies of the commands it receives.

The crane (the sim node, or a real crane's joint-velocity interface) does not trust the
mixer to stop it. :class:`ActuatorGuard` decides, at every control tick, the one command the
crane applies:

- **E-stop latch.** :meth:`~ActuatorGuard.latch` sets it; while it is set the crane applies
  zero whatever arrives. :meth:`~ActuatorGuard.request_reset` releases it only while no
  motion is commanded (the newest fresh command is zero, or there is none), and from then on
  only a command issued after the reset moves the crane.
- **Freshness by the sender's stamp.** A ``cmd/out`` whose ``stamp`` (the mixer's clock when
  it published) is older than ``cmd_timeout``, or whose ``ref`` (the stamp of the operator's
  or agent's command it came from) is older than ``source_timeout``, is not applied; nor is
  one stamped more than ``clock_tolerance`` in the future. The receiver compares the stamps
  with its own wall clock (``time.time()``): on one host that is the same clock; across
  hosts the clocks must agree to well within ``clock_tolerance`` (a clock that is off makes
  the crane refuse every command: it stops, it does not run on stale commands).
- **One slot.** Only the newest command is kept (:meth:`~ActuatorGuard.offer`): after a stall
  nothing queued is released, and the freshness check refuses the newest one too if it is old.
- **Fence on the freshest state.** With a :class:`~craneassist.bridge.geofence.GeoFence` the
  command is filtered again at the crane's current tip, just before the resolver; with a
  :class:`~craneassist.bridge.crane_fence.CraneFence` at the crane's current state (the
  whole crane), and :attr:`ActuatorGuard.limit` gives the crane's resolver the fence's
  joint-space rows at that state (see :func:`~craneassist.bridge.crane_fence.with_limit`).

Every refused command is counted by reason in the guard's
:class:`~craneassist.bridge.schema.DropCounter` (key ``cmd/out``; e-stop requests under
``estop``).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from craneassist.bridge.crane_fence import CraneFence
from craneassist.bridge.schema import CommandMsg, DropCounter
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

if TYPE_CHECKING:
    from craneassist.bridge.geofence import GeoFence


@dataclass(frozen=True)
class GuardConfig:
    """Timeouts of the actuator side [s].

    ``cmd_timeout`` bounds the age of a ``cmd/out`` by its stamp (the mixer publishes at
    every tick, 0.05 s, so a fresh one is always younger); ``source_timeout`` bounds the age
    of the source command it came from (the mixer passes a source command on for up to its
    arbitration timeout, at most 0.3 s); ``clock_tolerance`` is how far in the future a stamp
    may lie (clock offset between hosts, and rounding).
    """

    cmd_timeout: float = 0.2
    source_timeout: float = 0.35
    clock_tolerance: float = 0.05

    def __post_init__(self) -> None:
        for name in ("cmd_timeout", "source_timeout", "clock_tolerance"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (math.isfinite(v) and v > 0)
            ):
                raise InvalidInput(f"{name} must be a finite number > 0 s, got {v!r}")


@dataclass(frozen=True)
class Applied:
    """What the crane applies at one tick.

    Attributes:
        cmd: the command (zero unless ``source`` names a source).
        source: the command's source (``"operator"``, ``"agent"``, ``"blend"``), or why zero
            is applied: ``"estop"``, ``"none"`` (nothing received, or the mixer's own zero),
            ``"stale"`` (no command fresh enough).
        stamp: the applied ``cmd/out``'s stamp [s], or None.
        ref: its source command's stamp [s], or None.
        limited: whether the actuator-side fence changed the command.
    """

    cmd: TipCommand
    source: str
    stamp: float | None = None
    ref: float | None = None
    limited: bool = False


def _moves(cmd: TipCommand) -> bool:
    return bool(any(cmd.v_tip) or cmd.rotate or cmd.grip)


class ActuatorGuard:
    """The e-stop latch, freshness and reset rules of the actuator side; thread-safe (the
    network thread offers commands and e-stop requests, the control loop asks for the
    command to apply). See the module docstring."""

    KEY = "cmd/out"

    def __init__(
        self,
        config: GuardConfig | None = None,
        fence: GeoFence | None = None,
        counters: DropCounter | None = None,
        latched: bool = False,
    ) -> None:
        self.config = config or GuardConfig()
        self.fence = fence
        #: the whole-crane fence's resolver limit (None with a tip fence or none)
        self.limit = fence.limit() if isinstance(fence, CraneFence) else None
        self.counters = counters if counters is not None else DropCounter()
        self._lock = threading.Lock()
        self._latched = bool(latched)
        self._latest: CommandMsg | None = None
        self._reset_at = -math.inf  # wall clock [s] of the last reset
        self._refused: CommandMsg | None = None  # the newest message counted as refused

    # -- inputs (network thread) ------------------------------------------------------------
    def offer(self, msg: CommandMsg) -> None:
        """Keep ``msg`` as the newest command (it replaces an unapplied older one)."""
        if not isinstance(msg, CommandMsg):
            raise InvalidInput(f"offer() needs a CommandMsg, got {type(msg).__name__}")
        with self._lock:
            if self._latched:
                if _moves(msg.cmd):
                    self.counters.drop(self.KEY, "estop latched", "the e-stop is latched")
                self._latest = msg  # kept: a reset is refused while it commands motion
                return
            if self._latest is not None and msg.stamp < self._latest.stamp:
                self._count_drop(msg, "out of order", "older than the command already held")
                return
            self._latest = msg

    @property
    def latched(self) -> bool:
        with self._lock:
            return self._latched

    def latch(self) -> None:
        """Set the e-stop latch: zero is applied until a reset is accepted."""
        with self._lock:
            self._latched = True
            self._latest = None

    def request_reset(self, now: float) -> bool:
        """Release the latch at wall-clock time ``now`` [s] unless motion is commanded (the
        newest command, fresh by its stamp, moves the crane); returns whether it was released.
        After a reset only commands issued after ``now`` are applied."""
        with self._lock:
            if not self._latched:
                return True
            m = self._latest
            if m is not None and now - m.stamp <= self.config.cmd_timeout and _moves(m.cmd):
                self.counters.drop("estop", "reset refused", "motion is commanded")
                return False
            self._latched = False
            self._latest = None
            self._reset_at = now
            self.counters.count("estop reset")
            return True

    # -- output (control loop) ----------------------------------------------------------------
    def _count_drop(self, msg: CommandMsg, reason: str, detail: str) -> None:
        if msg is not self._refused:  # each message counted once, however many ticks refuse it
            self._refused = msg
            self.counters.drop(self.KEY, reason, detail)

    def _refusal(self, m: CommandMsg, now: float) -> tuple[str, str] | None:
        c = self.config
        age = now - m.stamp
        if age > c.cmd_timeout:
            return "stale", f"stamp {age:.3f} s old, more than {c.cmd_timeout:g} s"
        if age < -c.clock_tolerance:
            return "from the future", f"stamp {-age:.3f} s ahead of this clock"
        if m.ref is not None and m.source not in (None, "none"):
            ref_age = now - m.ref
            if ref_age > c.source_timeout:
                return (
                    "stale source",
                    f"source command {ref_age:.3f} s old, more than {c.source_timeout:g} s",
                )
            if ref_age < -c.clock_tolerance:
                return "from the future", f"source stamp {-ref_age:.3f} s ahead of this clock"
        issued = m.ref if m.ref is not None else m.stamp
        if issued <= self._reset_at:
            return "before reset", "issued before the e-stop reset"
        return None

    def set_fence(self, fence: GeoFence | CraneFence | None) -> None:
        """Filter with ``fence`` from now on (a whole-crane fence on new ground, say); the
        resolver limit follows it."""
        with self._lock:
            self.fence = fence
            if isinstance(fence, CraneFence):
                if self.limit is None:
                    self.limit = fence.limit()
                self.limit.fence = fence
                self.limit.at = None

    def command(self, now: float, tip=None, state=None) -> Applied:
        """The command to apply at wall-clock time ``now`` [s]; ``tip`` is the crane's tip
        position [m] now (needed with a tip fence: without it nothing moves), ``state`` the
        crane's state now (needed with a whole-crane fence: joint positions and speeds
        ``q``, ``qdot``, ``load``, and where known the grapple point, ``grapple`` or
        ``grapple_pos``, and ``grapple_vel``)."""
        fence = self.fence
        at = None
        if isinstance(fence, CraneFence) and state is not None:
            grapple = getattr(state, "grapple", None)
            if grapple is None:
                grapple = getattr(state, "grapple_pos", None)
            at = fence.at_state(
                state.q, state.qdot, getattr(state, "load", 0.0), grapple,
                getattr(state, "grapple_vel", None),
            )  # fmt: skip
            self.limit.use(at)  # the resolver keeps these rows at this state
        with self._lock:
            if self._latched:
                return Applied(TipCommand.zero(), "estop")
            m = self._latest
            if m is None:
                return Applied(TipCommand.zero(), "none")
            why = self._refusal(m, now)
            if why is not None:
                self._count_drop(m, *why)
                return Applied(TipCommand.zero(), "stale", m.stamp, m.ref)
            fence = self.fence
        source = m.source or "none"
        if source == "none" or fence is None:
            return Applied(m.cmd, source, m.stamp, m.ref)
        if isinstance(fence, CraneFence):
            if at is None:
                self.counters.drop(self.KEY, "no state", "the fence needs the crane's state")
                return Applied(
                    TipCommand(rotate=m.cmd.rotate, grip=m.cmd.grip), source, m.stamp, m.ref, True
                )
            res = at.filter(m.cmd)
            if res.limited:
                self.counters.count("fence limited")
            return Applied(res.cmd, source, m.stamp, m.ref, res.limited)
        if tip is None:
            self.counters.drop(self.KEY, "no state", "the fence needs the tip position")
            return Applied(
                TipCommand(rotate=m.cmd.rotate, grip=m.cmd.grip), source, m.stamp, m.ref, True
            )
        res = fence.filter(m.cmd, tip)
        if res.limited:
            self.counters.count("fence limited")
        return Applied(res.cmd, source, m.stamp, m.ref, res.limited)
