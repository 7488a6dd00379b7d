"""craneassist.view: a live 3D view of the crane, the pile and shared control in Rerun.

:class:`EpisodeRecorder` records episodes of the grasping env (the demo's loop) to a web
viewer served on loopback, a running viewer or an ``.rrd`` file; :func:`run_bridge_view`
draws the same view from the Zenoh wire alone (``state``, ``cmd/*``, ``camera``), so it
works for a real crane too. Needs the ``view`` extra (``pip install 'craneassist[view]'``):
without it, using either raises :class:`~craneassist.errors.MissingExtra` naming it.
Importing this package imports neither Rerun nor Zenoh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from craneassist.view.bridge import run_bridge_view
    from craneassist.view.recorder import EpisodeRecorder
    from craneassist.view.sink import WebViewer

__all__ = ["EpisodeRecorder", "WebViewer", "run_bridge_view"]

_WHERE = {
    "EpisodeRecorder": "craneassist.view.recorder",
    "WebViewer": "craneassist.view.sink",
    "run_bridge_view": "craneassist.view.bridge",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        from craneassist.errors import require

        require("rerun", "view")
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'craneassist.view' has no attribute {name!r}")
