"""Every node's diagnostics: its counters published on ``diag/<node>`` and written to its log.

Twice a second (:data:`DIAG_PERIOD`) a node publishes ``craneassist/<id>/diag/<node>``: JSON
``{"node", "stamp", "dropped": {key: n}, "reasons": {key: {reason: n}}, "accepted": {key:
n}, "lost": {key: n}, "restarts": {key: n}, "events": {name: n}, "last_reason": {key: text}}``
plus the node's own status fields (``lost``: messages the transport lost, from the gaps in
their ``seq`` numbers; ``restarts``: numberings that went backwards). The first drop of each
(key, reason) and the first loss on each key are logged as a warning at once, a summary
(dropped, accepted, lost) at most every :data:`LOG_PERIOD` seconds while those counters
change, and the final counters when the node stops.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from craneassist.bridge.schema import DropCounter

log = logging.getLogger(__name__)

#: how often a node publishes its counters [s]
DIAG_PERIOD = 0.5
#: how often, at most, a node logs a summary of changed counters [s]
LOG_PERIOD = 10.0


class DiagReporter:
    """Publishes a node's :class:`~craneassist.bridge.schema.DropCounter` on ``diag/<node>``
    and logs it; call :meth:`tick` from the node's loop and :meth:`close` at its end.

    ``status`` returns extra JSON-ready fields (mode, e-stop latch, ...) for each report.
    """

    def __init__(
        self,
        session,
        key: str,
        node: str,
        counters: DropCounter,
        status: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.node = node
        self.counters = counters
        self.status = status or dict
        self._pub = session.declare_publisher(key)
        self._next = time.monotonic()
        self._next_log = self._next + LOG_PERIOD
        self._logged: set[tuple[str, str]] = set()
        self._last_summary: dict[str, Any] | None = None

    def report(self) -> dict[str, Any]:
        """The counters and status as one JSON-ready dict."""
        return {
            "node": self.node,
            "stamp": time.time(),
            **self.counters.snapshot(),
            **self.status(),
        }

    def tick(self, now: float | None = None) -> None:
        """Publish (and log) when due; ``now`` is ``time.monotonic()`` [s]."""
        now = time.monotonic() if now is None else now
        if now < self._next:
            return
        self._next = now + DIAG_PERIOD
        rep = self.report()
        self._pub.put(json.dumps(rep).encode())
        for key, reasons in rep["reasons"].items():
            for why in reasons:
                if (key, why) not in self._logged:
                    self._logged.add((key, why))
                    log.warning(
                        "%s: dropping %s messages (%s): %s",
                        self.node,
                        key,
                        why,
                        rep["last_reason"].get(key, ""),
                    )
        for key, n in rep["lost"].items():
            if (key, "lost") not in self._logged:
                self._logged.add((key, "lost"))
                log.warning("%s: %d %s messages lost in transport (gaps in seq)", self.node, n, key)
        if now >= self._next_log:
            self._next_log = now + LOG_PERIOD
            self._log_summary(rep)

    def _log_summary(self, rep: dict[str, Any]) -> None:
        summary = {k: rep[k] for k in ("dropped", "accepted", "lost")}
        if summary != self._last_summary and any(summary.values()):
            self._last_summary = summary
            log.info(
                "%s: %s",
                self.node,
                json.dumps({**summary, "events": rep["events"]}, sort_keys=True),
            )

    def close(self) -> dict[str, Any]:
        """Log the final counters; returns them."""
        rep = self.report()
        log.info(
            "%s stopped: %s",
            self.node,
            json.dumps(
                {
                    k: rep[k]
                    for k in ("dropped", "reasons", "accepted", "lost", "restarts", "events")
                },
                sort_keys=True,
            ),
        )
        return rep
