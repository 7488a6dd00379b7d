"""Zenoh session set-up shared by every bridge node: endpoints, mode, scouting, shutdown.

By default every node is a peer on loopback with multicast scouting off; the mixer listens
on :data:`DEFAULT_HUB` and the other nodes connect to it (gossip over that link lets them
find each other, so messages go directly between the nodes that exchange them).

Every process that opens a session through :func:`session_config` runs zenoh's async
runtimes on one shared pool of two threads (``ZENOH_RUNTIME``, set unless the environment
already sets it): by default each runtime (rx, tx, acceptor, net, app) starts a pool of its
own, and a command's hops between them can each cost a thread wake-up.

This module imports only the standard library at module level; zenoh is imported when a
session configuration is built.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
from typing import Any

from craneassist.bridge.config import TransportConfig, check_crane_id, check_endpoint
from craneassist.errors import InvalidInput, require

log = logging.getLogger(__name__)

DEFAULT_HUB = "tcp/127.0.0.1:7447"
#: the key of the e-stop reset under --tls (only the operator may put it); without --tls a
#: reset is ``{"reset": true}`` on ``estop`` itself
RESET_KEY = "estop/reset"
#: zenoh's runtimes on one pool of two threads (read once, when the process opens its first session)
ZENOH_RUNTIME = (
    "(app: (worker_threads: 2), acc: (handover: app), tx: (handover: app), "
    "rx: (handover: app), net: (handover: app))"
)
#: the highest tick rate a node accepts [Hz]
MAX_RATE_HZ = 1000.0

__all__ = [
    "DEFAULT_HUB",
    "RESET_KEY",
    "MAX_RATE_HZ",
    "ZENOH_RUNTIME",
    "StopSignal",
    "add_tls_options",
    "add_transport_options",
    "announce",
    "estop_request",
    "reset_key",
    "crane_id",
    "endpoint",
    "open_session",
    "rate_hz",
    "session_config",
    "setup_logging",
    "transport_from_args",
    "wait_matched",
]


# -- argparse types ---------------------------------------------------------------------------
def endpoint(text: str) -> str:
    """A zenoh endpoint ``<protocol>/<address>`` (``tcp/127.0.0.1:7447``), checked before use."""
    try:
        return check_endpoint(text)
    except InvalidInput as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def crane_id(text: str) -> str:
    """A crane id: letters, digits, ``_``, ``-`` and ``.`` (it becomes one key chunk)."""
    try:
        return check_crane_id(text)
    except InvalidInput as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def rate_hz(text: str) -> float:
    """A tick rate in (0, 1000] Hz."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (0.0 < value <= MAX_RATE_HZ):
        raise argparse.ArgumentTypeError(f"must lie in (0, {MAX_RATE_HZ:g}] Hz, got {text!r}")
    return value


def add_transport_options(
    parser: argparse.ArgumentParser,
    *,
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    rate: bool = False,
) -> None:
    """The options every node shares: crane id, endpoints, zenoh mode, transport, TLS.

    ``listen`` and ``connect`` are the node's default endpoints; ``rate`` adds ``--rate``.
    """
    g = parser.add_argument_group("transport")
    g.add_argument(
        "--crane-id",
        type=crane_id,
        default="crane1",
        help="the key prefix craneassist/<id>/ of every message",
    )
    g.add_argument(
        "--listen",
        type=endpoint,
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default: {', '.join(listen) or 'tcp/127.0.0.1:0'})",
    )
    g.add_argument(
        "--connect",
        type=endpoint,
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default: {', '.join(connect) or 'none'})",
    )
    g.add_argument(
        "--zenoh-mode", choices=["peer", "client"], default="peer", help="zenoh session mode"
    )
    g.add_argument(
        "--lowlatency",
        action="store_true",
        help="zenoh's low-latency unicast transport (QoS priorities off) instead of the standard one",
    )
    if rate:
        g.add_argument("--rate", type=rate_hz, default=20.0, help="tick rate [Hz]")
    add_tls_options(parser)
    parser.set_defaults(listen_default=list(listen), connect_default=list(connect))


def existing_dir(text: str) -> str:
    """A path to a directory that exists."""
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"no such directory: {text!r}")
    return text


def add_tls_options(parser: argparse.ArgumentParser) -> None:
    """``--tls DIR`` and ``--acl FILE``."""
    g = parser.add_argument_group("authentication")
    g.add_argument(
        "--tls",
        type=existing_dir,
        default=None,
        metavar="DIR",
        help="certificates made by 'craneassist bridge keys': mutual TLS on every link "
        "and access control by role (default: unauthenticated)",
    )
    g.add_argument(
        "--acl",
        type=argparse_file,
        default=None,
        metavar="FILE",
        help="access-control rules (zenoh JSON5) instead of the shipped acl.json5; needs --tls",
    )


def argparse_file(text: str) -> str:
    """A path to a file that exists."""
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"no such file: {text!r}")
    return text


def secure_endpoint(text: str) -> str:
    """``text`` with a ``tcp/`` protocol replaced by ``tls/`` (a default endpoint under --tls)."""
    return "tls/" + text[4:] if text.startswith("tcp/") else text


def transport_from_args(args: argparse.Namespace, role: str | None = None) -> TransportConfig:
    """The :class:`TransportConfig` of parsed :func:`add_transport_options` options for a
    node of ``role``; under ``--tls`` the default endpoints are ``tls/``.

    Raises:
        InvalidInput: naming the option (an endpoint that is not tls/ under --tls, a
            certificate missing from the --tls directory, --acl without --tls).
    """
    tls = getattr(args, "tls", None)
    listen = args.listen if args.listen is not None else args.listen_default
    connect = args.connect if args.connect is not None else args.connect_default
    if tls is not None:
        from craneassist.bridge.tls import check_tls_dir

        check_tls_dir(tls, role or "")
        if args.listen is None:
            listen = [secure_endpoint(e) for e in listen]
        if args.connect is None:
            connect = [secure_endpoint(e) for e in connect]
    elif getattr(args, "acl", None) is not None:
        raise InvalidInput(
            "--acl: access control needs --tls DIR (certificates tell the peers apart)"
        )
    try:
        return TransportConfig(
            crane_id=args.crane_id,
            mode=args.zenoh_mode,
            listen=tuple(listen),
            connect=tuple(connect),
            tick_hz=getattr(args, "rate", 20.0),
            lowlatency=args.lowlatency,
            tls=tls,
            role=role,
            acl=getattr(args, "acl", None),
        )
    except InvalidInput as exc:
        text = str(exc)
        for name in ("listen", "connect"):
            if text.startswith(name + " "):
                raise InvalidInput("--" + text) from None
        raise


# -- sessions ---------------------------------------------------------------------------------
def session_config(tc: TransportConfig, extra: dict[str, Any] | None = None):
    """A ``zenoh.Config``: peer (or client) mode, the given endpoints, multicast scouting off.

    ``extra`` maps further config keys to JSON-ready values (set last). Also sets
    ``ZENOH_RUNTIME`` (one shared pool of two threads) unless it is set already; zenoh reads
    it when the process opens its first session.

    Raises:
        InvalidInput: zenoh rejects a setting (the message names it).
    """
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    zenoh = require("zenoh", "bridge")
    conf = zenoh.Config()
    listen = list(tc.listen)
    if not listen and tc.mode == "peer":
        # loopback only, any free port; gossip advertises it
        listen = ["tls/127.0.0.1:0" if tc.secure else "tcp/127.0.0.1:0"]
    items: dict[str, Any] = {
        "mode": tc.mode,
        "scouting/multicast/enabled": bool(tc.multicast_scouting),
        "listen/endpoints": listen,
        "connect/endpoints": list(tc.connect),
    }
    if tc.lowlatency:
        items["transport/unicast/lowlatency"] = True
        items["transport/unicast/qos/enabled"] = False  # required by lowlatency
    if tc.tls is not None:
        from craneassist.bridge.tls import acl_settings, tls_settings

        items["transport/link/tls"] = RawJson5(tls_settings(tc.tls, tc.role or ""))
        items["access_control"] = RawJson5(acl_settings(tc.acl))
    items.update(extra or {})
    for key, value in items.items():
        text = value if isinstance(value, RawJson5) else json.dumps(value)
        try:
            conf.insert_json5(key, text)
        except Exception as exc:  # zenoh.ZError: the message says what is wrong
            shown = (
                (tc.acl or "the shipped acl.json5") if key == "access_control" else str(text)[:200]
            )
            raise InvalidInput(f"zenoh rejects {key} ({shown}): {_short(exc)}") from None
    return conf


def reset_key(tc: TransportConfig) -> str:
    """Where this node publishes an e-stop reset: :data:`RESET_KEY` under --tls, else ``estop``."""
    return RESET_KEY if tc.secure else "estop"


def estop_request(tc: TransportConfig, key: str, latch: bool, counters) -> bool | None:
    """A decoded e-stop message on ``key`` (``estop`` or :data:`RESET_KEY`): True latches,
    False resets, None when refused (a reset on ``estop`` under --tls, where only
    :data:`RESET_KEY`, the operator's, may release it; counted in ``counters``)."""
    if latch is False and key != RESET_KEY and tc.secure:
        counters.drop(
            key, "reset not allowed", f"under --tls only {RESET_KEY} (the operator's) resets"
        )
        return None
    return latch


def announce(tc: TransportConfig, node: str) -> None:
    """Log how the node is reachable, and warn where it authenticates nobody."""
    where = ", ".join([*tc.listen, *tc.connect]) or "(no endpoint)"
    if tc.secure:
        log.info("%s on %s: mutual TLS as %r, access control by role", node, where, tc.role)
    else:
        log.warning(
            "%s on %s is UNAUTHENTICATED: any program that reaches these endpoints can command "
            "the crane; start every node with --tls DIR (craneassist bridge keys --out DIR)",
            node,
            where,
        )


class RawJson5(str):
    """A JSON5 text passed to zenoh as it is (a config file's contents), not re-encoded."""


def open_session(conf):
    """``zenoh.open(conf)``; a failure to listen or connect raises :class:`InvalidInput`."""
    zenoh = require("zenoh", "bridge")
    try:
        return zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError: address in use, unreachable hub, bad certificate
        raise InvalidInput(f"cannot open the zenoh session: {_short(exc)}") from None


def _short(exc: BaseException) -> str:
    """zenoh's error text without its Rust source locations."""
    text = str(exc)
    for marker in (" at /", " at src/"):
        if marker in text:
            text = text.split(marker)[0]
    return text.strip()


def wait_matched(publishers, timeout: float, stop: threading.Event | None = None) -> bool:
    """Wait until every publisher has a matching subscriber (the link is up and the
    subscriber's declaration has arrived), at most ``timeout`` [s]; returns whether they all do."""
    import time

    end = time.monotonic() + timeout
    pending = list(publishers)
    while pending:
        pending = [p for p in pending if not p.matching_status.matching]
        if not pending:
            return True
        if time.monotonic() >= end or (stop is not None and stop.is_set()):
            return False
        time.sleep(0.01)
    return True


class StopSignal:
    """SIGTERM and SIGINT set :attr:`event`; loops poll it and the ``with`` block closes the
    session (handlers are installed only from the main thread)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: self.event.set())

    def __bool__(self) -> bool:
        return self.event.is_set()


def setup_logging() -> None:
    """INFO-level logging to stderr for a node run from the command line, unless the
    application has configured logging already."""
    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s: %(message)s"
        )
