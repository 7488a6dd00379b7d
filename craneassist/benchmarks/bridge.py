"""Measure the Zenoh command round trip through the mixer node and the mixer's own cost per
command.

Round trip: this process publishes ``cmd/operator`` (deadman held), a mixer node in a
separate process (Arbiter + the whole-crane fence) passes it on, and this process receives the
``cmd/out`` that carries the command's stamp (``ref``). Loopback, peer mode, multicast
scouting off. Measured paced (``--hz``, like a real teleop) and back to back.

Baseline, same run: a bare echo node in place of the mixer (zenoh and JSON only), paced the
same way: what the transport and the host's wake-ups cost without the mixer.

Mixer cost: Arbiter + fence per command, in-process, in microseconds, with the crane far
from every zone (the fence is the identity) and pressed against the cab (the QP runs), for
the tip fence and the whole-crane fence (the mixer node's), and the whole-crane fence's
cost per state (its rows, computed at the state rate).

With --fuzz N, instead: N fuzzed payloads spread over every key of every node (a mixer, a
sim, an agent and an operator, all alive), and each node's count of those its decoder
refuses (docs/bridge.md, Wire format).

With --view, the paced round trip under a 20 Hz state and camera feed, without and with a
view node drawing it into an .rrd file, and how many of the states it drew; with --tls, the
paced round trip with every link mutual TLS (certificates made in a temporary directory).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import NamedTuple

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
kind = "urdf_box"
box = 2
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


class RoundTrip(NamedTuple):
    """One round-trip run: times [s] of the commands answered, commands lost, and with a
    view node the frames it drew of the states published while it ran."""

    rtt: list[float]
    lost: int
    frames: int | None = None
    states: int = 0


class _Feed:
    """``state`` and ``camera`` published at ``hz`` from a thread, as the sim node does."""

    def __init__(self, state_pub, camera_pub, hz: float = 20.0) -> None:
        from craneassist.bridge import schema

        self.pubs, self.period, self.sent = (state_pub, camera_pub), 1.0 / hz, 0
        self.image = schema.encode_camera(np.full((2, 64, 64), 0.5, np.float32))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from craneassist.bridge import schema

        q = np.array([0.0, 0.3, -0.6, 1.0])
        nxt = time.monotonic()
        while not self.stop.is_set():
            k = self.sent
            st = schema.StateMsg(
                time.time(), q + 1e-3 * (k % 100), np.zeros(4), np.array([5.0, 0.0, 2.0])
            )
            self.pubs[1].put(self.image)
            self.pubs[0].put(st.to_json())
            self.sent += 1
            nxt += self.period
            self.stop.wait(max(0.0, nxt - time.monotonic()))

    def close(self) -> int:
        self.stop.set()
        self.thread.join(5)
        return self.sent


def round_trip(
    n: int,
    hz: float | None,
    zones: Path,
    lowlatency: bool = False,
    echo: bool = False,
    tls: str | Path | None = None,
    view: str | Path | None = None,
    feed: bool = False,
) -> RoundTrip:
    """Round-trip times [s] of ``n`` commands (``hz`` None: back to back), and the losses;
    ``lowlatency``: zenoh's low-latency transport on both ends (``--lowlatency``); ``echo``:
    through :func:`echo_node` instead of the mixer (the transport alone); ``tls``: a
    certificate directory, every link mutual TLS (this process is the operator, its state
    feed the sim); ``feed``: ``state`` and a camera image at 20 Hz throughout, as a sim
    node; ``view``: an ``.rrd`` path, and a view node (``craneassist bridge view``) draws
    the feed there meanwhile (implies ``feed``)."""
    import signal

    import zenoh

    from craneassist.bridge import schema
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import session_config, wait_matched
    from craneassist.kinematics.types import TipCommand

    port = _free_port()
    proto = "tls" if tls else "tcp"
    hub = f"{proto}/127.0.0.1:{port}"
    secure = ["--tls", str(tls)] if tls else []
    if echo:
        node = ["-m", "craneassist.benchmarks.bridge", "--echo-node", hub]
    else:
        node = ["-m", "craneassist.bridge.nodes", "mixer", "--listen", hub, "--zones", str(zones)]
    mixer = subprocess.Popen(
        [sys.executable] + node + (["--lowlatency"] if lowlatency else []) + secure,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    viewer = None
    if view is not None:
        time.sleep(0.3)  # the hub listens first
        viewer = subprocess.Popen(
            [sys.executable, "-m", "craneassist.bridge.nodes", "view", "--connect", hub]
            + ["--view", str(view), "--zones", str(zones)]
            + secure,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        feed = True

    def tc(role: str) -> TransportConfig:
        return TransportConfig(
            connect=(hub,), lowlatency=lowlatency, tls=tls and str(tls), role=tls and role
        )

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

    frames, states = None, 0
    try:
        with (
            zenoh.open(session_config(tc("operator"))) as session,
            zenoh.open(session_config(tc("sim"))) as crane,
        ):
            key = tc("operator").key
            # indirect=False: stamp the arrival on zenoh's network thread, not after a hop to
            # a Python thread (the default), which would add a wake-up to every measurement
            sub = session.declare_subscriber(
                key("cmd/out"), zenoh.handlers.Callback(on_out, indirect=False)
            )
            pub = session.declare_publisher(key("cmd/operator"), express=True)
            state = crane.declare_publisher(key("state"), express=True)
            camera = crane.declare_publisher(key("camera"), express=True)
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
            if viewer is not None and not wait_matched([camera], 30):  # only the view takes it
                raise RuntimeError("the view node did not subscribe within 30 s")
            stream = _Feed(state, camera) if feed else None
            time.sleep(0.2 if stream is None else 1.0)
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
            if stream is not None:
                states = stream.close()
            if viewer is not None:
                viewer.send_signal(signal.SIGTERM)
                text, _ = viewer.communicate(timeout=30)
                m = re.search(r"(\d+) frames drawn", text or "")
                frames = int(m.group(1)) if m else 0
            del sub
    finally:
        for proc in (viewer, mixer):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
    rtt = [arrived[s] - t for s, t in sent.items() if s in arrived]
    return RoundTrip(rtt, n - len(rtt), frames, states)


#: Joint positions of the crane with its tip beside the cab's +x face, (4.62, 0, 2.16) m.
BESIDE_CAB = (0.0, 0.4, -1.55, 0.0)


def mixer_cost(n: int, zones: Path) -> dict[str, float]:
    """Median Arbiter + fence time per command [us], the tip fence and the whole-crane fence
    (the mixer node's), far from every zone and pushing the cab; and the whole-crane
    fence's time per state (its rows, at the state rate)."""
    from craneassist.bridge import Arbiter, GeoFence, Mixer, schema
    from craneassist.bridge.crane_fence import CraneFence
    from craneassist.kinematics.crane_model import CraneModel
    from craneassist.kinematics.types import TipCommand

    crane = CraneModel.default()
    beside = np.array(BESIDE_CAB)
    far = np.array([-2.0, 0.5, -0.9, 0.8])
    tip_fence, crane_fence = GeoFence.from_file(zones), CraneFence.from_file(zones).for_mixer()
    out = {}
    for label, fence, q, v in (
        ("tip fence, identity", tip_fence, far, (0.3, 0.1, 0.0)),
        ("tip fence, QP active", tip_fence, beside, (-2.5, 0.5, 0.0)),
        ("crane fence, identity", crane_fence, far, (0.3, 0.1, 0.0)),
        ("crane fence, QP active", crane_fence, beside, (-2.5, 0.5, 0.0)),
    ):
        m = Mixer(Arbiter(), fence)
        st = schema.StateMsg(0.0, q, np.zeros(4), crane.tip_position(q))
        m.update_state(st)
        cmd = TipCommand(v_tip=v)
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            m.arbiter.submit("operator", cmd, i * 1e-3, deadman=True)
            o = m.output(i * 1e-3)
            times.append(time.perf_counter() - t0)
        assert o.limited == label.endswith("QP active"), label
        out[label] = float(np.median(times) * 1e6)
    times = []
    for _ in range(max(20, n // 50)):
        t0 = time.perf_counter()
        crane_fence.at_state(beside, np.zeros(4))
        times.append(time.perf_counter() - t0)
    out["crane fence, per state (rows)"] = float(np.median(times) * 1e6)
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
        "--view",
        action="store_true",
        help="also the round trip with and without a view node drawing the 20 Hz state "
        "(needs the view extra)",
    )
    parser.add_argument(
        "--tls",
        action="store_true",
        help="also the round trip with every link mutual TLS (certificates made in a "
        "temporary directory)",
    )
    parser.add_argument(
        "--fuzz",
        type=positive_int,
        default=None,
        metavar="N",
        help="instead: N fuzzed payloads over every key of every node (mixer, sim, agent, "
        "operator alive), and each node's count of those its decoder refuses",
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
        if args.fuzz is not None:
            return _fuzz(args.fuzz, zones)
        print(
            f"craneassist bench bridge  (python {sys.version.split()[0]}, {os.cpu_count()} CPUs; "
            "separate processes over loopback, express=True)"
        )
        cost = mixer_cost(5000, zones)
        print("mixer cost, Arbiter + fence, in-process (median):")
        for k, v in cost.items():
            print(f"  {k:<32} {v:8.1f} us")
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
            res = round_trip(args.n, hz, zones, lowlatency=ll, echo=echo)
            p50s.append(_row(label, res, target=not echo)[0])
        print(f"  paced p50, --lowlatency / standard transport: {p50s[2] / p50s[0]:.2f}")
        print(
            f"  paced p50, mixer / bare echo (the same transport, no Arbiter, fence or "
            f"validation): {p50s[0] / p50s[3]:.2f} (+{p50s[0] - p50s[3]:.3f} ms)"
        )
        if args.view:
            _view_runs(args, zones, Path(d))
        if args.tls:
            _tls_runs(args, zones, Path(d), p50s[0])
    return 0


def _fuzz(n: int, zones: Path) -> int:
    """``--fuzz N``: the nodes under fuzzed payloads, every refused one counted."""
    from craneassist.bridge.fuzz import run_fuzz

    print(
        f"craneassist bench bridge --fuzz {n}: fuzzed payloads over every key, to a mixer "
        "(whole-crane fence), a sim, an agent and an operator over loopback"
    )
    rep = run_fuzz(n, zones=zones, progress=lambda k: print(f"  {k} sent", flush=True))
    print("payloads per key: sent, refused by the decoder, counted malformed by each node:")
    print("\n".join("  " + ln for ln in rep.table()))
    print(
        f"every refused payload counted by every node that decodes its key: "
        f"{'yes' if rep.every_drop_counted else 'NO'}; nodes alive: "
        + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in rep.alive.items())
        + "; still working after: "
        + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in rep.working.items())
        + f"; {rep.seconds:.0f} s"
    )
    ok = rep.every_drop_counted and all(rep.alive.values()) and all(rep.working.values())
    return 0 if ok else 1


def _row(label: str, res: RoundTrip, target: bool = True) -> tuple[float, float]:
    """Print one round-trip run's line; returns its (p50, p99) [ms]."""
    p50, p99 = _pct(res.rtt)
    ok = f"   ({'meets' if p50 <= 1.0 and p99 <= 3.0 else 'misses'} target)" if target else ""
    print(
        f"  {label:<27} p50 {p50:6.3f} ms   p99 {p99:6.3f} ms   max {max(res.rtt) * 1e3:6.2f} ms"
        f"   lost {res.lost}{ok}"
    )
    return p50, p99


def _view_runs(args: argparse.Namespace, zones: Path, tmp: Path) -> None:
    """The paced round trip with a 20 Hz state + camera feed, without and with a view node."""
    print(
        f"live view: paced at {args.hz:g} Hz, state + camera at 20 Hz from a sim-like feed, "
        "view node (craneassist bridge view) drawing into an .rrd file:"
    )
    bare = round_trip(args.n, args.hz, zones, feed=True)
    a = _row("without a view", bare)
    viewed = round_trip(args.n, args.hz, zones, view=tmp / "bench.rrd")
    b = _row("with a view", viewed)
    drawn = viewed.frames or 0
    print(
        f"  the view drew {drawn} frames of {viewed.states} states "
        f"({100.0 * drawn / max(viewed.states, 1):.1f} %); with / without: "
        f"p50 {b[0] / a[0]:.2f}, p99 {b[1] / a[1]:.2f}"
    )


def _tls_runs(args: argparse.Namespace, zones: Path, tmp: Path, plain_p50: float) -> None:
    """The paced round trip with every link mutual TLS, beside the plain run's p50."""
    from craneassist.bridge.tls import make_keys

    keys = tmp / "keys"
    make_keys(keys)
    print("mutual TLS (certificates of craneassist.bridge.keys in a temporary directory):")
    p50, _ = _row(f"paced at {args.hz:g} Hz, --tls", round_trip(args.n, args.hz, zones, tls=keys))
    print(f"  paced p50, --tls / plain tcp: {p50 / plain_p50:.2f} (+{p50 - plain_p50:.3f} ms)")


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
