"""Read an ``.rrd`` recording back with Rerun's own reader (``rerun.chunk.RrdReader``).

What a check of a recording needs: which entities it holds, on which ticks each was logged,
and the sizes of its images.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from craneassist.errors import InvalidInput, require


@dataclass
class RecordingSummary:
    """What an ``.rrd`` file holds.

    Attributes:
        ticks: entity path -> the ``tick`` values it was logged at, in order (static
            entities have none).
        static: entity paths logged as static.
        components: entity path -> the names of its components.
        image_sizes: entity path -> the (width, height) of each image logged there.
    """

    ticks: dict[str, list[int]] = field(default_factory=dict)
    static: set[str] = field(default_factory=set)
    components: dict[str, set[str]] = field(default_factory=dict)
    image_sizes: dict[str, list[tuple[int, int]]] = field(default_factory=dict)

    @property
    def entities(self) -> set[str]:
        return set(self.components)


def read_recording(path: str | Path) -> RecordingSummary:
    """Summarise the first recording in the ``.rrd`` file ``path``."""
    chunk = require("rerun.chunk", "view")
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f"recording not found: {path}")
    out = RecordingSummary()
    for c in chunk.RrdReader(path).store().stream():
        entity = c.entity_path
        batch = c.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        out.components.setdefault(entity, set()).update(names)
        if c.is_static:
            out.static.add(entity)
        elif "tick" in batch.schema.names:
            out.ticks.setdefault(entity, []).extend(
                int(t) for t in batch.column("tick").to_pylist()
            )
        for name in names:
            if name.endswith("Image:format"):
                for row in batch.column(name).to_pylist():
                    for fmt in row or ():
                        out.image_sizes.setdefault(entity, []).append((fmt["width"], fmt["height"]))
    for ticks in out.ticks.values():
        ticks.sort()
    return out
