"""Where a view goes: an ``.rrd`` file, a web viewer served on loopback, or a running viewer.

``"web"`` starts the Rerun CLI that the ``rerun-sdk`` wheel ships as a child process,
``rerun --serve-web --bind 127.0.0.1``: a gRPC proxy and the web viewer, both on loopback
only (the SDK's own ``serve_grpc``/``serve_web_viewer`` listen on every interface). The
recording connects to the proxy; the viewer's page is :attr:`WebViewer.url`.

Rerun's viewer collects anonymous usage data unless told not to; :func:`disable_analytics`
turns that off with Rerun's supported switch, ``rerun analytics disable`` (it writes
``analytics_enabled: false`` to the user's Rerun config), before any viewer starts.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

from craneassist.argtypes import VIEW_URL_SCHEMES, view_target
from craneassist.errors import InvalidInput, require

log = logging.getLogger(__name__)

#: Default ports of the web viewer's page and of its gRPC proxy (Rerun's defaults).
WEB_PORT = 9090
GRPC_PORT = 9876
#: Log data the proxy keeps for a viewer that connects late (the oldest is dropped past it).
SERVER_MEMORY_LIMIT = "512MiB"

#: URL schemes of a running viewer or gRPC proxy

_analytics_done = False


def rerun_cli() -> list[str]:
    """The command that runs the Rerun CLI binary of the installed ``rerun-sdk``.

    The binary itself, not ``python -m rerun_cli`` (a wrapper process whose end would leave
    the binary running); ``RERUN_CLI_PATH`` overrides it, as it does for that wrapper.
    """
    require("rerun", "view")
    path = os.environ.get("RERUN_CLI_PATH")
    if not path:
        import rerun_cli

        path = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
        if sys.platform.startswith("win"):
            path += ".exe"
    if not os.path.isfile(path):
        raise InvalidInput(f"the Rerun CLI is missing from the rerun-sdk install: {path}")
    return [path]


def disable_analytics() -> bool:
    """Switch off Rerun's anonymous usage data for this user (``rerun analytics disable``).

    Runs once per process; returns whether the switch was written. A failure (no writable
    home) is logged and ignored: nothing of the view depends on it.
    """
    global _analytics_done
    if _analytics_done:
        return True
    try:
        res = subprocess.run(
            [*rerun_cli(), "analytics", "disable"],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.warning("could not disable Rerun's usage data: %s", exc)
        return False
    if res.returncode != 0:
        log.warning("could not disable Rerun's usage data: %s", res.stderr.strip()[-300:])
        return False
    _analytics_done = True
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port(port: int | None, default: int) -> int:
    if port is None:
        port = default
    if isinstance(port, bool) or not isinstance(port, int) or not (0 <= port < 65536):
        raise InvalidInput(f"port must be an integer in 0..65535, got {port!r}")
    return port if port else free_port()


def _wait_listening(port: int, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise InvalidInput(f"the Rerun web viewer exited at start (code {proc.returncode})")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise InvalidInput(
        f"the Rerun web viewer did not listen on 127.0.0.1:{port} in {timeout:.0f} s"
    )


class WebViewer:
    """Rerun's web viewer and gRPC proxy on loopback, as a child process.

    Args:
        web_port: port of the viewer's page (0: any free port).
        grpc_port: port of the gRPC proxy that recordings connect to (0: any free port).
        rrd: an ``.rrd`` file to show instead of live data.
        memory_limit: log data the proxy keeps for late viewers.
    """

    def __init__(
        self,
        web_port: int | None = WEB_PORT,
        grpc_port: int | None = GRPC_PORT,
        rrd: str | Path | None = None,
        memory_limit: str = SERVER_MEMORY_LIMIT,
        start_timeout: float = 30.0,
    ):
        disable_analytics()
        self.web_port = _port(web_port, WEB_PORT)
        self.grpc_port = _port(grpc_port, GRPC_PORT)
        cmd = [
            *rerun_cli(),
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--server-memory-limit",
            memory_limit,
        ]
        if rrd is not None:
            if not Path(rrd).is_file():
                raise InvalidInput(f"recording not found: {rrd}")
            cmd.append(str(rrd))
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, env=env
        )
        try:
            _wait_listening(self.grpc_port, self.proc, start_timeout)
            _wait_listening(self.web_port, self.proc, start_timeout)
        except BaseException:
            self.close()
            raise
        log.info("Rerun web viewer at %s", self.url)

    @property
    def grpc_url(self) -> str:
        """What a recording connects to: ``rerun+http://127.0.0.1:PORT/proxy``."""
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The viewer's page, already pointed at the proxy."""
        return f"http://127.0.0.1:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def close(self) -> None:
        """Stop the viewer process (idempotent)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_target(target: str | Path) -> str:
    """``target`` if it names a place a view can go: ``"web"``, a ``rerun+http(s)://`` URL or
    an ``.rrd`` path (:func:`craneassist.argtypes.view_target`); else :class:`InvalidInput`."""
    try:
        return view_target(str(target))
    except argparse.ArgumentTypeError as exc:
        raise InvalidInput(f"view target {exc}") from None


def open_stream(
    target: str | Path,
    blueprint=None,
    application_id: str = "craneassist",
    recording_name: str | None = None,
    web_port: int | None = WEB_PORT,
    grpc_port: int | None = GRPC_PORT,
):
    """A Rerun recording stream writing to ``target``.

    Args:
        target: ``"web"`` (serve the web viewer on loopback), a ``rerun+http://`` URL (a
            running viewer or proxy), or a file path (an ``.rrd`` recording).
        blueprint: the layout the viewer opens with.

    Returns:
        (stream, WebViewer or None); close the viewer when done.
    """
    rr = require("rerun", "view")
    disable_analytics()
    rec = rr.RecordingStream(application_id)
    if recording_name:
        rec.send_recording_name(recording_name)
    target = check_target(target)
    viewer = None
    if target == "web":
        viewer = WebViewer(web_port, grpc_port)
        rec.connect_grpc(viewer.grpc_url, default_blueprint=blueprint)
    elif target.startswith(VIEW_URL_SCHEMES):
        rec.connect_grpc(target, default_blueprint=blueprint)
    else:
        path = Path(target)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=blueprint)
    return rec, viewer
