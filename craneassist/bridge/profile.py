"""A scripted operator: a timeline of segments loaded from TOML or JSON, replayed by time.

```toml
rate = 20.0              # publish rate [Hz]
[[segment]]
duration = 2.0           # [s]
v_tip = [0.0, 0.0, 0.0]  # [m/s], world frame
rotate = 0.0             # [-1, 1]
grip = 0.0               # [-1, 1]
deadman = false
mode = "shared"          # optional: published once at the segment start
estop = true             # optional: true latches, false resets, at the segment start
```
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from craneassist.bridge.config import MODES
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand


@dataclass(frozen=True)
class Segment:
    """One stretch of constant operator input."""

    start: float  # [s] from the profile start
    duration: float  # [s]
    cmd: TipCommand
    deadman: bool = False
    mode: str | None = None
    estop: bool | None = None
    label: str = ""


@dataclass(frozen=True)
class OperatorProfile:
    """A replayable operator input; :meth:`at` gives the input at time ``t`` [s]."""

    segments: tuple[Segment, ...]
    rate: float = 20.0

    @property
    def duration(self) -> float:
        return self.segments[-1].start + self.segments[-1].duration if self.segments else 0.0

    def segment_at(self, t: float) -> Segment | None:
        """The segment active at ``t`` [s], or None before 0 and after the end."""
        for s in self.segments:
            if s.start <= t < s.start + s.duration:
                return s
        return None

    @classmethod
    def from_dict(cls, data: dict, where: str = "profile") -> OperatorProfile:
        if (
            not isinstance(data, dict)
            or not isinstance(data.get("segment"), list)
            or not data["segment"]
        ):
            raise InvalidInput(f"{where}: needs a non-empty array of [[segment]] tables")
        rate = data.get("rate", 20.0)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (0 < rate <= 1000):
            raise InvalidInput(f"{where}: rate must be in (0, 1000] Hz, got {rate!r}")
        segs, t = [], 0.0
        for i, s in enumerate(data["segment"]):
            tag = f"{where}: segment #{i + 1}"
            if not isinstance(s, dict):
                raise InvalidInput(f"{tag} must be a table")
            d = s.get("duration")
            if (
                isinstance(d, bool)
                or not isinstance(d, (int, float))
                or not (math.isfinite(d) and d > 0)
            ):
                raise InvalidInput(f"{tag}: duration must be > 0 s, got {d!r}")
            try:
                cmd = TipCommand(
                    v_tip=s.get("v_tip", (0, 0, 0)),
                    rotate=s.get("rotate", 0.0),
                    grip=s.get("grip", 0.0),
                )
            except InvalidInput as exc:
                raise InvalidInput(f"{tag}: {exc}") from None
            dm, mode, es = s.get("deadman", False), s.get("mode"), s.get("estop")
            if not isinstance(dm, bool):
                raise InvalidInput(f"{tag}: deadman must be true or false, got {dm!r}")
            if mode is not None and mode not in MODES:
                raise InvalidInput(f"{tag}: mode must be one of {MODES}, got {mode!r}")
            if es is not None and not isinstance(es, bool):
                raise InvalidInput(f"{tag}: estop must be true or false, got {es!r}")
            segs.append(Segment(t, float(d), cmd, dm, mode, es, str(s.get("label", ""))))
            t += float(d)
        return cls(tuple(segs), float(rate))

    @classmethod
    def from_file(cls, path: str | Path) -> OperatorProfile:
        path = Path(path)
        if not path.is_file():
            raise InvalidInput(f"operator profile not found: {path}")
        text = path.read_text()
        try:
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                import tomllib

                data = tomllib.loads(text)
        except ValueError as exc:  # JSONDecodeError and TOMLDecodeError are ValueErrors
            raise InvalidInput(f"{path}: malformed profile: {exc}") from None
        return cls.from_dict(data, where=str(path))
