"""Zenoh nodes: ``craneassist bridge sim|agent|operator|mixer|all``.

Every node opens one session (``with zenoh.open(conf) as session``), so it closes cleanly on
Ctrl-C (SIGINT) or SIGTERM. By default every node is a peer on loopback with multicast
scouting off; the mixer listens on ``tcp/127.0.0.1:7447`` and the other nodes connect to it
(gossip over that link lets them find each other). ``--listen``/``--connect`` take other
endpoints for nodes on separate machines.

``--lowlatency`` switches a node to zenoh's low-latency unicast transport (QoS priorities
off; a standard peer still connects). Measured here (``craneassist bench bridge``): the paced
command round trip 0.76-0.90x the standard transport's in session 5, 0.85-1.10x in session 6
once the mixer's own cost was cut (both near 0.8 ms on an idle host). Opt-in, because with every node on it a
spoke once missed another spoke's messages through the hub in the first seconds (twice in
about eight tries; never seen with the standard transport).

Every process that opens a session through :func:`session_config` runs zenoh's async
runtimes on one shared pool of two threads (``ZENOH_RUNTIME``, set unless the environment
already sets it): by default each runtime (rx, tx, acceptor, net, app) starts a pool of its
own, and a command's hops between them can each cost a thread wake-up. Measured here (paced
at 50 Hz, medians of three interleaved runs): a bare zenoh echo 0.87 ms against 1.16 ms with
the default pools (0.74 against 0.92 ms on the low-latency transport); with the mixer in the
loop the difference was within the host's run-to-run noise.

Keys (DESIGN.md, "Wire format") live under ``craneassist/<crane-id>/``; the mixer also
publishes ``mixer/stats`` (JSON: dropped and accepted message counts per key) twice a second.

Extensions of DESIGN.md's ``state`` message by the sim node (optional; decoders ignore what
they do not know, a real crane sends none of them): ``"obs"`` (the policy's state vector),
``"info"`` (the simulator's privileged episode info: target pose, grasp point, grapple yaw
and velocity, jaw opening, head contact, logs held, tip velocity, episode and step; see
``schema.INFO_FIELDS``), which the agent node passes as ``policy.act(obs, info)``, and
``"applied"`` (the command the sim applied this tick and its source, ``"stale"`` when no
fresh ``cmd/out`` arrived and it applied zero).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from craneassist.bridge import schema
from craneassist.bridge.arbiter import Arbiter
from craneassist.bridge.config import CONTROL_HZ, ArbiterConfig, TransportConfig
from craneassist.bridge.geofence import GeoFence
from craneassist.bridge.mixer import Mixer
from craneassist.bridge.profile import OperatorProfile
from craneassist.errors import InvalidInput, require
from craneassist.kinematics.types import TipCommand

DEFAULT_HUB = "tcp/127.0.0.1:7447"
# zenoh's runtimes on one pool of two threads (read once, when the process first opens a session)
ZENOH_RUNTIME = ("(app: (worker_threads: 2), acc: (handover: app), tx: (handover: app), "
                 "rx: (handover: app), net: (handover: app))")


# -- transport ------------------------------------------------------------------------------
def session_config(tc: TransportConfig):
    """A zenoh.Config: peer (or client) mode, the given endpoints, multicast scouting off.

    Also sets ``ZENOH_RUNTIME`` (one shared pool of two threads) unless it is set already;
    zenoh reads it when the process opens its first session."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    zenoh = require("zenoh", "bridge")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(tc.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(tc.multicast_scouting)))
    listen = list(tc.listen)
    if not listen and tc.mode == "peer":
        listen = ["tcp/127.0.0.1:0"]  # loopback only, any free port; gossip advertises it
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(list(tc.connect)))
    if tc.lowlatency:
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")  # required by lowlatency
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

    A command is answered in the subscriber's callback itself: decode, Arbiter + GeoFence
    (~0.1 ms), and one ``put``. Handing it to the main loop through a queue cost a thread
    wake-up per command (p50 1.03 ms paced at 50 Hz, against 0.6 ms in the callback). The
    zenoh rule is no *blocking* in callbacks: the ``cmd/out`` publisher drops instead of
    waiting on a full queue (``CongestionControl.DROP``, a stale command is worthless) and
    sends only to remote sessions (``Locality.REMOTE``: no re-entrant local delivery). A
    lock serialises the callbacks and the tick, so the Arbiter sees one monotonic clock.
    """
    zenoh = require("zenoh", "bridge")
    stop = stop or _Stop().event
    mixer = Mixer(Arbiter(arbiter_config), fence)
    drops = schema.DropCounter()
    lock = threading.Lock()
    period = 1.0 / tc.tick_hz
    published = 0
    end = None if duration is None else time.monotonic() + duration
    with zenoh.open(session_config(tc)) as session:
        out = session.declare_publisher(
            tc.key("cmd/out"), express=True, congestion_control=zenoh.CongestionControl.DROP,
            allowed_destination=zenoh.Locality.REMOTE,
        )
        stats = session.declare_publisher(tc.key("mixer/stats"))

        def publish(now: float) -> None:  # caller holds the lock
            nonlocal published
            o = mixer.output(now)
            out.put(schema.encode_command(o.cmd, time.time(), source=o.source if o.source in
                    ("operator", "agent", "blend") else "none", limited=o.limited, ref=o.arbitration.stamp))
            published += 1

        def on_command(key: str):
            src = key.split("/")[1]

            def cb(sample) -> None:
                msg = drops.decode(key, schema.decode_command, sample.payload.to_bytes())
                if msg is None:
                    return
                with lock:
                    now = time.monotonic()
                    mixer.arbiter.submit(src, msg.cmd, now, deadman=bool(msg.deadman), stamp=msg.stamp)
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
        subs = [session.declare_subscriber(tc.key(k), direct(on_command(k))) for k in ("cmd/operator", "cmd/agent")]
        subs += [session.declare_subscriber(tc.key(k), cb)
                 for k, cb in (("state", on_state), ("mode", on_mode), ("estop", on_estop))]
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
                    report = {"dropped": dict(drops.counts), "accepted": dict(drops.accepted),
                              "published": published, "mode": mixer.arbiter.mode,
                              "estop": mixer.arbiter.estopped, "last_reason": dict(drops.last_reason)}
                stats.put(json.dumps(report).encode())
                next_stats = now + 0.5
        for sub in subs:
            sub.undeclare()
        with lock:
            result = {"dropped": dict(drops.counts), "accepted": dict(drops.accepted), "published": published}
    return result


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
    """Terminal teleop: a movement key holds the deadman for ``hold`` [s] (key repeat keeps it).

    Raises:
        InvalidInput: stdin is not a terminal (use a scripted profile there).
    """
    import os
    import select
    import termios
    import tty

    zenoh = require("zenoh", "bridge")
    fd = sys.stdin.fileno()
    try:
        old = termios.tcgetattr(fd)
    except termios.error:
        raise InvalidInput("keyboard teleop needs a terminal on stdin; give --profile FILE for a scripted operator") from None
    stop = _Stop().event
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
                r, _, _ = select.select([fd], [], [], 0.05)
                now = time.monotonic()
                # os.read, not sys.stdin.read(1): the text layer buffers what else was pending
                # (a key burst under load, an escape sequence), and select cannot see that buffer
                data = os.read(fd, 1024) if r else b""
                if r and not data:  # end of input: the terminal went away
                    break
                for ch in data.decode("utf-8", "replace"):
                    if ch in KEYS:
                        i, sgn = KEYS[ch]
                        axes[:] = 0.0
                        axes[i] = sgn * (speed if i < 3 else 1.0)
                        held_until = now + hold
                    elif ch in ("z", "c"):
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
    """Run a policy on each new ``state`` (with the newest ``camera``) and publish ``cmd/agent``.

    The agent reacts to the sim's state instead of keeping its own tick, so a command is on
    ``cmd/out`` before the sim's next step. Where the state carries the simulator's
    privileged ``info`` it is passed on, ``policy.act(obs, info)`` (the scripted expert
    needs it; learned policies use only ``obs``); a new episode number resets the policy.
    Without a fresh observation (state and camera within ``obs_timeout`` [s]) it publishes
    nothing: the mixer's timeout then stops the crane.
    """
    zenoh = require("zenoh", "bridge")
    stop = stop or _Stop().event
    policy = load_policy(policy_name)
    policy.reset()
    drops = schema.DropCounter()
    news = threading.Event()
    latest: dict[str, tuple[bytes, float] | None] = {"state": None, "camera": None}

    def keep(key: str):
        # zenoh's thread: copy the bytes, note the time, wake the loop; nothing else
        def cb(sample) -> None:
            latest[key] = (sample.payload.to_bytes(), time.monotonic())
            if key == "state":
                news.set()

        return cb

    n = 0
    with zenoh.open(session_config(tc)) as session:
        subs = [session.declare_subscriber(tc.key(k), keep(k)) for k in ("state", "camera")]
        pub = session.declare_publisher(tc.key("cmd/agent"), express=True)
        cam = None
        t_cam = -math.inf
        episode = None
        while not stop.is_set():
            if not news.wait(0.1):
                continue
            news.clear()
            got_state, got_cam = latest["state"], latest["camera"]
            if got_cam is not None and got_cam[1] > t_cam:
                img = drops.decode("camera", schema.decode_camera, got_cam[0])
                if img is not None:
                    cam, t_cam = img, got_cam[1]
            state = drops.decode("state", schema.decode_state, got_state[0]) if got_state else None
            now = time.monotonic()
            if state is None or state.obs is None or now - t_cam > obs_timeout:
                continue
            info = state.info
            if info is not None and info.get("episode") != episode:
                if episode is not None:
                    policy.reset()
                episode = info.get("episode")
            cmd = policy.act({"state": state.obs.astype(np.float32), "camera": cam}, info)
            pub.put(schema.encode_command(cmd, time.time()))
            n += 1
        for sub in subs:
            sub.undeclare()
    return n


# -- sim ------------------------------------------------------------------------------------
def run_sim(
    tc: TransportConfig, seed: int = 0, stop: threading.Event | None = None, cmd_timeout: float = 0.2,
    duration: float | None = None, difficulty: float | None = None, pile: int | None = None,
    on_done: str = "reset", episode_seconds: float = 60.0,
) -> int:
    """The simulated crane: the PyBullet grasping env stepped at the tick.

    Each tick it applies the newest ``cmd/out`` through ``env.step`` (the Cartesian resolver
    and the world's joint drives); a missing ``cmd/out``, or none fresher than
    ``cmd_timeout`` [s] (receiver clock), means a zero command: the crane holds still. Then
    it publishes ``camera`` and ``state`` (with the policy's ``obs``, the privileged
    ``info`` and, under ``"applied"``, the command it applied and its source).

    Episodes use the evaluation pile library (fast resets), pile ``pile`` or, without one,
    pile ``episode`` in turn, and last ``episode_seconds`` [s] of sim time unless the grasp
    succeeds first (longer than the training episodes' 10 s: a person may take over for a
    while). When an episode ends, ``on_done="reset"`` starts the next one, ``"hold"`` keeps
    stepping the same world. Returns the number of steps.
    """
    zenoh = require("zenoh", "bridge")
    from craneassist.sim.config import EnvConfig, SimConfig
    from craneassist.sim.env import make_env

    if on_done not in ("reset", "hold"):
        raise InvalidInput(f"on_done must be 'reset' or 'hold', got {on_done!r}")
    if not (math.isfinite(episode_seconds) and episode_seconds > 0):
        raise InvalidInput(f"episode_seconds must be > 0 s, got {episode_seconds!r}")
    stop = stop or _Stop().event
    sim = SimConfig()
    steps_per_episode = max(1, round(episode_seconds * sim.machine.control_hz))
    cfg = EnvConfig(sim=replace(sim, episode=replace(sim.episode, steps=steps_per_episode)), pile_library="eval")
    env = make_env(cfg) if difficulty is None else make_env(cfg, difficulty=float(difficulty))
    from craneassist.sim.library import load_library

    n_piles = len(load_library(cfg.pile_library))

    def reset(ep: int):
        return env.reset(seed=seed + ep, options={"pile": (pile if pile is not None else ep) % n_piles})

    episode = 0
    obs, info = reset(episode)
    drops = schema.DropCounter()
    period = 1.0 / tc.tick_hz
    steps = 0
    end = None if duration is None else time.monotonic() + duration
    try:
        with zenoh.open(session_config(tc)) as session:
            sub = session.declare_subscriber(tc.key("cmd/out"), zenoh.handlers.RingChannel(1))
            mode_sub = session.declare_subscriber(tc.key("mode"), zenoh.handlers.RingChannel(1))
            estop_sub = session.declare_subscriber(tc.key("estop"), zenoh.handlers.RingChannel(1))
            st_pub = session.declare_publisher(tc.key("state"), express=True)
            cam_pub = session.declare_publisher(tc.key("camera"), express=True)
            cmd, source, t_cmd, mode, estop = TipCommand(), "none", -math.inf, "auto", False
            next_tick = time.monotonic()
            while not stop.is_set() and (end is None or time.monotonic() < end):
                now = time.monotonic()
                s = sub.try_recv()
                if s is not None:
                    m = drops.decode("cmd/out", schema.decode_command, s.payload.to_bytes())
                    if m is not None:
                        cmd, source, t_cmd = m.cmd, m.source or "none", now
                s = mode_sub.try_recv()
                if s is not None:
                    mode = drops.decode("mode", schema.decode_mode, s.payload.to_bytes()) or mode
                s = estop_sub.try_recv()
                if s is not None:
                    latch = drops.decode("estop", schema.decode_estop, s.payload.to_bytes())
                    estop = estop if latch is None else latch
                fresh = now - t_cmd <= cmd_timeout
                use = cmd if fresh else TipCommand()
                obs, _, done, trunc, info = env.step(env.action_from_command(use))
                steps += 1
                w = env.world.state()
                if "camera" in obs and np.shape(obs["camera"]) == (2, 64, 64):
                    cam_pub.put(schema.encode_camera(obs["camera"]))
                st = schema.StateMsg(
                    stamp=time.time(), q=w.q, qdot=w.qdot, tip=w.tip, grapple_yaw=w.grapple_yaw,
                    grip_opening=info["jaw_open_fraction"], load=w.load, mode=mode, estop=estop,
                    obs=obs["state"], info={**info, "tip_vel": w.tip_vel, "episode": episode},
                    extra={"applied": {"v_tip": [float(v) for v in use.v_tip], "rotate": use.rotate,
                                       "grip": use.grip, "source": source if fresh else "stale"}},
                )
                st_pub.put(st.to_json())
                if (done or trunc) and on_done == "reset":
                    episode += 1
                    obs, info = reset(episode)
                next_tick = max(next_tick + period, time.monotonic())
                stop.wait(max(0.0, next_tick - time.monotonic()))
    finally:
        env.close()
    return steps


# -- all in one ------------------------------------------------------------------------------
#: The operator of ``craneassist bridge all`` (and ``craneassist demo --bridge``) when no
#: ``--profile`` is given; its clock starts when the agent first drives. The scripted expert
#: reaches the pile after ~6 s: the operator takes over as it descends, lifts the grapple and
#: swings it back, lets go, and the agent resumes its grasp.
TAKEOVER_PROFILE = {
    "rate": 20.0,
    "segment": [
        {"duration": 5.5, "deadman": False, "label": "idle"},
        {"duration": 1.5, "deadman": True, "v_tip": [0.0, 0.0, 0.6], "label": "take over: lift"},
        {"duration": 2.0, "deadman": True, "v_tip": [0.8, 0.4, 0.0], "label": "move away"},
        {"duration": 0.5, "deadman": True, "v_tip": [0.0, 0.0, 0.0], "label": "hold"},
        {"duration": 30.0, "deadman": False, "label": "release"},
    ],
}


class _Observer:
    """Records ``cmd/out`` (who drives) and ``state`` (tip, logs held) for the timeline."""

    def __init__(self, session, tc: TransportConfig):
        self.lock = threading.Lock()
        self.rows: list[tuple[float, str, bool, tuple[float, float, float], int, int]] = []
        self.source, self.limited = "none", False
        self.agent_seen = threading.Event()
        self.t0 = time.monotonic()
        self.subs = [session.declare_subscriber(tc.key("cmd/out"), self._out),
                     session.declare_subscriber(tc.key("state"), self._state),
                     session.declare_subscriber(tc.key("cmd/agent"), lambda s: self.agent_seen.set())]

    def _out(self, sample) -> None:
        try:
            m = schema.decode_command(sample.payload.to_bytes())
        except InvalidInput:
            return
        with self.lock:
            self.source, self.limited = m.source or "none", bool(m.limited)

    def _state(self, sample) -> None:
        try:
            st = schema.decode_state(sample.payload.to_bytes())
        except InvalidInput:
            return
        info = st.info or {}
        with self.lock:
            self.rows.append((time.monotonic() - self.t0, self.source, self.limited,
                              tuple(float(v) for v in st.tip), int(info.get("n_grasped", 0)),
                              int(info.get("episode", 0))))

    def timeline(self) -> list[str]:
        with self.lock:
            rows = list(self.rows)
        lines, prev = [], None
        for t, src, lim, tip, held, ep in rows:
            key = (src, held, ep)
            if key != prev:
                lines.append(f"  t={t:6.2f} s  episode {ep}  {src:<8} {'limited' if lim else '       '} "
                             f"tip=({tip[0]:6.2f}, {tip[1]:6.2f}, {tip[2]:5.2f}) m  logs held {held}")
                prev = key
        if rows:
            t, src, lim, tip, held, ep = rows[-1]
            lines.append(f"  t={t:6.2f} s  episode {ep}  {src:<8} {'limited' if lim else '       '} "
                         f"tip=({tip[0]:6.2f}, {tip[1]:6.2f}, {tip[2]:5.2f}) m  logs held {held}  (end)")
        return lines

    def shares(self) -> dict[str, float]:
        """Seconds of sim ticks under each source."""
        with self.lock:
            rows = list(self.rows)
        out: dict[str, float] = {}
        for _, src, *_ in rows:
            out[src] = out.get(src, 0.0) + 1.0 / CONTROL_HZ
        return out


def launch_all(args: list[str], policy: str = "scripted", profile: str | None = None,
               zones: str | None = None, hub: str = DEFAULT_HUB, duration: float | None = 20.0,
               startup_timeout: float = 60.0, out=None) -> int:
    """Mixer (the hub), sim, agent and a scripted operator as separate processes on loopback.

    The operator (``profile``, default :data:`TAKEOVER_PROFILE`) starts once the agent
    drives, so it takes over mid-grasp. Runs ``duration`` [s] from then (None: until Ctrl-C),
    stops every node with SIGINT and prints a timeline of who was in control, the tip and
    the logs held. Returns 0, or 1 when the nodes never came up or one died.
    """
    import tempfile

    zenoh = require("zenoh", "bridge")
    out = out or sys.stdout
    base = [sys.executable, "-m", "craneassist.bridge.nodes"]
    cmds = [base + ["mixer", "--listen", hub] + (["--zones", zones] if zones else []) + args,
            base + ["sim", "--connect", hub] + args,
            base + ["agent", "--connect", hub, "--policy", policy] + args]
    tmp = tempfile.TemporaryDirectory()
    if profile is None:
        profile = str(Path(tmp.name) / "takeover.json")
        Path(profile).write_text(json.dumps(TAKEOVER_PROFILE))
    OperatorProfile.from_file(profile)  # a malformed profile fails here, before anything starts
    procs = [subprocess.Popen(c) for c in cmds[:1]]
    rc = 0
    tc = TransportConfig(connect=(hub,))
    try:
        time.sleep(0.3)  # the hub listens before the others connect
        procs += [subprocess.Popen(c) for c in cmds[1:]]
        with zenoh.open(session_config(tc)) as session:
            obs = _Observer(session, tc)
            print(f"craneassist bridge all: mixer hub on {hub}, sim, agent ({policy}); waiting for the agent",
                  file=out, flush=True)
            end = time.monotonic() + startup_timeout
            while not obs.agent_seen.wait(0.2):
                if time.monotonic() > end or any(p.poll() is not None for p in procs):
                    print("craneassist bridge all: the nodes did not come up", file=out, flush=True)
                    return 1
            print(f"agent drives; operator profile {Path(profile).name} starts now", file=out, flush=True)
            procs.append(subprocess.Popen(base + ["operator", "--connect", hub, "--profile", profile] + args))
            with obs.lock:
                obs.t0 = time.monotonic()
                obs.rows.clear()
            stop_at = None if duration is None else time.monotonic() + duration
            try:
                while stop_at is None or time.monotonic() < stop_at:
                    if any(p.poll() is not None for p in procs[:3]):
                        print("craneassist bridge all: a node exited early", file=out, flush=True)
                        rc = 1
                        break
                    time.sleep(0.1)
            except KeyboardInterrupt:
                pass
            for sub in obs.subs:
                sub.undeclare()
            print("timeline (source on cmd/out, sim tip, logs held):", file=out)
            print("\n".join(obs.timeline()), file=out)
            shares = obs.shares()
            print("seconds in control: " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(shares.items())),
                  file=out, flush=True)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        tmp.cleanup()
    return rc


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
        sp.add_argument("--lowlatency", action="store_true",
                        help="zenoh's low-latency unicast transport (QoS off) instead of the standard one")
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
    o.add_argument("--hold", type=float, default=0.25, help="keyboard: how long a key press holds the deadman [s]")
    a = sub.add_parser("agent", help="run a policy on camera + state, publish cmd/agent")
    common(a, connect_default=[DEFAULT_HUB])
    a.add_argument("--policy", default="scripted", help="registered name, checkpoint path or module:attr")
    s = sub.add_parser("sim", help="simulated crane: apply cmd/out, publish state + camera at 20 Hz")
    common(s, connect_default=[DEFAULT_HUB])
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    s.add_argument("--difficulty", type=float, default=None, help="pile placement difficulty in [0, 1]")
    s.add_argument("--pile", type=int, default=None, help="evaluation pile index (default: one per episode)")
    s.add_argument("--episode-seconds", type=float, default=60.0, help="episode length [s] of sim time")
    s.add_argument("--on-done", choices=["reset", "hold"], default="reset",
                   help="at an episode's end: next pile, or keep stepping the same world")
    al = sub.add_parser("all", help="mixer, sim, agent (and a scripted operator) as separate processes")
    al.add_argument("--policy", default="scripted")
    al.add_argument("--profile", default=None, help="operator profile (default: a built-in take-over)")
    al.add_argument("--zones", default=None, help="geo-fence zone file for the mixer")
    al.add_argument("--hub", default=DEFAULT_HUB, help="the mixer's listen endpoint")
    al.add_argument("--duration", type=float, default=20.0,
                    help="seconds to run once the agent drives; 0: until Ctrl-C")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.node == "all":
        return launch_all([], args.policy, args.profile, args.zones, args.hub,
                          duration=args.duration if args.duration > 0 else None)
    tc = TransportConfig(
        crane_id=args.crane_id,
        mode=args.zenoh_mode,
        listen=tuple(args.listen if args.listen is not None else args.listen_default),
        connect=tuple(args.connect if args.connect is not None else args.connect_default),
        tick_hz=args.rate,
        lowlatency=args.lowlatency,
    )
    if args.node == "mixer":
        fence = GeoFence.from_file(args.zones) if args.zones else None
        res = run_mixer(tc, ArbiterConfig(mode=args.mode, alpha=args.alpha), fence, duration=args.duration)
        print(json.dumps(res), flush=True)
    elif args.node == "operator":
        if args.profile:
            run_operator_profile(tc, OperatorProfile.from_file(args.profile), loop=args.loop)
        else:
            run_operator_keyboard(tc, speed=args.speed, hold=args.hold)
    elif args.node == "agent":
        run_agent(tc, args.policy)
    elif args.node == "sim":
        run_sim(tc, seed=args.seed, duration=args.duration, difficulty=args.difficulty, pile=args.pile,
                on_done=args.on_done, episode_seconds=args.episode_seconds)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
    except ValueError as exc:
        print(f"craneassist bridge: error: {exc}", file=sys.stderr)
        sys.exit(2)
