"""Run the operator node: keyboard teleop in a terminal, or a scripted operator profile
replayed on cmd/operator (with the deadman), mode and estop.

Without ``--profile`` the node reads single key presses from its terminal; a key holds the
deadman for ``--hold`` seconds, so the crane stops when the operator lets go.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from typing import TYPE_CHECKING

from craneassist.argtypes import existing_file, positive_float
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options

if TYPE_CHECKING:
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.profile import OperatorProfile

log = logging.getLogger(__name__)

#: how long, at most, a profile waits for the mixer's subscribers before the first segment [s]
LINK_WAIT = 5.0


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, connect=(DEFAULT_HUB,))
    parser.add_argument(
        "--profile",
        type=existing_file,
        default=None,
        help="scripted operator profile (TOML or JSON); without it: keyboard teleop",
    )
    parser.add_argument("--loop", action="store_true", help="replay the profile forever")
    parser.add_argument(
        "--speed", type=positive_float, default=0.5, help="keyboard tip speed [m/s]"
    )
    parser.add_argument(
        "--hold",
        type=positive_float,
        default=0.25,
        help="keyboard: how long a key press holds the deadman [s]",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args
    from craneassist.bridge.profile import OperatorProfile

    setup_logging()
    tc = transport_from_args(args, "operator")
    if args.profile:
        run_operator_profile(tc, OperatorProfile.from_file(args.profile), loop=args.loop)
        return 0
    from craneassist.bridge.nodes.keyboard import run_operator_keyboard

    return run_operator_keyboard(tc, speed=args.speed, hold=args.hold)


def run_operator_profile(
    tc: TransportConfig,
    profile: OperatorProfile,
    stop: threading.Event | None = None,
    loop: bool = False,
) -> int:
    """Replay a scripted operator profile on ``cmd/operator`` (and ``mode``/``estop``);
    returns the number of commands published."""
    from craneassist.bridge import schema
    from craneassist.bridge.nodes.diag import DiagReporter
    from craneassist.bridge.nodes.transport import (
        StopSignal,
        announce,
        open_session,
        reset_key,
        session_config,
        wait_matched,
    )

    stop = stop or StopSignal().event
    counters = schema.DropCounter()
    with open_session(session_config(tc)) as session:
        pub = session.declare_publisher(tc.key("cmd/operator"), express=True)
        mode_pub = session.declare_publisher(tc.key("mode"))
        estop_pub = session.declare_publisher(tc.key("estop"))
        reset_pub = session.declare_publisher(tc.key(reset_key(tc)))
        diag = DiagReporter(session, tc.key("diag/operator"), "operator", counters)
        needed = [pub]
        needed += [mode_pub] if any(g.mode is not None for g in profile.segments) else []
        needed += [estop_pub] if any(g.estop is True for g in profile.segments) else []
        needed += [reset_pub] if any(g.estop is False for g in profile.segments) else []
        if not wait_matched(needed, LINK_WAIT, stop):  # the first segment's messages would be lost
            log.warning(
                "no subscriber for the operator's messages after %g s; starting anyway", LINK_WAIT
            )
        announce(tc, "operator")
        log.info("operator profile: %d segments, %.1f s", len(profile.segments), profile.duration)
        t0 = time.monotonic()
        last = None
        n = 0
        while not stop.is_set():
            diag.tick()
            t = time.monotonic() - t0
            if t >= profile.duration:
                if not loop:
                    break
                t0, t, last = time.monotonic(), 0.0, None
            seg = profile.segment_at(t)
            if seg is not last and seg is not None:
                if seg.mode is not None:
                    mode_pub.put(schema.encode_mode(seg.mode))
                    counters.count("mode")
                if seg.estop is not None:
                    (estop_pub if seg.estop else reset_pub).put(schema.encode_estop(seg.estop))
                    counters.count("estop latch" if seg.estop else "estop reset")
                last = seg
            if seg is not None:
                pub.put(schema.encode_command(seg.cmd, time.time(), deadman=seg.deadman, seq=n))
                counters.count("published")
                n += 1
            pause = (
                max(0.0, t0 + (n + 1) / profile.rate - time.monotonic())
                if seg
                else 1.0 / profile.rate
            )
            stop.wait(pause)
        diag.close()
    return n
