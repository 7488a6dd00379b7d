"""Arbitration of command sources, in the manner of ROS's twist_mux, with explicit time.

Each source has a priority and a timeout; a command is fresh while ``t - t_received <=
timeout`` (receiver clock, passed in: no hidden clock, so tests are exact). Unlike twist_mux,
"nobody fresh" is an explicit zero command labelled ``"none"``.

Modes:
    ``manual``: only human sources (operator) drive, and only with the deadman held.
    ``auto``: the highest-priority fresh source drives; a human source counts only with its
        deadman held, so a deadman-held operator overrides the agent at once.
    ``shared``: the deadman-held operator's command is blended with the agent's,
        ``u = a * u_op + (1 - a) * u_agent`` with authority
        ``a = alpha + (1 - alpha) * min(1, |v_op| / full_input)``: the operator dominates as
        its input grows. Without a deadman-held operator the agent drives alone.

With ``ArbiterConfig.supervision`` set, autonomy is supervised: machine sources drive only
while some human source has sent a message (deadman held or not) within that many seconds.

An e-stop latches zero output until :meth:`Arbiter.reset_estop`; commands received before
the reset are discarded, so only a new command after the reset can move the crane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from craneassist.bridge.config import MODES, ArbiterConfig, SourceConfig
from craneassist.errors import InvalidInput, UnknownName
from craneassist.kinematics.types import TipCommand


@dataclass(frozen=True)
class Arbitration:
    """The arbiter's output at one instant.

    Attributes:
        cmd: the command to pass on (zero when ``source == "none"``).
        source: "operator"-like source name, "blend" or "none".
        authority: operator share in a blend (1.0 operator alone, 0.0 agent alone).
        estop: whether the e-stop is latched.
        ref: receive time [s] of the newest source command used, or None.
        stamp: sender stamp of the newest source command used, or None.
    """

    cmd: TipCommand
    source: str
    authority: float = 0.0
    estop: bool = False
    ref: float | None = None
    stamp: float | None = None


@dataclass
class _Latest:
    cmd: TipCommand
    t: float
    stamp: float | None
    deadman: bool


class Arbiter:
    """Mixes command sources by priority and freshness; see the module docstring."""

    def __init__(self, config: ArbiterConfig | None = None):
        self.config = config or ArbiterConfig()
        self._sources: dict[str, SourceConfig] = {s.name: s for s in self.config.sources}
        self._latest: dict[str, _Latest] = {}
        self._mode = self.config.mode
        self._estop = False
        self._now = -math.inf

    # -- inputs ---------------------------------------------------------------------------
    def _clock(self, t: float) -> float:
        t = float(t)
        if not math.isfinite(t):
            raise InvalidInput(f"time must be finite, got {t!r}")
        if t < self._now:
            raise InvalidInput(f"time went backwards: {t!r} < {self._now!r}")
        self._now = t
        return t

    def submit(
        self,
        source: str,
        cmd: TipCommand,
        t: float,
        *,
        deadman: bool = False,
        stamp: float | None = None,
    ) -> None:
        """Record ``cmd`` from ``source`` received at time ``t`` [s] (receiver clock).

        ``deadman`` matters for human sources; ``stamp`` is the sender's clock, passed on.
        """
        if source not in self._sources:
            raise UnknownName("command source", source, list(self._sources))
        if not isinstance(cmd, TipCommand):
            raise InvalidInput(f"cmd must be a TipCommand, got {type(cmd).__name__}")
        t = self._clock(t)
        if self._estop:
            return  # while latched nothing is kept: after a reset only new commands count
        self._latest[source] = _Latest(cmd, t, stamp, bool(deadman))

    @property
    def mode(self) -> str:
        return self._mode

    def set_mode(self, mode: str) -> None:
        """Switch among ``manual``, ``auto``, ``shared``."""
        if mode not in MODES:
            raise InvalidInput(f"mode must be one of {MODES}, got {mode!r}")
        self._mode = mode

    @property
    def estopped(self) -> bool:
        return self._estop

    def estop(self) -> None:
        """Latch the e-stop: output is zero until :meth:`reset_estop`."""
        self._estop = True
        self._latest.clear()

    def reset_estop(self) -> None:
        """Release the e-stop; commands received before now are forgotten."""
        self._estop = False
        self._latest.clear()

    # -- output ---------------------------------------------------------------------------
    def fresh(self, source: str, t: float) -> bool:
        """Whether ``source`` has a command no older than its timeout at time ``t``."""
        s = self._latest.get(source)
        return s is not None and 0.0 <= t - s.t <= self._sources[source].timeout

    def supervised(self, t: float) -> bool:
        """Whether a machine source may drive at ``t``: always without ``supervision``, else
        only while a human source's latest message (deadman or not) is that recent."""
        limit = self.config.supervision
        if limit is None:
            return True
        return any(
            cfg.human and name in self._latest and 0.0 <= t - self._latest[name].t <= limit
            for name, cfg in self._sources.items()
        )

    def _active(self, t: float, human: bool) -> tuple[str, _Latest] | None:
        best: tuple[int, str, _Latest] | None = None
        for name, cfg in self._sources.items():
            if cfg.human != human or not self.fresh(name, t):
                continue
            latest = self._latest[name]
            if human and not latest.deadman:
                continue
            if best is None or cfg.priority > best[0]:
                best = (cfg.priority, name, latest)
        return None if best is None else (best[1], best[2])

    def output(self, t: float) -> Arbitration:
        """The command at time ``t`` [s]; zero with source ``"none"`` when nobody may drive."""
        t = self._clock(t)
        if self._estop:
            return Arbitration(TipCommand.zero(), "none", estop=True)
        human = self._active(t, human=True)
        machine = None if self._mode == "manual" else self._active(t, human=False)
        if machine is not None and not self.supervised(t):
            machine = None  # supervised autonomy without a supervisor: the agent may not drive
        if self._mode == "shared" and human is not None and machine is not None:
            (_, h), (_, m) = human, machine
            speed = float(np.linalg.norm(h.cmd.v_tip))
            a = self.config.alpha + (1.0 - self.config.alpha) * min(
                1.0, speed / self.config.full_input
            )
            cmd = TipCommand(
                v_tip=a * h.cmd.v_tip + (1.0 - a) * m.cmd.v_tip,
                rotate=float(np.clip(a * h.cmd.rotate + (1.0 - a) * m.cmd.rotate, -1.0, 1.0)),
                grip=float(np.clip(a * h.cmd.grip + (1.0 - a) * m.cmd.grip, -1.0, 1.0)),
            )
            newest = h if h.t >= m.t else m
            return Arbitration(cmd, "blend", authority=a, ref=newest.t, stamp=newest.stamp)
        # Human sources outrank machine sources whatever their priorities: the override.
        chosen = human if human is not None else machine
        if chosen is None:
            return Arbitration(TipCommand.zero(), "none")
        name, latest = chosen
        return Arbitration(
            latest.cmd,
            name,
            authority=1.0 if human is not None else 0.0,
            ref=latest.t,
            stamp=latest.stamp,
        )
