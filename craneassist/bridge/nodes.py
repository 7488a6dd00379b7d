"""Zenoh nodes: ``craneassist bridge sim|agent|operator|mixer|all``.

Every node opens one session (``with zenoh.open(conf) as session``), so it closes cleanly on
Ctrl-C (SIGINT) or SIGTERM. By default every node is a peer on loopback with multicast
scouting off; the mixer listens on ``tcp/127.0.0.1:7447`` and the other nodes connect to it
(gossip over that link lets them find each other). ``--listen``/``--connect`` take other
endpoints for nodes on separate machines.

Keys (DESIGN.md, "Wire format") live under ``craneassist/<crane-id>/``; the mixer also
publishes ``mixer/stats`` (JSON: dropped and accepted message counts per key) twice a second.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.bridge import schema
from craneassist.bridge.arbiter import Arbiter
from craneassist.bridge.config import ArbiterConfig, TransportConfig
from craneassist.bridge.geofence import GeoFence
from craneassist.bridge.mixer import Mixer
from craneassist.bridge.profile import OperatorProfile
from craneassist.errors import InvalidInput, require
from craneassist.kinematics.types import TipCommand

DEFAULT_HUB = "tcp/127.0.0.1:7447"


# -- transport ------------------------------------------------------------------------------
def session_config(tc: TransportConfig):
    """A zenoh.Config: peer (or client) mode, the given endpoints, multicast scouting off."""
    zenoh = require("zenoh", "bridge")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(tc.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(tc.multicast_scouting)))
    listen = list(tc.listen)
    if not listen and tc.mode == "peer":
        listen = ["tcp/127.0.0.1:0"]  # loopback only, any free port; gossip advertises it
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(list(tc.connect)))
    return conf


class _Stop:
    """SIGTERM and SIGINT set an event; loops poll it and the ``with`` block closes the session."""

    def __init__(self) -> None:
        self.event = threading.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: self.event.set())

    def __bool__(self) -> bool:
        return self.event.is_set()


def _rx(q: queue.SimpleQueue, key: str):
    # Callbacks run on zenoh's threads: only copy the bytes and hand them over.
    def cb(sample) -> None:
        q.put((key, sample.payload.to_bytes(), time.monotonic()))

    return cb


# -- mixer ----------------------------------------------------------------------------------
def run_mixer(
    tc: TransportConfig,
    arbiter_config: ArbiterConfig | None = None,
    fence: GeoFence | None = None,
    stop: threading.Event | None = None,
    duration: float | None = None,
) -> dict:
    """Arbiter + GeoFence between ``cmd/operator``, ``cmd/agent`` and ``cmd/out``.

    Publishes ``cmd/out`` on every accepted command and at every tick (stale -> explicit
    zero, source "none"). Returns the final drop/accept counts.
    """
    zenoh = require("zenoh", "bridge")
    stop = stop or _Stop().event
    mixer = Mixer(Arbiter(arbiter_config), fence)
    drops = schema.DropCounter()
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    period = 1.0 / tc.tick_hz
    published = 0
    end = None if duration is None else time.monotonic() + duration
    with zenoh.open(session_config(tc)) as session:
        subs = [
            session.declare_subscriber(tc.key(k), _rx(inbox, k))
            for k in ("cmd/operator", "cmd/agent", "state", "mode", "estop")
        ]
        out = session.declare_publisher(tc.key("cmd/out"), express=True)
        stats = session.declare_publisher(tc.key("mixer/stats"))

        def publish(now: float) -> None:
            nonlocal published
            o = mixer.output(now)
            out.put(schema.encode_command(o.cmd, time.time(), source=o.source if o.source in
                    ("operator", "agent", "blend") else "none", limited=o.limited, ref=o.arbitration.stamp))
            published += 1

        next_tick = time.monotonic()
        next_stats = next_tick
        while not stop.is_set() and (end is None or time.monotonic() < end):
            try:
                key, payload, _ = inbox.get(timeout=max(0.0, next_tick - time.monotonic()))
            except queue.Empty:
                key = None
            now = time.monotonic()
            if key in ("cmd/operator", "cmd/agent"):
                msg = drops.decode(key, schema.decode_command, payload)
                if msg is not None:
                    src = key.split("/")[1]
                    mixer.arbiter.submit(src, msg.cmd, now, deadman=bool(msg.deadman), stamp=msg.stamp)
                    publish(now)
            elif key == "state":
                st = drops.decode(key, schema.decode_state, payload)
                if st is not None:
                    mixer.update_tip(st.tip)
            elif key == "mode":
                m = drops.decode(key, schema.decode_mode, payload)
                if m is not None:
                    mixer.arbiter.set_mode(m)
            elif key == "estop":
                latch = drops.decode(key, schema.decode_estop, payload)
                if latch is not None:
                    mixer.arbiter.estop() if latch else mixer.arbiter.reset_estop()
                    publish(now)
            if now >= next_tick:
                publish(now)
                next_tick += period
                if next_tick < now:  # fell behind (a stall): do not burst to catch up
                    next_tick = now + period
            if now >= next_stats:
                report = {"dropped": dict(drops.counts), "accepted": dict(drops.accepted),
                          "published": published, "mode": mixer.arbiter.mode,
                          "estop": mixer.arbiter.estopped, "last_reason": dict(drops.last_reason)}
                stats.put(json.dumps(report).encode())
                next_stats = now + 0.5
        del subs
    return {"dropped": dict(drops.counts), "accepted": dict(drops.accepted), "published": published}


# -- operator -------------------------------------------------------------------------------
def run_operator_profile(
    tc: TransportConfig, profile: OperatorProfile, stop: threading.Event | None = None, loop: bool = False
) -> int:
    """Replay a scripted operator profile on ``cmd/operator`` (and ``mode``/``estop``)."""
    zenoh = require("zenoh", "bridge")
    stop = stop or _Stop().event
    with zenoh.open(session_config(tc)) as session:
        pub = session.declare_publisher(tc.key("cmd/operator"), express=True)
        mode_pub = session.declare_publisher(tc.key("mode"))
        estop_pub = session.declare_publisher(tc.key("estop"))
        time.sleep(0.3)  # let the link to the mixer come up before the first segment
        t0 = time.monotonic()
        last = None
        n = 0
        while not stop.is_set():
            t = time.monotonic() - t0
            if t >= profile.duration:
                if not loop:
                    break
                t0, t, last = time.monotonic(), 0.0, None
            seg = profile.segment_at(t)
            if seg is not last and seg is not None:
                if seg.mode is not None:
                    mode_pub.put(schema.encode_mode(seg.mode))
                if seg.estop is not None:
                    estop_pub.put(schema.encode_estop(seg.estop))
                last = seg
            if seg is not None:
                pub.put(schema.encode_command(seg.cmd, time.time(), deadman=seg.deadman))
                n += 1
            stop.wait(max(0.0, t0 + (n + 1) / profile.rate - time.monotonic()) if seg else 1.0 / profile.rate)
    return n


KEYS = {  # teleop_twist_keyboard style: key -> (axis index, sign); axes x, y, z, rotate, grip
    "w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "r": (2, 1), "f": (2, -1),
    "q": (3, 1), "e": (3, -1), "g": (4, 1), "h": (4, -1),
}
HELP = """craneassist teleop: hold a key to move, the crane stops when you let go (deadman).
  w/s  +x/-x     a/d  +y/-y     r/f  up/down      q/e  rotate     g/h  close/open grip
  z/c  slower/faster   m  cycle mode (manual, auto, shared)   space  e-stop   b  reset e-stop
  Ctrl-C quits"""


def run_operator_keyboard(tc: TransportConfig, speed: float = 0.5, hold: float = 0.25) -> int:
    """Terminal teleop: a movement key holds the deadman for ``hold`` [s] (key repeat keeps it)."""
    import select
    import termios
    import tty

    zenoh = require("zenoh", "bridge")
    stop = _Stop().event
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    modes = ["manual", "auto", "shared"]
    print(HELP)
    try:
        tty.setcbreak(fd)
        with zenoh.open(session_config(tc)) as session:
            pub = session.declare_publisher(tc.key("cmd/operator"), express=True)
            mode_pub = session.declare_publisher(tc.key("mode"))
            estop_pub = session.declare_publisher(tc.key("estop"))
            axes, held_until, mode_i = np.zeros(5), 0.0, 1
            while not stop.is_set():
                r, _, _ = select.select([sys.stdin], [], [], 0.05)
                now = time.monotonic()
                if r:
                    ch = sys.stdin.read(1)
                    if ch in KEYS:
                        i, sgn = KEYS[ch]
                        axes[:] = 0.0
                        axes[i] = sgn * (speed if i < 3 else 1.0)
                        held_until = now + hold
                    elif ch in "zc":
                        speed = float(np.clip(speed * (0.8 if ch == "z" else 1.25), 0.05, 1.5))
                        print(f"\rspeed {speed:.2f} m/s   ", end="", flush=True)
                    elif ch == "m":
                        mode_i = (mode_i + 1) % 3
                        mode_pub.put(schema.encode_mode(modes[mode_i]))
                        print(f"\rmode {modes[mode_i]}      ", end="", flush=True)
                    elif ch == " ":
                        estop_pub.put(schema.encode_estop(True))
                        print("\rE-STOP latched   ", end="", flush=True)
                    elif ch == "b":
                        estop_pub.put(schema.encode_estop(False))
                        print("\re-stop reset     ", end="", flush=True)
                deadman = now < held_until
                cmd = TipCommand(v_tip=axes[:3], rotate=axes[3], grip=axes[4]) if deadman else TipCommand()
                pub.put(schema.encode_command(cmd, time.time(), deadman=deadman))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
    return 0


# -- agent ----------------------------------------------------------------------------------
def load_policy(name: str):
    """A registered policy name or checkpoint path, or ``module:attr`` (a Policy factory)."""
    if ":" in name and not Path(name).exists():
        mod, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as exc:
            raise InvalidInput(f"cannot import policy {name!r}: {exc}") from None
        return factory()
    from craneassist.policies import load

    return load(name)


def run_agent(
    tc: TransportConfig, policy_name: str, stop: threading.Event | None = None, obs_timeout: float = 0.2
) -> int:
    """Run a policy on the newest ``camera`` + ``state`` and publish ``cmd/agent`` at the tick.

    Without a fresh observation (both within ``obs_timeout`` [s]) it publishes nothing: the
    mixer's timeout then stops the crane.
    """
    zenoh = require("zenoh", "bridge")
    stop = stop or _Stop().event
    policy = load_policy(policy_name)
    policy.reset()
    drops = schema.DropCounter()
    period = 1.0 / tc.tick_hz
    n = 0
    with zenoh.open(session_config(tc)) as session:
        st_sub = session.declare_subscriber(tc.key("state"), zenoh.handlers.RingChannel(1))
        cam_sub = session.declare_subscriber(tc.key("camera"), zenoh.handlers.RingChannel(1))
        pub = session.declare_publisher(tc.key("cmd/agent"), express=True)
        state = cam = None
        t_state = t_cam = -math.inf
        next_tick = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            s = st_sub.try_recv()
            if s is not None:
                m = drops.decode("state", schema.decode_state, s.payload.to_bytes())
                if m is not None and m.obs is not None:
                    state, t_state = m, now
            c = cam_sub.try_recv()
            if c is not None:
                img = drops.decode("camera", schema.decode_camera, c.payload.to_bytes())
                if img is not None:
                    cam, t_cam = img, now
            if now - t_state <= obs_timeout and now - t_cam <= obs_timeout:
                cmd = policy.act({"state": state.obs.astype(np.float32), "camera": cam})
                pub.put(schema.encode_command(cmd, time.time()))
                n += 1
            next_tick = max(next_tick + period, now)
            stop.wait(max(0.0, next_tick - time.monotonic()))
    return n


# -- sim ------------------------------------------------------------------------------------
def run_sim(
    tc: TransportConfig, seed: int = 0, stop: threading.Event | None = None, cmd_timeout: float = 0.2,
    duration: float | None = None,
) -> int:
    """The simulated crane: steps the grasping env at the tick, applying the newest ``cmd/out``
    (zero when none is fresher than ``cmd_timeout`` [s]), and publishes ``state`` and ``camera``."""
    zenoh = require("zenoh", "bridge")
    from craneassist.sim.env import make_env

    stop = stop or _Stop().event
    env = make_env()
    obs, _ = env.reset(seed=seed)
    drops = schema.DropCounter()
    period = 1.0 / tc.tick_hz
    steps, episode = 0, 0
    end = None if duration is None else time.monotonic() + duration
    try:
        with zenoh.open(session_config(tc)) as session:
            sub = session.declare_subscriber(tc.key("cmd/out"), zenoh.handlers.RingChannel(1))
            st_pub = session.declare_publisher(tc.key("state"), express=True)
            cam_pub = session.declare_publisher(tc.key("camera"), express=True)
            cmd, t_cmd, mode, estop = TipCommand(), -math.inf, "auto", False
            next_tick = time.monotonic()
            while not stop.is_set() and (end is None or time.monotonic() < end):
                now = time.monotonic()
                s = sub.try_recv()
                if s is not None:
                    m = drops.decode("cmd/out", schema.decode_command, s.payload.to_bytes())
                    if m is not None:
                        cmd, t_cmd = m.cmd, now
                use = cmd if now - t_cmd <= cmd_timeout else TipCommand()
                obs, _, done, trunc, _ = env.step(env.action_from_command(use))
                steps += 1
                w = env.world.state()
                st = schema.StateMsg(stamp=time.time(), q=w.q, qdot=w.qdot, tip=w.tip,
                                     grapple_yaw=w.grapple_yaw, grip_opening=getattr(w, "opening", 0.0),
                                     load=w.load, mode=mode, estop=estop, obs=obs["state"],
                                     extra={"episode": episode, "steps": steps})
                st_pub.put(st.to_json())
                if "camera" in obs and np.shape(obs["camera"]) == (2, 64, 64):
                    cam_pub.put(schema.encode_camera(obs["camera"]))
                if done or trunc:
                    episode += 1
                    obs, _ = env.reset(seed=seed + episode)
                next_tick = max(next_tick + period, time.monotonic())
                stop.wait(max(0.0, next_tick - time.monotonic()))
    finally:
        env.close()
    return steps


# -- all in one ------------------------------------------------------------------------------
def launch_all(args: list[str], policy: str = "scripted", profile: str | None = None,
               zones: str | None = None, hub: str = DEFAULT_HUB) -> int:
    """Start mixer, sim, agent (and a scripted operator if ``profile``) as separate processes;
    Ctrl-C stops them all. Used by ``craneassist demo --bridge``."""
    base = [sys.executable, "-m", "craneassist.bridge.nodes"]
    cmds = [base + ["mixer", "--listen", hub] + (["--zones", zones] if zones else []) + args,
            base + ["sim", "--connect", hub] + args,
            base + ["agent", "--connect", hub, "--policy", policy] + args]
    if profile:
        cmds.append(base + ["operator", "--connect", hub, "--profile", profile] + args)
    procs = [subprocess.Popen(c) for c in cmds]
    try:
        while all(p.poll() is None for p in procs[:3]):
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
    return 0


# -- CLI ------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="craneassist bridge", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="node", required=True)

    def common(sp: argparse.ArgumentParser, listen_default: list[str] | None = None,
               connect_default: list[str] | None = None) -> None:
        sp.add_argument("--crane-id", default="crane1", help="key prefix craneassist/<id>/")
        sp.add_argument("--listen", action="append", default=None, help=f"endpoint to listen on (default {listen_default or 'tcp/127.0.0.1:0'})")
        sp.add_argument("--connect", action="append", default=None, help=f"endpoint to connect to (default {connect_default or 'none'})")
        sp.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer")
        sp.add_argument("--rate", type=float, default=20.0, help="tick rate [Hz]")
        sp.set_defaults(listen_default=listen_default or [], connect_default=connect_default or [])

    m = sub.add_parser("mixer", help="Arbiter + GeoFence: cmd/operator, cmd/agent -> cmd/out")
    common(m, listen_default=[DEFAULT_HUB])
    m.add_argument("--zones", help="geo-fence zone file (TOML, or YAML with PyYAML)")
    m.add_argument("--mode", choices=["manual", "auto", "shared"], default="auto")
    m.add_argument("--alpha", type=float, default=0.5, help="operator authority in shared mode")
    m.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    o = sub.add_parser("operator", help="keyboard teleop or a scripted operator profile")
    common(o, connect_default=[DEFAULT_HUB])
    o.add_argument("--profile", help="scripted operator profile (TOML or JSON); keyboard if absent")
    o.add_argument("--loop", action="store_true", help="replay the profile forever")
    o.add_argument("--speed", type=float, default=0.5, help="keyboard tip speed [m/s]")
    a = sub.add_parser("agent", help="run a policy on camera + state, publish cmd/agent")
    common(a, connect_default=[DEFAULT_HUB])
    a.add_argument("--policy", default="scripted", help="registered name, checkpoint path or module:attr")
    s = sub.add_parser("sim", help="simulated crane: apply cmd/out, publish state + camera at 20 Hz")
    common(s, connect_default=[DEFAULT_HUB])
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, default=None)
    al = sub.add_parser("all", help="mixer, sim, agent (and a scripted operator) as separate processes")
    al.add_argument("--policy", default="scripted")
    al.add_argument("--profile", default=None)
    al.add_argument("--zones", default=None)
    al.add_argument("--hub", default=DEFAULT_HUB)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.node == "all":
        return launch_all([], args.policy, args.profile, args.zones, args.hub)
    tc = TransportConfig(
        crane_id=args.crane_id,
        mode=args.zenoh_mode,
        listen=tuple(args.listen if args.listen is not None else args.listen_default),
        connect=tuple(args.connect if args.connect is not None else args.connect_default),
        tick_hz=args.rate,
    )
    if args.node == "mixer":
        fence = GeoFence.from_file(args.zones) if args.zones else None
        res = run_mixer(tc, ArbiterConfig(mode=args.mode, alpha=args.alpha), fence, duration=args.duration)
        print(json.dumps(res), flush=True)
    elif args.node == "operator":
        if args.profile:
            run_operator_profile(tc, OperatorProfile.from_file(args.profile), loop=args.loop)
        else:
            run_operator_keyboard(tc, speed=args.speed)
    elif args.node == "agent":
        run_agent(tc, args.policy)
    elif args.node == "sim":
        run_sim(tc, seed=args.seed, duration=args.duration)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
    except ValueError as exc:
        print(f"craneassist bridge: error: {exc}", file=sys.stderr)
        sys.exit(2)
