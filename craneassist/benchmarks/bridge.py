"""Measure the Zenoh command round trip through the mixer node and the mixer's own cost per
command.

Round trip: this process publishes ``cmd/operator`` (deadman held), a mixer node in a
separate process (Arbiter + GeoFence) passes it on, and this process receives the
``cmd/out`` that carries the command's stamp (``ref``). Loopback, peer mode, multicast
scouting off. Measured paced (``--hz``, like a real teleop) and back to back.

Baseline, same run: a bare echo node in place of the mixer (zenoh and JSON only), paced the
same way: what the transport and the host's wake-ups cost without the mixer.

Mixer cost: Arbiter + GeoFence per command, in-process, in microseconds, with the tip far
from every zone (the fence is the identity) and pressed against the cab (the QP runs).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from craneassist.argtypes import (
    HelpFormatter,
    description,
    existing_file,
    positive_float,
    positive_int,
)

ZONES = """
[reach]
max = 8.0
[ground]
clearance = 0.3
[[keepout]]
name = "cab"
kind = "box"
min = [-1.5, -1.2, 0.0]
max = [1.0, 1.2, 3.2]
[[keepout]]
name = "tree"
kind = "cylinder"
center = [4.0, 3.0]
radius = 0.6
z = [-1.0, 20.0]
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(x: list[float]) -> tuple[float, float]:
    a = np.asarray(x) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def echo_node(endpoint: str, lowlatency: bool = False) -> None:
    """The transport floor: a node that answers every ``cmd/operator`` on ``cmd/out`` with
    ``{"ref": stamp}``, parsing only the stamp (no Arbiter, no GeoFence, no validation), from
    the subscriber's callback like the mixer. Runs until SIGTERM."""
    import zenoh

    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import StopSignal, session_config

    stop = StopSignal().event  # SIGTERM/SIGINT, as every node
    tc = TransportConfig(listen=(endpoint,), lowlatency=lowlatency)
    with zenoh.open(session_config(tc)) as session:
        out = session.declare_publisher(
            tc.key("cmd/out"), express=True, allowed_destination=zenoh.Locality.REMOTE
        )

        def cb(sample) -> None:
            out.put(json.dumps({"ref": json.loads(sample.payload.to_bytes())["stamp"]}).encode())

        sub = session.declare_subscriber(
            tc.key("cmd/operator"), zenoh.handlers.Callback(cb, indirect=False)
        )
        stop.wait()
        sub.undeclare()


def round_trip(
    n: int, hz: float | None, zones: Path, lowlatency: bool = False, echo: bool = False
) -> tuple[list[float], int]:
    """Round-trip times [s] of ``n`` commands (``hz`` None: back to back), and the losses;
    ``lowlatency``: zenoh's low-latency transport on both ends (``--lowlatency``); ``echo``:
    through :func:`echo_node` instead of the mixer (the transport alone)."""
    import zenoh

    from craneassist.bridge import schema
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import session_config
    from craneassist.kinematics.types import TipCommand

    port = _free_port()
    node = (
        ["-m", "craneassist.benchmarks.bridge", "--echo-node", f"tcp/127.0.0.1:{port}"]
        if echo
        else [
            "-m",
            "craneassist.bridge.nodes",
            "mixer",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--zones",
            str(zones),
        ]
    )
    mixer = subprocess.Popen(
        [sys.executable] + node + (["--lowlatency"] if lowlatency else []),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    tc = TransportConfig(connect=(f"tcp/127.0.0.1:{port}",), lowlatency=lowlatency)
    conf = session_config(tc)
    arrived: dict[float, float] = {}
    got = threading.Event()
    pending: list[float | None] = [None]

    def on_out(sample) -> None:
        t = time.perf_counter()
        ref = json.loads(sample.payload.to_bytes()).get("ref")
        if ref is not None and ref not in arrived:
            arrived[ref] = t
            if ref == pending[0]:
                got.set()

    try:
        with zenoh.open(conf) as session:
            # indirect=False: stamp the arrival on zenoh's network thread, not after a hop to
            # a Python thread (the default), which would add a wake-up to every measurement
            sub = session.declare_subscriber(
                tc.key("cmd/out"), zenoh.handlers.Callback(on_out, indirect=False)
            )
            pub = session.declare_publisher(tc.key("cmd/operator"), express=True)
            state = session.declare_publisher(tc.key("state"))
            st = schema.StateMsg(0.0, np.zeros(4), np.zeros(4), np.array([5.0, 0.0, 2.0]))
            end = time.monotonic() + 20
            while not arrived and time.monotonic() < end:  # wait for the link and the first tick
                state.put(st.to_json())
                pub.put(schema.encode_command(TipCommand(), time.time(), deadman=True))
                time.sleep(0.1)
            if not arrived:
                raise RuntimeError(
                    f"mixer did not answer: {mixer.stderr.read() if mixer.poll() else ''}"
                )
            time.sleep(0.2)
            sent: dict[float, float] = {}
            rng = np.random.default_rng(0)
            for i in range(n):
                stamp = time.time() + i * 1e-6  # unique
                cmd = TipCommand(v_tip=rng.uniform(-0.5, 0.5, 3))
                got.clear()
                pending[0] = stamp
                sent[stamp] = time.perf_counter()
                pub.put(schema.encode_command(cmd, stamp, deadman=True))
                if hz is None:
                    got.wait(0.5)
                else:
                    time.sleep(max(0.0, sent[stamp] + 1.0 / hz - time.perf_counter()))
            time.sleep(0.3)
            del sub
    finally:
        mixer.terminate()
        mixer.wait(timeout=10)
    rtt = [arrived[s] - t for s, t in sent.items() if s in arrived]
    return rtt, n - len(rtt)


def mixer_cost(n: int, zones: Path) -> dict[str, float]:
    """Median Arbiter + GeoFence time per command [us] for a tip far away and one at the cab."""
    from craneassist.bridge import Arbiter, GeoFence, Mixer
    from craneassist.kinematics.types import TipCommand

    out = {}
    for label, tip, v in (
        ("identity (far from zones)", (5.0, -2.0, 2.5), (0.3, 0.1, 0.0)),
        ("QP active (pushing the cab)", (1.3, 0.0, 1.5), (-0.8, 0.2, 0.0)),
    ):
        m = Mixer(Arbiter(), GeoFence.from_file(zones))
        m.update_tip(tip)
        cmd = TipCommand(v_tip=v)
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            m.arbiter.submit("operator", cmd, i * 1e-3, deadman=True)
            o = m.output(i * 1e-3)
            times.append(time.perf_counter() - t0)
        assert o.limited == label.startswith("QP")
        out[label] = float(np.median(times) * 1e6)
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-n", type=positive_int, default=500, help="commands per round-trip run")
    parser.add_argument(
        "--hz", type=positive_float, default=50.0, help="pace of the paced run [Hz]"
    )
    parser.add_argument(
        "--zones",
        type=existing_file,
        default=None,
        help="zone file (default: a reach limit, ground clearance, a cab box and a tree)",
    )
    parser.add_argument(
        "--echo-node", metavar="ENDPOINT", help=argparse.SUPPRESS
    )  # the baseline's node
    parser.add_argument("--lowlatency", action="store_true", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    if args.echo_node:
        echo_node(args.echo_node, args.lowlatency)
        return 0
    with tempfile.TemporaryDirectory() as d:
        zones = args.zones
        if zones is None:
            zones = Path(d) / "zones.toml"
            zones.write_text(ZONES)
        print(
            f"craneassist bench bridge  (python {sys.version.split()[0]}, {os.cpu_count()} CPUs; "
            "separate processes over loopback, express=True)"
        )
        cost = mixer_cost(5000, zones)
        print("mixer per-command cost, Arbiter + GeoFence, in-process (median):")
        for k, v in cost.items():
            print(f"  {k:<30} {v:8.1f} us")
        print(
            f"round trip operator publish -> mixer -> cmd/out received, n = {args.n} "
            "(target p50 <= 1 ms, p99 <= 3 ms):"
        )
        runs = [
            (f"paced at {args.hz:g} Hz", args.hz, False, False),
            ("back to back", None, False, False),
            ("paced, --lowlatency", args.hz, True, False),
            ("baseline: bare echo, paced", args.hz, False, True),
        ]
        p50s = []
        for label, hz, ll, echo in runs:
            rtt, lost = round_trip(args.n, hz, zones, lowlatency=ll, echo=echo)
            p50, p99 = _pct(rtt)
            p50s.append(p50)
            ok = "" if echo else f"   ({'meets' if p50 <= 1.0 and p99 <= 3.0 else 'misses'} target)"
            print(
                f"  {label:<27} p50 {p50:6.3f} ms   p99 {p99:6.3f} ms   max {max(rtt) * 1e3:6.2f} ms   "
                f"lost {lost}{ok}"
            )
        print(f"  paced p50, --lowlatency / standard transport: {p50s[2] / p50s[0]:.2f}")
        print(
            f"  paced p50, mixer / bare echo (the same transport, no Arbiter, GeoFence or "
            f"validation): {p50s[0] / p50s[3]:.2f} (+{p50s[0] - p50s[3]:.3f} ms)"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="craneassist bench bridge",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
