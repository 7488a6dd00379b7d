"""Run every node on this machine: the mixer (the hub), the simulated crane, an agent and,
once the agent drives, a scripted operator that takes over mid-grasp, each in its own
process over loopback; with --view, also the live 3D view of the crane in Rerun.

At the end it prints a timeline of who was in control, the crane tip and the logs held.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import threading
import time
from pathlib import Path

from craneassist.argtypes import existing_file, nonnegative_float, view_target
from craneassist.bridge.nodes.transport import (
    DEFAULT_HUB,
    add_tls_options,
    endpoint,
    secure_endpoint,
)
from craneassist.errors import InvalidInput

log = logging.getLogger(__name__)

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
#: the period of the sim's state messages the timeline counts [s]
TICK = 0.05


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy", default="scripted", help="the agent's policy (name, checkpoint or module:attr)"
    )
    parser.add_argument(
        "--profile",
        type=existing_file,
        default=None,
        help="operator profile (TOML or JSON; default: a built-in take-over)",
    )
    parser.add_argument(
        "--zones",
        type=existing_file,
        default=None,
        help="geo-fence zone file for the mixer and the sim",
    )
    parser.add_argument(
        "--hub",
        type=endpoint,
        default=None,
        help=f"the mixer's listen endpoint (default: {DEFAULT_HUB}, tls/ with --tls)",
    )
    parser.add_argument(
        "--duration",
        type=nonnegative_float,
        default=20.0,
        help="seconds to run once the agent drives; 0: until Ctrl-C",
    )
    parser.add_argument(
        "--view",
        type=view_target,
        default=None,
        metavar="TARGET",
        help="also run the view node (craneassist bridge view): 'web' (the viewer served on "
        "loopback), a rerun+http:// URL of a running viewer, or a .rrd file (needs the view extra)",
    )
    add_tls_options(parser)


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.config import ROLES
    from craneassist.bridge.tls import check_tls_dir

    hub = args.hub or (secure_endpoint(DEFAULT_HUB) if args.tls else DEFAULT_HUB)
    extra: list[str] = []
    if args.tls:
        for role in ROLES:  # every node's certificate is there, before any node starts
            check_tls_dir(args.tls, role)
        extra = ["--tls", args.tls] + (["--acl", args.acl] if args.acl else [])
    elif args.acl:
        raise InvalidInput(
            "--acl: access control needs --tls DIR (certificates tell the peers apart)"
        )
    return launch_all(
        extra,
        args.policy,
        str(args.profile) if args.profile else None,
        str(args.zones) if args.zones else None,
        hub,
        duration=args.duration if args.duration > 0 else None,
        tls=args.tls,
        acl=args.acl,
        view=args.view,
    )


class Observer:
    """Records ``cmd/out`` (who drives) and ``state`` (tip, logs held) for the timeline."""

    def __init__(self, session, tc) -> None:
        self.lock = threading.Lock()
        self.rows: list[tuple[float, str, bool, tuple[float, ...], int, int]] = []
        self.source, self.limited = "none", False
        self.agent_seen = threading.Event()
        self.t0 = time.monotonic()
        self.subs = [
            session.declare_subscriber(tc.key("cmd/out"), self._out),
            session.declare_subscriber(tc.key("state"), self._state),
            session.declare_subscriber(tc.key("cmd/agent"), lambda s: self.agent_seen.set()),
        ]

    def _out(self, sample) -> None:
        from craneassist.bridge import schema

        try:
            m = schema.decode_command(sample.payload.to_bytes())
        except InvalidInput:
            return
        with self.lock:
            self.source, self.limited = m.source or "none", bool(m.limited)

    def _state(self, sample) -> None:
        from craneassist.bridge import schema

        try:
            st = schema.decode_state(sample.payload.to_bytes())
        except InvalidInput:
            return
        info = st.info or {}
        with self.lock:
            self.rows.append(
                (
                    time.monotonic() - self.t0,
                    self.source,
                    self.limited,
                    tuple(float(v) for v in st.tip),
                    int(info.get("n_grasped", 0)),
                    int(info.get("episode", 0)),
                )
            )

    @staticmethod
    def _line(t, src, lim, tip, held, ep) -> str:
        return (
            f"  t={t:6.2f} s  episode {ep}  {src:<8} {'limited' if lim else '       '} "
            f"tip=({tip[0]:6.2f}, {tip[1]:6.2f}, {tip[2]:5.2f}) m  logs held {held}"
        )

    def timeline(self) -> list[str]:
        """One line per change of (source, logs held, episode), and the last state."""
        with self.lock:
            rows = list(self.rows)
        lines, prev = [], None
        for row in rows:
            key = (row[1], row[4], row[5])
            if key != prev:
                lines.append(self._line(*row))
                prev = key
        if rows:
            lines.append(self._line(*rows[-1]) + "  (end)")
        return lines

    def shares(self) -> dict[str, float]:
        """Seconds of sim ticks under each source."""
        with self.lock:
            rows = list(self.rows)
        out: dict[str, float] = {}
        for _, src, *_ in rows:
            out[src] = out.get(src, 0.0) + TICK
        return out


def launch_all(
    args: list[str],
    policy: str = "scripted",
    profile: str | None = None,
    zones: str | None = None,
    hub: str = DEFAULT_HUB,
    duration: float | None = 20.0,
    startup_timeout: float = 60.0,
    out=None,
    tls: str | None = None,
    acl: str | None = None,
    view: str | None = None,
) -> int:
    """Mixer (the hub), sim, agent and a scripted operator as separate processes on loopback.

    ``args`` are passed to every node (``--tls DIR`` among them where ``tls`` is given: this
    process then watches with the operator's certificate). The operator (``profile``, default
    :data:`TAKEOVER_PROFILE`) starts once the agent drives, so it takes over mid-grasp.
    Runs ``duration`` [s] from then (None: until Ctrl-C), stops every node with SIGINT and
    prints a timeline of who was in control, the tip and the logs held to ``out`` (default
    stdout). With ``view`` (a ``--view`` target of ``craneassist bridge view``) the view node
    runs too, drawing the ``zones``; it starts after the mixer, the sim and the agent, and
    only those three are watched for an early exit. Returns 0, or 1 when the nodes never
    came up or one died.
    """
    import signal
    import tempfile

    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import open_session, session_config
    from craneassist.bridge.profile import OperatorProfile

    out = out or sys.stdout
    base = [sys.executable, "-m", "craneassist.bridge.nodes"]
    cmds = [
        base + ["mixer", "--listen", hub] + (["--zones", zones] if zones else []) + args,
        base + ["sim", "--connect", hub] + (["--zones", zones] if zones else []) + args,
        base + ["agent", "--connect", hub, "--policy", policy] + args,
    ]
    if view is not None:
        cmds.append(
            base
            + ["view", "--connect", hub, "--view", str(view)]
            + (["--zones", zones] if zones else [])
            + args
        )
    tmp = tempfile.TemporaryDirectory()
    if profile is None:
        profile = str(Path(tmp.name) / "takeover.json")
        Path(profile).write_text(json.dumps(TAKEOVER_PROFILE))
    OperatorProfile.from_file(profile)  # a malformed profile fails here, before anything starts
    tc = TransportConfig(connect=(hub,), tls=tls, role="operator" if tls else None, acl=acl)
    procs = [subprocess.Popen(c) for c in cmds[:1]]
    rc = 0

    def say(text: str) -> None:
        print(text, file=out, flush=True)

    try:
        time.sleep(0.3)  # the hub listens before the others connect
        procs += [subprocess.Popen(c) for c in cmds[1:]]
        with open_session(session_config(tc)) as session:
            obs = Observer(session, tc)
            say(
                f"craneassist bridge all: mixer hub on {hub}, sim, agent ({policy})"
                + (f", view ({view})" if view is not None else "")
                + "; waiting for the agent"
            )
            end = time.monotonic() + startup_timeout
            while not obs.agent_seen.wait(0.2):
                if time.monotonic() > end or any(p.poll() is not None for p in procs):
                    say("craneassist bridge all: the nodes did not come up")
                    return 1
            say(f"agent drives; operator profile {Path(profile).name} starts now")
            procs.append(
                subprocess.Popen(base + ["operator", "--connect", hub, "--profile", profile] + args)
            )
            with obs.lock:
                obs.t0 = time.monotonic()
                obs.rows.clear()
            stop_at = None if duration is None else time.monotonic() + duration
            try:
                while stop_at is None or time.monotonic() < stop_at:
                    if any(p.poll() is not None for p in procs[:3]):
                        say("craneassist bridge all: a node exited early")
                        rc = 1
                        break
                    time.sleep(0.1)
            except KeyboardInterrupt:
                pass
            for sub in obs.subs:
                sub.undeclare()
            say("timeline (source on cmd/out, sim tip, logs held):")
            say("\n".join(obs.timeline()))
            shares = obs.shares()
            say(
                "seconds in control: "
                + ", ".join(f"{k} {v:.1f}" for k, v in sorted(shares.items()))
            )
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
