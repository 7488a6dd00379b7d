"""Sequence numbers on the wire: counting the messages a transport lost before a node saw them.

Every publisher of ``cmd/operator``, ``cmd/agent``, ``cmd/out`` and ``state`` numbers its
messages in an optional ``seq`` field (0, 1, 2, ... per publisher). A node that decodes them
keeps, per key, the last number it saw: a jump from n to n + k means k - 1 messages were lost
on the way (Zenoh drops under congestion before a subscriber sees them); a number that goes
backwards is a restarted publisher, which starts the tracking afresh; a repeated number is a
duplicate. Messages without ``seq`` are not tracked. The numbers are per publisher: a key with
two numbering publishers at once counts their interleaving as gaps and restarts.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from craneassist.errors import InvalidInput

#: seq values on the wire: 0 <= seq < MAX_SEQ (integers a JSON double holds exactly)
MAX_SEQ = 2**53


def check_seq(value: Any) -> int:
    """``value`` as a message number: an integer in [0, 2**53), else :class:`InvalidInput`."""
    if isinstance(value, bool) or not isinstance(value, int):
        shown = type(value).__name__ if not isinstance(value, (float, str)) else f"{value!r:.40}"
        raise InvalidInput(f"field 'seq' must be an integer, got {shown}")
    if not 0 <= value < MAX_SEQ:
        shown = f"an integer of {value.bit_length()} bits" if value.bit_length() > 64 else value
        raise InvalidInput(f"field 'seq' = {shown} outside [0, 2**53)")
    return int(value)


class SeqTracker:
    """Gap counter per key over the ``seq`` numbers of the messages a node decoded.

    ``lost`` {key: n} counts the numbers skipped, ``restarts`` {key: n} the times a number went
    backwards (tracking starts again from it), ``duplicates`` {key: n} repeated numbers. Not
    thread-safe on its own: :class:`~craneassist.bridge.schema.DropCounter` calls it under its
    lock.
    """

    def __init__(self) -> None:
        self.last: dict[str, int] = {}
        self.lost: Counter[str] = Counter()
        self.restarts: Counter[str] = Counter()
        self.duplicates: Counter[str] = Counter()

    def see(self, key: str, seq: int) -> int:
        """Record message number ``seq`` on ``key``; returns how many it shows lost."""
        last = self.last.get(key)
        self.last[key] = seq
        if last is None:  # the first message seen: whatever came before is not counted
            return 0
        if seq == last:
            self.duplicates[key] += 1
            return 0
        if seq < last:  # a restarted publisher: its numbering starts again
            self.restarts[key] += 1
            return 0
        gap = seq - last - 1
        if gap:
            self.lost[key] += gap
        return gap
