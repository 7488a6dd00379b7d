"""Run the mixer node: it arbitrates the operator's and the agent's tip-velocity commands,
passes the result through the geo-fence and publishes it on cmd/out at every command and
every tick, an explicit zero when no source is fresh.

The mixer is the hub of a default set-up: it listens on ``tcp/127.0.0.1:7447`` and the other
nodes connect to it.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import threading
import time
from typing import TYPE_CHECKING

from craneassist.argtypes import existing_file, positive_float, unit_interval
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options

if TYPE_CHECKING:
    from craneassist.bridge.config import ArbiterConfig, TransportConfig
    from craneassist.bridge.geofence import GeoFence

log = logging.getLogger(__name__)

#: how often the node publishes and logs its counters [s]
STATS_PERIOD = 0.5


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, listen=(DEFAULT_HUB,), rate=True)
    parser.add_argument(
        "--zones",
        type=existing_file,
        default=None,
        help="geo-fence zone file (TOML, or YAML with PyYAML); none: no fence",
    )
    parser.add_argument(
        "--mode",
        choices=["manual", "auto", "shared"],
        default="auto",
        help="start mode of the arbiter",
    )
    parser.add_argument(
        "--alpha",
        type=unit_interval,
        default=0.5,
        help="operator authority in shared mode at zero operator input",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="stop after this many seconds (default: until Ctrl-C)",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.config import ArbiterConfig
    from craneassist.bridge.geofence import GeoFence
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    tc = transport_from_args(args)
    fence = GeoFence.from_file(args.zones) if args.zones else None
    res = run_mixer(
        tc, ArbiterConfig(mode=args.mode, alpha=args.alpha), fence, duration=args.duration
    )
    print(json.dumps(res), flush=True)
    return 0


def run_mixer(
    tc: TransportConfig,
    arbiter_config: ArbiterConfig | None = None,
    fence: GeoFence | None = None,
    stop: threading.Event | None = None,
    duration: float | None = None,
) -> dict:
    """Arbiter + GeoFence between ``cmd/operator``, ``cmd/agent`` and ``cmd/out``.

    Publishes ``cmd/out`` on every accepted command and at every tick (stale -> explicit
    zero, source "none"), and its counters on ``mixer/stats`` every :data:`STATS_PERIOD`.
    Returns the final drop/accept counts.

    A command is answered in the subscriber's callback itself: decode, Arbiter + GeoFence
    (~0.1 ms), and one ``put``; handing it to the main loop through a queue would cost a
    thread wake-up per command. Nothing in the callback blocks: the ``cmd/out`` publisher
    drops instead of waiting on a full queue (``CongestionControl.DROP``, a stale command is
    worthless) and sends only to remote sessions (``Locality.REMOTE``: no re-entrant local
    delivery). A lock serialises the callbacks and the tick, so the Arbiter sees one
    monotonic clock.
    """
    from craneassist.bridge import schema
    from craneassist.bridge.arbiter import Arbiter
    from craneassist.bridge.mixer import Mixer
    from craneassist.bridge.nodes.transport import StopSignal, open_session, session_config
    from craneassist.errors import require

    zenoh = require("zenoh", "bridge")
    stop = stop or StopSignal().event
    mixer = Mixer(Arbiter(arbiter_config), fence)
    drops = schema.DropCounter()
    lock = threading.Lock()
    period = 1.0 / tc.tick_hz
    published = 0
    end = None if duration is None else time.monotonic() + duration
    with open_session(session_config(tc)) as session:
        out = session.declare_publisher(
            tc.key("cmd/out"),
            express=True,
            congestion_control=zenoh.CongestionControl.DROP,
            allowed_destination=zenoh.Locality.REMOTE,
        )
        stats = session.declare_publisher(tc.key("mixer/stats"))

        def publish(now: float) -> None:  # caller holds the lock
            nonlocal published
            o = mixer.output(now)
            source = o.source if o.source in ("operator", "agent", "blend") else "none"
            out.put(
                schema.encode_command(
                    o.cmd, time.time(), source=source, limited=o.limited, ref=o.arbitration.stamp
                )
            )
            published += 1

        def on_command(key: str):
            src = key.split("/")[1]

            def cb(sample) -> None:
                msg = drops.decode(key, schema.decode_command, sample.payload.to_bytes())
                if msg is None:
                    return
                with lock:
                    now = time.monotonic()
                    mixer.arbiter.submit(
                        src, msg.cmd, now, deadman=bool(msg.deadman), stamp=msg.stamp
                    )
                    publish(now)

            return cb

        def on_state(sample) -> None:
            st = drops.decode("state", schema.decode_state, sample.payload.to_bytes())
            if st is not None:
                with lock:
                    mixer.update_tip(st.tip)

        def on_mode(sample) -> None:
            m = drops.decode("mode", schema.decode_mode, sample.payload.to_bytes())
            if m is not None:
                with lock:
                    mixer.arbiter.set_mode(m)

        def on_estop(sample) -> None:
            latch = drops.decode("estop", schema.decode_estop, sample.payload.to_bytes())
            if latch is not None:
                with lock:
                    mixer.arbiter.estop() if latch else mixer.arbiter.reset_estop()
                    publish(time.monotonic())

        direct = functools.partial(zenoh.handlers.Callback, indirect=False)
        subs = [
            session.declare_subscriber(tc.key(k), direct(on_command(k)))
            for k in ("cmd/operator", "cmd/agent")
        ]
        subs += [
            session.declare_subscriber(tc.key(k), cb)
            for k, cb in (("state", on_state), ("mode", on_mode), ("estop", on_estop))
        ]
        log.info(
            "mixer on %s: mode %s, fence %s",
            ", ".join(tc.listen) or "(no listener)",
            mixer.arbiter.mode,
            "on" if fence is not None else "off",
        )
        next_tick = time.monotonic()
        next_stats = next_tick
        while not stop.is_set() and (end is None or time.monotonic() < end):
            stop.wait(max(0.0, next_tick - time.monotonic()))
            now = time.monotonic()
            if now >= next_tick:
                with lock:
                    now = time.monotonic()
                    publish(now)
                next_tick += period
                if next_tick < now:  # fell behind (a stall): do not burst to catch up
                    next_tick = now + period
            if now >= next_stats:
                with lock:
                    report = {
                        "dropped": dict(drops.counts),
                        "accepted": dict(drops.accepted),
                        "published": published,
                        "mode": mixer.arbiter.mode,
                        "estop": mixer.arbiter.estopped,
                        "last_reason": dict(drops.last_reason),
                    }
                stats.put(json.dumps(report).encode())
                next_stats = now + STATS_PERIOD
        for sub in subs:
            sub.undeclare()
        with lock:
            result = {
                "dropped": dict(drops.counts),
                "accepted": dict(drops.accepted),
                "published": published,
            }
    return result
