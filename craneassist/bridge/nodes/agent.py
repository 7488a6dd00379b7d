"""Run the agent node: a policy plugin reads each new state (with the newest camera image)
and publishes its tip-velocity command on cmd/agent.

Without a fresh observation the agent publishes nothing, so the mixer's timeout stops the
crane.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from craneassist.argtypes import positive_float
from craneassist.bridge.nodes.transport import DEFAULT_HUB, add_transport_options
from craneassist.errors import InvalidInput

if TYPE_CHECKING:
    from craneassist.bridge.config import TransportConfig

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    add_transport_options(parser, connect=(DEFAULT_HUB,))
    parser.add_argument(
        "--policy",
        default="scripted",
        help="registered policy name, checkpoint path, or module:attr of a Policy factory",
    )
    parser.add_argument(
        "--obs-timeout",
        type=positive_float,
        default=0.2,
        help="oldest camera image the agent acts on [s]",
    )


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.nodes.transport import setup_logging, transport_from_args

    setup_logging()
    run_agent(transport_from_args(args, "agent"), args.policy, obs_timeout=args.obs_timeout)
    return 0


def load_policy(name: str):
    """A registered policy name or checkpoint path, or ``module:attr`` (a Policy factory)."""
    if ":" in name and not Path(name).exists():
        import importlib

        mod, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as exc:
            raise InvalidInput(f"cannot import policy {name!r}: {exc}") from None
        return factory()
    from craneassist.policies import load

    return load(name)


def run_agent(
    tc: TransportConfig,
    policy_name: str,
    stop: threading.Event | None = None,
    obs_timeout: float = 0.2,
) -> int:
    """Run a policy on each new ``state`` (with the newest ``camera``) and publish ``cmd/agent``.

    The agent reacts to the sim's state instead of keeping its own tick, so a command is on
    ``cmd/out`` before the sim's next step. Where the state carries the simulator's
    privileged ``info`` it is passed on, ``policy.act(obs, info)`` (the scripted expert
    needs it; learned policies use only ``obs``); a new episode number resets the policy.
    Without a fresh observation (state and camera within ``obs_timeout`` [s]) it publishes
    nothing: the mixer's timeout then stops the crane. Returns the number of commands.
    """
    import math

    import numpy as np

    from craneassist.bridge import schema
    from craneassist.bridge.nodes.diag import DiagReporter
    from craneassist.bridge.nodes.transport import (
        StopSignal,
        announce,
        open_session,
        session_config,
    )

    stop = stop or StopSignal().event
    policy = load_policy(policy_name)
    policy.reset()
    drops = schema.DropCounter()
    news = threading.Event()
    latest: dict[str, tuple[object, float] | None] = {"state": None, "camera": None}
    decoders = {"state": schema.decode_state, "camera": schema.decode_camera}

    def keep(key: str):
        # zenoh's thread: decode (every message is checked and counted, even one a newer
        # one replaces before the loop acts), keep the newest with its time, wake the loop
        decoder = decoders[key]

        def cb(sample) -> None:
            msg = drops.decode(key, decoder, sample.payload.to_bytes())
            if msg is None:
                return
            latest[key] = (msg, time.monotonic())
            if key == "state":
                news.set()

        return cb

    n = 0
    with open_session(session_config(tc)) as session:
        subs = [session.declare_subscriber(tc.key(k), keep(k)) for k in ("state", "camera")]
        pub = session.declare_publisher(tc.key("cmd/agent"), express=True)
        diag = DiagReporter(
            session, tc.key("diag/agent"), "agent", drops, lambda: {"policy": policy_name}
        )
        announce(tc, "agent")
        log.info("agent: policy %s", policy_name)
        cam = None
        t_cam = t_seen = -math.inf
        episode = None
        while not stop.is_set():
            diag.tick()
            if not news.wait(0.1):
                continue
            news.clear()
            got_state, got_cam = latest["state"], latest["camera"]
            if got_cam is not None and got_cam[1] > t_seen:
                t_seen = got_cam[1]
                cam, t_cam = got_cam
            state = got_state[0] if got_state else None
            now = time.monotonic()
            if state is None:
                continue
            if state.obs is None:
                drops.drop("state", "no obs", "the state carries no policy observation")
                continue
            if now - t_cam > obs_timeout:
                drops.drop("state", "no fresh camera", f"no camera image within {obs_timeout:g} s")
                continue
            info = state.info
            if info is not None and info.get("episode") != episode:
                if episode is not None:
                    policy.reset()
                episode = info.get("episode")
            try:
                cmd = policy.act({"state": state.obs.astype(np.float32), "camera": cam}, info)
            except (KeyError, IndexError, TypeError, ValueError) as exc:
                # a well-formed state this policy cannot use (an observation of another
                # length, info without the fields a privileged policy reads): refused, counted
                drops.drop("state", "unusable state", f"{type(exc).__name__}: {exc}")
                continue
            pub.put(schema.encode_command(cmd, time.time(), seq=n))
            drops.count("published")
            n += 1
        for sub in subs:
            sub.undeclare()
        diag.close()
    return n
