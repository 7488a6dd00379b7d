"""Run the view node: a live 3D view in Rerun of a crane under shared control, drawn from
the Zenoh wire alone (state, cmd/out, cmd/operator, cmd/agent, camera) and a zone file, so
it shows a real crane as well as the simulated one.

Each Zenoh subscriber keeps only its newest message (a ring channel of one), and the
node's own loop draws one frame per new state: the viewer never makes a callback thread
wait, and a viewer that falls behind skips states instead of slowing the mixer.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from craneassist.argtypes import existing_file, nonnegative_int, positive_float
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options
from craneassist.view.sink import GRPC_PORT, WEB_PORT, view_target

if TYPE_CHECKING:
    from craneassist.bridge.config import TransportConfig

log = logging.getLogger(__name__)

#: Keys the view subscribes to, under ``craneassist/<crane-id>/``.
KEYS = ("state", "camera", "cmd/out", "cmd/operator", "cmd/agent")


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, connect=(DEFAULT_HUB,), rate=True)
    parser.add_argument(
        "--view",
        type=view_target,
        default="web",
        metavar="TARGET",
        help="'web' (serve the web viewer on loopback), a rerun+http:// URL, or a .rrd file",
    )
    parser.add_argument(
        "--zones", type=existing_file, default=None, help="geo-fence zone file to draw"
    )
    parser.add_argument(
        "--duration", type=positive_float, default=None, help="stop after this many seconds"
    )
    parser.add_argument(
        "--web-port", type=nonnegative_int, default=WEB_PORT, help="web viewer page port"
    )
    parser.add_argument(
        "--grpc-port", type=nonnegative_int, default=GRPC_PORT, help="web viewer data port"
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    # under --tls the view presents the operator's certificate (it only subscribes), as
    # the launcher's own watcher does
    view = BridgeView(
        transport_from_args(args, "operator"),
        args.view,
        zones=args.zones,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
    )
    try:
        if view.url:
            print(f"craneassist view: open {view.url}", flush=True)
        frames = view.run(duration=args.duration)
    finally:
        view.close()
    print(f"craneassist view: {frames} frames drawn", flush=True)
    return 0


class BridgeView:
    """The view of one crane on the wire.

    Args:
        tc: transport (endpoints, crane id); ``tc.tick_hz`` is the expected state rate.
        target: ``"web"``, a ``rerun+http://`` URL or an ``.rrd`` path (see ``open_stream``).
        zones: a geo-fence zone file (or ``GeoFence``) to draw, or None.
        urdf: the crane's URDF (default: the bundled crane).
    """

    def __init__(
        self,
        tc: TransportConfig,
        target: str | Path = "web",
        *,
        zones=None,
        urdf: str | Path | None = None,
        web_port: int | None = WEB_PORT,
        grpc_port: int | None = GRPC_PORT,
    ):
        from craneassist.view import geometry as geo
        from craneassist.view.scene import Scene, blueprint, load_fence
        from craneassist.view.sink import open_stream

        self.tc = tc
        self.fence = load_fence(zones)
        self.kin = geo.CraneKinematics(urdf)
        self.rec, self.viewer = open_stream(
            target,
            blueprint(),
            recording_name=f"crane {tc.crane_id}",
            web_port=web_port,
            grpc_port=grpc_port,
        )
        self.scene = Scene(self.rec, geo.crane_boxes(urdf))
        if self.fence is not None:
            self.scene.log_zones(self.fence)
        self.frames = 0
        self.latency: list[float] = []  # state receipt to frame logged [s]
        self._episode = None
        self._target = None
        self._source = None
        self._mode = None
        self._estop = None

    @property
    def url(self) -> str | None:
        """The web viewer's page (target ``"web"``), else None."""
        return self.viewer.url if self.viewer is not None else None

    def run(self, stop: threading.Event | None = None, duration: float | None = None) -> int:
        """Draw until ``stop`` is set (default: SIGINT or SIGTERM) or ``duration`` [s] has
        passed; returns the number of frames drawn."""
        from craneassist.bridge import schema
        from craneassist.bridge.nodes.transport import (
            StopSignal,
            open_session,
            session_config,
        )
        from craneassist.errors import require

        zenoh = require("zenoh", "bridge")
        stop = stop or StopSignal().event
        drops = schema.DropCounter()
        poll = 0.25 / self.tc.tick_hz
        end = None if duration is None else time.monotonic() + duration
        with open_session(session_config(self.tc)) as session:
            subs = {
                k: session.declare_subscriber(self.tc.key(k), zenoh.handlers.RingChannel(1))
                for k in KEYS
            }
            log.info("view of %s on %s", self.tc.key(""), ", ".join(self.tc.connect) or "(no hub)")
            cam = out = None
            inputs: dict[str, object] = {}
            while not stop.is_set() and (end is None or time.monotonic() < end):
                s = subs["state"].try_recv()
                if s is None:
                    stop.wait(poll)
                    continue
                t_recv = time.monotonic()
                state = drops.decode("state", schema.decode_state, s.payload.to_bytes())
                s = subs["camera"].try_recv()
                if s is not None:
                    cam = drops.decode("camera", schema.decode_camera, s.payload.to_bytes())
                s = subs["cmd/out"].try_recv()
                if s is not None:
                    out = (
                        drops.decode("cmd/out", schema.decode_command, s.payload.to_bytes()) or out
                    )
                for src in ("operator", "agent"):
                    s = subs[f"cmd/{src}"].try_recv()
                    if s is not None:
                        msg = drops.decode(
                            f"cmd/{src}", schema.decode_command, s.payload.to_bytes()
                        )
                        if msg is not None:
                            inputs[src] = msg
                if state is None:
                    continue
                self.draw(state, cam, out, inputs)
                inputs = {}
                self.latency.append(time.monotonic() - t_recv)
            for sub in subs.values():
                sub.undeclare()
        if drops.total:
            log.warning("view dropped malformed messages: %s", dict(drops.counts))
        return self.frames

    def draw(self, state, camera=None, out=None, inputs: dict | None = None) -> None:
        """One frame: a decoded ``StateMsg``, the newest camera image (2, 64, 64), the
        newest ``cmd/out`` ``CommandMsg`` and the source commands that arrived since the
        last frame (source name -> ``CommandMsg``)."""
        sc = self.scene
        sc.set_tick(self.frames, stamp=state.stamp)
        info = state.info or {}
        episode = info.get("episode")
        if self.frames == 0 or (episode is not None and episode != self._episode):
            sc.clear_paths()
            if episode is not None:
                sc.event(f"episode {episode}")
            self._episode = episode
        target = info.get("target")
        if target is not None and (self._target is None or (target != self._target).any()):
            sc.log_target(target)
            self._target = target
        poses = self.kin.link_poses(state.q, state.grapple_yaw, state.grip_opening)
        sc.log_crane(poses)
        grapple = info.get("grapple_pos")
        if grapple is None and "grapple_head" in poses:
            grapple = poses["grapple_head"][0]
        sc.log_paths(state.tip, grapple)
        if info.get("grasp_point") is not None:
            sc.log_grasp_point(info["grasp_point"])
        if camera is not None:
            sc.log_camera(camera)
        sc.log_opening(state.grip_opening)
        if out is not None:
            source = out.source or "none"
            sc.log_command(out.cmd)
            sc.log_status(source, out.limited, state.estop)
            if source != self._source:
                sc.event(f"{source} drives")
                self._source = source
        else:
            sc.log_status(estop=state.estop)
        for name, msg in (inputs or {}).items():
            sc.log_input(name, msg.cmd)
        if state.mode != self._mode:
            sc.event(f"mode {state.mode}")
            self._mode = state.mode
        if state.estop != self._estop:
            if self._estop is not None or state.estop:
                sc.event(
                    "e-stop latched" if state.estop else "e-stop released",
                    level="WARN" if state.estop else "INFO",
                )
            self._estop = state.estop
        self.frames += 1

    def close(self) -> None:
        """Flush the recording and stop a served viewer (idempotent)."""
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None
        if self.viewer is not None:
            self.viewer.close()


def run_bridge_view(
    tc: TransportConfig,
    target: str | Path = "web",
    zones=None,
    stop: threading.Event | None = None,
    duration: float | None = None,
    **kwargs,
) -> int:
    """Draw the crane on the wire of ``tc`` to ``target`` until ``stop`` or ``duration`` [s];
    returns the frames drawn. A served web viewer's page is logged (INFO)."""
    view = BridgeView(tc, target, zones=zones, **kwargs)
    try:
        return view.run(stop, duration)
    finally:
        view.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m craneassist.view.bridge [options]``."""
    from craneassist.argtypes import HelpFormatter, description

    parser = argparse.ArgumentParser(
        prog="python -m craneassist.view.bridge",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
