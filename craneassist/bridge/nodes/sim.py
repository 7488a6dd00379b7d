"""Run the simulated crane node: the PyBullet grasping world applies the newest cmd/out at
every tick and publishes state and camera.

A missing or stale cmd/out means a zero command: the crane holds still.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from typing import TYPE_CHECKING

from craneassist.argtypes import nonnegative_int, positive_float, unit_interval
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options
from craneassist.errors import InvalidInput

if TYPE_CHECKING:
    from craneassist.bridge.config import TransportConfig

log = logging.getLogger(__name__)

#: the pile library the sim node draws its piles from
LIBRARY = "eval"


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, connect=(DEFAULT_HUB,), rate=True)
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the first episode")
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="stop after this many seconds (default: until Ctrl-C)",
    )
    parser.add_argument(
        "--difficulty",
        type=unit_interval,
        default=None,
        help="pile placement difficulty (default: the environment's)",
    )
    parser.add_argument(
        "--pile",
        type=nonnegative_int,
        default=None,
        help=f"index into the {LIBRARY!r} pile library (default: pile <episode> in turn)",
    )
    parser.add_argument(
        "--episode-seconds",
        type=positive_float,
        default=60.0,
        help="episode length [s] of sim time",
    )
    parser.add_argument(
        "--on-done",
        choices=["reset", "hold"],
        default="reset",
        help="at an episode's end: next pile, or keep stepping the same world",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    tc = transport_from_args(args)
    if args.pile is not None:
        check_pile(args.pile, "--pile")
    run_sim(
        tc,
        seed=args.seed,
        duration=args.duration,
        difficulty=args.difficulty,
        pile=args.pile,
        on_done=args.on_done,
        episode_seconds=args.episode_seconds,
    )
    return 0


def library_size() -> int:
    """The number of piles in :data:`LIBRARY`."""
    from craneassist.sim.library import load_library

    return len(load_library(LIBRARY))


def check_pile(pile: int, option: str = "pile") -> int:
    """``pile`` if it indexes :data:`LIBRARY`; :class:`InvalidInput` naming ``option`` if not."""
    n = library_size()
    if isinstance(pile, bool) or not isinstance(pile, int) or not 0 <= pile < n:
        raise InvalidInput(f"{option} {pile!r}: the {LIBRARY!r} pile library has piles 0..{n - 1}")
    return pile


def run_sim(
    tc: TransportConfig,
    seed: int = 0,
    stop: threading.Event | None = None,
    cmd_timeout: float = 0.2,
    duration: float | None = None,
    difficulty: float | None = None,
    pile: int | None = None,
    on_done: str = "reset",
    episode_seconds: float = 60.0,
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
    import math
    from dataclasses import replace

    import numpy as np

    from craneassist.bridge import schema
    from craneassist.bridge.nodes.transport import StopSignal, open_session, session_config
    from craneassist.errors import require
    from craneassist.kinematics.types import TipCommand
    from craneassist.sim.config import EnvConfig, SimConfig
    from craneassist.sim.env import make_env

    zenoh = require("zenoh", "bridge")
    if on_done not in ("reset", "hold"):
        raise InvalidInput(f"on_done must be 'reset' or 'hold', got {on_done!r}")
    if not (math.isfinite(episode_seconds) and episode_seconds > 0):
        raise InvalidInput(f"episode_seconds must be > 0 s, got {episode_seconds!r}")
    n_piles = library_size()
    if pile is not None:
        check_pile(pile)
    stop = stop or StopSignal().event
    sim = SimConfig()
    steps_per_episode = max(1, round(episode_seconds * sim.machine.control_hz))
    cfg = EnvConfig(
        sim=replace(sim, episode=replace(sim.episode, steps=steps_per_episode)),
        pile_library=LIBRARY,
    )
    env = make_env(cfg) if difficulty is None else make_env(cfg, difficulty=float(difficulty))

    def reset(ep: int):
        return env.reset(
            seed=seed + ep, options={"pile": (pile if pile is not None else ep) % n_piles}
        )

    episode = 0
    obs, info = reset(episode)
    drops = schema.DropCounter()
    period = 1.0 / tc.tick_hz
    steps = 0
    end = None if duration is None else time.monotonic() + duration
    try:
        with open_session(session_config(tc)) as session:
            sub = session.declare_subscriber(tc.key("cmd/out"), zenoh.handlers.RingChannel(1))
            mode_sub = session.declare_subscriber(tc.key("mode"), zenoh.handlers.RingChannel(1))
            estop_sub = session.declare_subscriber(tc.key("estop"), zenoh.handlers.RingChannel(1))
            st_pub = session.declare_publisher(tc.key("state"), express=True)
            cam_pub = session.declare_publisher(tc.key("camera"), express=True)
            log.info(
                "sim on %s: pile %s, %g Hz",
                ", ".join(tc.connect) or "(no hub)",
                pile if pile is not None else "per episode",
                tc.tick_hz,
            )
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
                    stamp=time.time(),
                    q=w.q,
                    qdot=w.qdot,
                    tip=w.tip,
                    grapple_yaw=w.grapple_yaw,
                    grip_opening=info["jaw_open_fraction"],
                    load=w.load,
                    mode=mode,
                    estop=estop,
                    obs=obs["state"],
                    info={**info, "tip_vel": w.tip_vel, "episode": episode},
                    extra={
                        "applied": {
                            "v_tip": [float(v) for v in use.v_tip],
                            "rotate": use.rotate,
                            "grip": use.grip,
                            "source": source if fresh else "stale",
                        }
                    },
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
