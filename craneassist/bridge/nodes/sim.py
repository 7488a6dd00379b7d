"""Run the simulated crane node: the PyBullet grasping world applies the newest cmd/out at
every tick and publishes state and camera.

The node owns the crane's safety: it keeps the e-stop latch itself, applies only commands
fresh by their sender's stamp and issued after the last e-stop reset, and filters them with
its own geo-fence (``--zones``) at the freshest state; anything else means a zero command and
the crane holds still. With a fence it guards the whole crane: the grapple, its swing
and the boom links (docs/bridge.md), and its resolver keeps the fence's rows. It also
publishes its terrain (the pile's heightfield) on ``terrain`` at every episode and once a
second, for a mixer's fence and any other client.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from typing import TYPE_CHECKING

from craneassist.argtypes import existing_file, nonnegative_int, positive_float, unit_interval
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options
from craneassist.errors import InvalidInput

if TYPE_CHECKING:
    from craneassist.bridge.actuator import GuardConfig
    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.crane_fence import CraneFence
    from craneassist.bridge.geofence import GeoFence
    from craneassist.bridge.heightmap import HeightMap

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
        "--zones",
        type=existing_file,
        default=None,
        help="geo-fence zone file: the whole crane kept out at its current state (as the mixer)",
    )
    parser.add_argument(
        "--cmd-timeout",
        type=positive_float,
        default=0.2,
        help="oldest cmd/out applied, by its stamp [s]",
    )
    parser.add_argument(
        "--source-timeout",
        type=positive_float,
        default=0.35,
        help="oldest source command (cmd/out's ref) applied [s]",
    )
    parser.add_argument(
        "--clock-tolerance",
        type=positive_float,
        default=0.05,
        help="how far in the future a stamp may lie [s] (clock offset between hosts)",
    )
    parser.add_argument(
        "--on-done",
        choices=["reset", "hold"],
        default="reset",
        help="at an episode's end: next pile, or keep stepping the same world",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.actuator import GuardConfig
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    tc = transport_from_args(args, "sim")
    if args.pile is not None:
        check_pile(args.pile, "--pile")
    guard = GuardConfig(args.cmd_timeout, args.source_timeout, args.clock_tolerance)
    fence = None
    if args.zones:
        from craneassist.bridge.crane_fence import CraneFence

        fence = CraneFence.from_file(args.zones)
    run_sim(
        tc,
        seed=args.seed,
        duration=args.duration,
        difficulty=args.difficulty,
        pile=args.pile,
        on_done=args.on_done,
        episode_seconds=args.episode_seconds,
        guard=guard,
        fence=fence,
    )
    return 0


def world_terrain(world, pile) -> HeightMap:
    """The ground of a world with ``pile`` spawned in it (its heightfield where the world
    placed it, flat at its rim around), or level ground at 0 m without a pile."""
    from craneassist.bridge.heightmap import HeightMap

    spawned = getattr(world, "pile", None)
    if spawned is None or pile is None:
        return HeightMap.flat(0.0)
    t = pile.terrain
    return HeightMap(t.heights, t.size, spawned.origin, spawned.yaw)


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
    duration: float | None = None,
    difficulty: float | None = None,
    pile: int | None = None,
    on_done: str = "reset",
    episode_seconds: float = 60.0,
    guard: GuardConfig | None = None,
    fence: GeoFence | CraneFence | None = None,
) -> int:
    """The simulated crane: the PyBullet grasping env stepped at the tick.

    Each tick it applies what an :class:`~craneassist.bridge.actuator.ActuatorGuard` allows
    of the newest ``cmd/out`` (``guard``: its timeouts; ``fence``: the geo-fence applied at
    the current state; a whole-crane fence gets each episode's terrain, and the world's
    resolver keeps its rows) through ``env.step`` (the Cartesian resolver and the world's joint
    drives): zero while the e-stop is latched, when no command is fresh by its stamp, or
    when it was issued before the last e-stop reset. Then it publishes ``camera`` and
    ``state`` (with the policy's ``obs``, the privileged ``info`` and, under ``"applied"``,
    the command it applied, its source or why zero was applied, its stamps and whether its
    fence cut in), and its counters on ``diag/sim``.

    ``estop`` messages are handled as they arrive: ``true`` latches at once, a reset is
    accepted only while no motion is commanded.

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
    from craneassist.bridge.actuator import ActuatorGuard
    from craneassist.bridge.crane_fence import CraneFence, with_limit
    from craneassist.bridge.heightmap import HeightMap
    from craneassist.bridge.nodes.diag import DiagReporter
    from craneassist.bridge.nodes.transport import (
        RESET_KEY,
        StopSignal,
        announce,
        estop_request,
        open_session,
        session_config,
    )
    from craneassist.errors import require
    from craneassist.sim.config import EnvConfig, SimConfig
    from craneassist.sim.env import make_env
    from craneassist.sim.library import load_library

    zenoh = require("zenoh", "bridge")
    if on_done not in ("reset", "hold"):
        raise InvalidInput(f"on_done must be 'reset' or 'hold', got {on_done!r}")
    if not (math.isfinite(episode_seconds) and episode_seconds > 0):
        raise InvalidInput(f"episode_seconds must be > 0 s, got {episode_seconds!r}")
    n_piles = library_size()
    if pile is not None:
        check_pile(pile)
    stop = stop or StopSignal().event
    if fence is not None:
        fence.warm_up()
    drops = schema.DropCounter()
    actuator = ActuatorGuard(guard, fence, drops)
    sim = SimConfig()
    steps_per_episode = max(1, round(episode_seconds * sim.machine.control_hz))
    cfg = EnvConfig(
        sim=replace(sim, episode=replace(sim.episode, steps=steps_per_episode)),
        pile_library=LIBRARY,
    )
    env = make_env(cfg) if difficulty is None else make_env(cfg, difficulty=float(difficulty))

    library = load_library(LIBRARY)
    if isinstance(fence, CraneFence):
        env.world.resolver = with_limit(env.world.resolver, actuator.limit)
    terrain = HeightMap.flat(0.0)

    def reset(ep: int):
        nonlocal terrain
        index = (pile if pile is not None else ep) % n_piles
        out = env.reset(seed=seed + ep, options={"pile": index})
        terrain = world_terrain(env.world, library[index])
        if isinstance(fence, CraneFence):
            actuator.set_fence(fence.with_terrain(terrain))
        return out

    episode = 0
    obs, info = reset(episode)
    status = {"mode": "auto"}

    # zenoh's threads: decode and count every message, keep the newest; nothing blocks
    def on_cmd(sample) -> None:
        m = drops.decode("cmd/out", schema.decode_command, sample.payload.to_bytes())
        if m is not None:
            actuator.offer(m)

    def on_mode(sample) -> None:
        m = drops.decode("mode", schema.decode_mode, sample.payload.to_bytes())
        if m is not None:
            status["mode"] = m

    def on_estop(key: str):
        def cb(sample) -> None:
            latch = drops.decode(key, schema.decode_estop, sample.payload.to_bytes())
            if latch is None or estop_request(tc, key, latch, drops) is None:
                return
            if latch:
                actuator.latch()
                log.warning("e-stop latched")
            elif actuator.latched:
                if actuator.request_reset(time.time()):
                    log.warning("e-stop reset")
                else:
                    log.warning("e-stop reset refused: motion is commanded")

        return cb

    period = 1.0 / tc.tick_hz
    steps = 0
    end = None if duration is None else time.monotonic() + duration
    try:
        with open_session(session_config(tc)) as session:
            subs = [
                session.declare_subscriber(
                    tc.key("cmd/out"), zenoh.handlers.Callback(on_cmd, indirect=False)
                ),
                session.declare_subscriber(tc.key("mode"), on_mode),
                session.declare_subscriber(tc.key("estop"), on_estop("estop")),
                session.declare_subscriber(tc.key(RESET_KEY), on_estop(RESET_KEY)),
            ]
            st_pub = session.declare_publisher(tc.key("state"), express=True)
            cam_pub = session.declare_publisher(tc.key("camera"), express=True)
            ground_pub = session.declare_publisher(tc.key("terrain"))
            sent_terrain = (None, -math.inf)  # (the terrain, when) last published
            diag = DiagReporter(
                session,
                tc.key("diag/sim"),
                "sim",
                drops,
                lambda: {"estop": actuator.latched, "mode": status["mode"], "episode": episode},
            )
            announce(tc, "sim")
            log.info(
                "sim: pile %s, %g Hz, fence %s",
                pile if pile is not None else "per episode",
                tc.tick_hz,
                "on" if fence is not None else "off",
            )
            w = env.world.state()
            next_tick = time.monotonic()
            while not stop.is_set() and (end is None or time.monotonic() < end):
                diag.tick()
                if sent_terrain[0] is not terrain or time.monotonic() - sent_terrain[1] > 1.0:
                    ground_pub.put(schema.encode_terrain(terrain, time.time()))
                    sent_terrain = (terrain, time.monotonic())
                applied = actuator.command(time.time(), w.tip, w)
                use = applied.cmd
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
                    grapple=w.grapple_pos,
                    grapple_vel=w.grapple_vel,
                    grapple_yaw=w.grapple_yaw,
                    grip_opening=info["jaw_open_fraction"],
                    load=w.load,
                    mode=status["mode"],
                    estop=actuator.latched,
                    seq=steps - 1,
                    obs=obs["state"],
                    info={**info, "tip_vel": w.tip_vel, "episode": episode},
                    extra={
                        "applied": {
                            "v_tip": [float(v) for v in use.v_tip],
                            "rotate": use.rotate,
                            "grip": use.grip,
                            "source": applied.source,
                            "stamp": applied.stamp,
                            "ref": applied.ref,
                            "limited": applied.limited,
                        }
                    },
                )
                st_pub.put(st.to_json())
                if (done or trunc) and on_done == "reset":
                    episode += 1
                    obs, info = reset(episode)
                    w = env.world.state()
                next_tick = max(next_tick + period, time.monotonic())
                stop.wait(max(0.0, next_tick - time.monotonic()))
            for sub in subs:
                sub.undeclare()
            diag.close()
    finally:
        env.close()
    return steps
