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
    from craneassist.bridge.crane_fence import CraneFence
    from craneassist.bridge.geofence import GeoFence

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, listen=(DEFAULT_HUB,), rate=True)
    parser.add_argument(
        "--zones",
        type=existing_file,
        default=None,
        help="geo-fence zone file (TOML, or YAML with PyYAML): the whole crane kept out, on "
        "states one tick plus transport old; none: no fence",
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
        "--supervision",
        type=positive_float,
        default=None,
        metavar="SECONDS",
        help="supervised autonomy: the agent drives only while the operator's messages (its "
        "heartbeat, deadman or not) are this recent; default: the agent drives alone",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="stop after this many seconds (default: until Ctrl-C)",
    )
    parser.add_argument(
        "--clock-tolerance",
        type=positive_float,
        default=0.05,
        help="how far in the future a command's stamp may lie [s] (clock offset between hosts)",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.config import ArbiterConfig
    from craneassist.bridge.crane_fence import CraneFence
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    tc = transport_from_args(args, "mixer")
    fence = CraneFence.from_file(args.zones).for_mixer() if args.zones else None
    res = run_mixer(
        tc,
        ArbiterConfig(mode=args.mode, alpha=args.alpha, supervision=args.supervision),
        fence,
        duration=args.duration,
        clock_tolerance=args.clock_tolerance,
    )
    print(json.dumps(res), flush=True)
    return 0


def run_mixer(
    tc: TransportConfig,
    arbiter_config: ArbiterConfig | None = None,
    fence: GeoFence | CraneFence | None = None,
    stop: threading.Event | None = None,
    duration: float | None = None,
    clock_tolerance: float = 0.05,
) -> dict:
    """Arbiter + fence between ``cmd/operator``, ``cmd/agent`` and ``cmd/out``; a
    whole-crane fence gets the crane's ``state`` and ``terrain``.

    Publishes ``cmd/out`` on every accepted command and at every tick (stale -> explicit
    zero, source "none"), and its counters on ``diag/mixer``. Returns the final counters
    (``dropped``, ``reasons``, ``accepted``, ``events``, ``published``).

    A source command older than its source's timeout by its own stamp (the sender's wall
    clock against this one), or stamped more than ``clock_tolerance`` [s] in the future, is
    dropped: commands queued while this node was stalled are never passed on.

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
    from craneassist.bridge.nodes.diag import DiagReporter
    from craneassist.bridge.nodes.transport import (
        RESET_KEY,
        StopSignal,
        announce,
        estop_request,
        open_session,
        session_config,
    )
    from craneassist.errors import InvalidInput, require

    zenoh = require("zenoh", "bridge")
    stop = stop or StopSignal().event
    if fence is not None:
        fence.warm_up()  # the first command the fence limits is answered within a tick
    mixer = Mixer(Arbiter(arbiter_config), fence)
    timeouts = {c.name: c.timeout for c in mixer.arbiter.config.sources}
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
        diag = DiagReporter(
            session,
            tc.key("diag/mixer"),
            "mixer",
            drops,
            lambda: {
                "published": published,
                "mode": mixer.arbiter.mode,
                "estop": mixer.arbiter.estopped,
            },
        )

        def publish(now: float) -> None:  # caller holds the lock
            nonlocal published
            o = mixer.output(now)
            source = o.source if o.source in ("operator", "agent", "blend") else "none"
            if o.limited:
                drops.count("limited")
            out.put(
                schema.encode_command(
                    o.cmd,
                    time.time(),
                    source=source,
                    limited=o.limited,
                    ref=o.arbitration.stamp,
                    seq=published,
                )
            )
            published += 1

        def on_command(key: str):
            src = key.split("/")[1]

            timeout = timeouts[src]

            def cb(sample) -> None:
                msg = drops.decode(key, schema.decode_command, sample.payload.to_bytes())
                if msg is None:
                    return
                age = time.time() - msg.stamp  # the sender's wall clock against this one
                if age > timeout:  # queued during a stall, or a sender whose clock lags
                    drops.drop(key, "stale", f"stamp {age:.3f} s old, more than {timeout:g} s")
                    return
                if age < -clock_tolerance:
                    drops.drop(key, "from the future", f"stamp {-age:.3f} s ahead of this clock")
                    return
                with lock:
                    now = time.monotonic()
                    if mixer.arbiter.estopped:
                        drops.drop(key, "estop latched", "commands are discarded until the reset")
                    mixer.arbiter.submit(
                        src, msg.cmd, now, deadman=bool(msg.deadman), stamp=msg.stamp
                    )
                    publish(now)

            return cb

        def on_state(sample) -> None:
            st = drops.decode("state", schema.decode_state, sample.payload.to_bytes())
            if st is not None:
                with lock:
                    try:
                        mixer.update_state(st)
                    except InvalidInput as exc:  # e.g. not the four joints the fence knows
                        drops.drop("state", "unusable state", str(exc))

        def on_terrain(sample) -> None:
            got = drops.decode("terrain", schema.decode_terrain, sample.payload.to_bytes())
            if got is not None:
                with lock:
                    mixer.update_terrain(got[1])

        def on_mode(sample) -> None:
            m = drops.decode("mode", schema.decode_mode, sample.payload.to_bytes())
            if m is not None:
                with lock:
                    mixer.arbiter.set_mode(m)

        def on_estop(key: str):
            def cb(sample) -> None:
                latch = drops.decode(key, schema.decode_estop, sample.payload.to_bytes())
                if latch is None or estop_request(tc, key, latch, drops) is None:
                    return
                with lock:
                    mixer.arbiter.estop() if latch else mixer.arbiter.reset_estop()
                    publish(time.monotonic())

            return cb

        direct = functools.partial(zenoh.handlers.Callback, indirect=False)
        subs = [
            session.declare_subscriber(tc.key(k), direct(on_command(k)))
            for k in ("cmd/operator", "cmd/agent")
        ]
        subs += [
            session.declare_subscriber(tc.key(k), cb)
            for k, cb in (
                ("state", on_state),
                ("terrain", on_terrain),
                ("mode", on_mode),
                ("estop", on_estop("estop")),
                (RESET_KEY, on_estop(RESET_KEY)),
            )
        ]
        announce(tc, "mixer")
        log.info(
            "mixer: mode %s, fence %s", mixer.arbiter.mode, "on" if fence is not None else "off"
        )
        next_tick = time.monotonic()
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
            diag.tick(now)
        for sub in subs:
            sub.undeclare()
        with lock:
            result = {**diag.close(), "published": published}
    return {k: result[k] for k in ("dropped", "reasons", "accepted", "events", "published")}
