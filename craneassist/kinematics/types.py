"""Value types shared by every package: the command a policy emits."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from craneassist._numpy import clip
from craneassist.errors import InvalidInput


def wrap_pi(a: float) -> float:
    """An angle folded into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def wrap_half_pi(a: float) -> float:
    """An angle folded into [-pi/2, pi/2): a log looks the same turned by pi."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


def as_vector(x, n: int, name: str) -> np.ndarray:
    """``x`` as a finite float64 vector of length ``n``, or :class:`InvalidInput`."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a sequence of {n} numbers, got {x!r}") from exc
    if arr.shape != (n,):
        raise InvalidInput(f"{name} must have shape ({n},), got shape {arr.shape}")
    # short vectors (commands, positions) are checked in plain Python: np.all(np.isfinite())
    # costs ~10 us, several times everything else here, on every command a node handles
    if not (all(map(math.isfinite, arr.tolist())) if n <= 16 else np.isfinite(arr).all()):
        raise InvalidInput(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _unit_scalar(x, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a number in [-1, 1], got {x!r}") from exc
    if not math.isfinite(v) or v < -1.0 or v > 1.0:
        raise InvalidInput(f"{name} must be a finite number in [-1, 1], got {v!r}")
    return v


@dataclass(frozen=True)
class TipCommand:
    """What every policy plugin emits, once per control tick.

    Attributes:
        v_tip: Desired crane-tip velocity in the world frame [m/s], shape (3,).
        rotate: Grapple rotator command in [-1, 1] (fraction of the rotator's top speed).
        grip: Grapple command in [-1, 1]: -1 opens at full speed, +1 closes at full speed.
    """

    v_tip: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotate: float = 0.0
    grip: float = 0.0

    def __post_init__(self) -> None:
        v = as_vector(self.v_tip, 3, "TipCommand.v_tip")
        v.setflags(write=False)
        object.__setattr__(self, "v_tip", v)
        object.__setattr__(self, "rotate", _unit_scalar(self.rotate, "TipCommand.rotate"))
        object.__setattr__(self, "grip", _unit_scalar(self.grip, "TipCommand.grip"))

    @classmethod
    def zero(cls) -> TipCommand:
        """The command that stops everything."""
        return cls()

    def to_dict(self) -> dict:
        return {"v_tip": self.v_tip.tolist(), "rotate": self.rotate, "grip": self.grip}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TipCommand):
            return NotImplemented
        return (
            bool(np.array_equal(self.v_tip, other.v_tip))
            and self.rotate == other.rotate
            and self.grip == other.grip
        )

    def __hash__(self) -> int:
        return hash((tuple(self.v_tip.tolist()), self.rotate, self.grip))


def command_from_action(action, tip_speed: float = 1.0) -> TipCommand:
    """The TipCommand for a normalised action (5,) in [-1, 1]: tip velocity (3, times
    ``tip_speed`` [m/s]), rotate, grip. Out-of-range or non-finite actions raise."""
    a = as_vector(action, 5, "action")
    if np.any(np.abs(a) > 1.0 + 1e-9):
        raise InvalidInput(f"action components must lie in [-1, 1], got {a.tolist()}")
    a = clip(a, -1.0, 1.0)
    return TipCommand(v_tip=a[:3] * tip_speed, rotate=float(a[3]), grip=float(a[4]))


def action_from_command(cmd: TipCommand, tip_speed: float = 1.0) -> np.ndarray:
    """The normalised action (5,) float32 for ``cmd`` (tip velocity clipped to ``tip_speed``)."""
    v = clip(cmd.v_tip / tip_speed, -1.0, 1.0)
    return np.array([v[0], v[1], v[2], cmd.rotate, cmd.grip], dtype=np.float32)
