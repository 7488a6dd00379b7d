"""Shared control, in one process, on the simulated crane: an agent (the shipped PPO agent by
default, ``--policy scripted`` for the scripted expert) grasps logs in the PyBullet world, a
scripted operator takes over mid-grasp, pushes the crane against the geo-fence around the
forwarder's cab (it holds), releases, and the agent resumes and finishes its grasp. Prints a
timeline and writes a PNG (tip path, zones, who was in control).

The Zenoh mixer node's ``craneassist.bridge.Mixer`` (Arbiter + fence) sits between the
command sources and the crane, here with the tip fence (``GeoFence``) of
``examples/zones.toml``, which shows the tip held at the cab's margin (the nodes keep the
whole crane out, docs/bridge.md); the crane is the grasping env's PyBullet world
(``env.step`` resolves the filtered tip velocity into joint drives). The cab zone is read
from the bundled URDF (kind ``urdf_box``).
Over Zenoh instead: ``craneassist bridge all --zones examples/zones.toml``.

With ``--tls DIR`` (certificates of ``craneassist bridge keys --out DIR``) the same run goes
over authenticated Zenoh on loopback: the mixer is a Zenoh node (mutual TLS, access control
by role), and this process publishes ``state`` as the crane, ``cmd/agent`` as the agent and
``cmd/operator`` as the operator, each with its role's certificate, and applies the
``cmd/out`` that answers them, tick by tick.

    python examples/teleop_agent_demo.py                 # writes runs/teleop_demo.png
    python examples/teleop_agent_demo.py --policy scripted --out runs/teleop_scripted.png
    craneassist bridge keys --out keys && python examples/teleop_agent_demo.py --tls keys
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from craneassist.argtypes import positive_float
from craneassist.bridge import Arbiter, GeoFence, Mixer
from craneassist.bridge.profile import OperatorProfile
from craneassist.policies import load
from craneassist.sim.config import EnvConfig, SimConfig
from craneassist.sim.env import make_env

HERE = Path(__file__).resolve().parent
DT = 0.05
PILE = 0  # evaluation pile
DEFAULT_OUT = Path("runs") / "teleop_demo.png"
# The operator takes over mid-grasp: once the grasp point is within TAKEOVER_XY [m]
# horizontally of the agent's target and TAKEOVER_Z [m] above it (the agent descends onto
# the pile, its jaws still open), whichever agent drives and however fast it gets there.
TAKEOVER_XY = 0.5
TAKEOVER_Z = 0.3

# Operator, from the take-over: lifts (deadman held), drives along the vehicle and then
# against the cab's side (the fence holds), releases.
PROFILE = {
    "rate": 20.0,
    "segment": [
        {"duration": 1.0, "deadman": True, "v_tip": [0.0, 0.0, 0.6], "label": "take over: lift"},
        {
            "duration": 7.4,
            "deadman": True,
            "v_tip": [1.0, 0.0, 0.0],
            "label": "drive along the vehicle",
        },
        {
            "duration": 3.0,
            "deadman": True,
            "v_tip": [0.0, 0.9, 0.0],
            "label": "push against the cab",
        },
        {"duration": 0.5, "deadman": True, "v_tip": [0.0, 0.0, 0.0], "label": "hold"},
        {"duration": 60.0, "deadman": False, "label": "release"},
    ],
}


class LocalMixer:
    """The mixer in this process (``craneassist.bridge.Mixer``), one decision per tick."""

    def __init__(self, fence: GeoFence):
        self.mixer = Mixer(Arbiter(), fence)

    def decide(self, t: float, state, agent_cmd, seg):
        """(command, source, limited) at sim time ``t`` [s] for the crane's ``state``, the
        agent's command and the operator's profile segment (None: the operator is idle)."""
        m = self.mixer
        m.update_tip(state.tip)
        if seg is not None:
            m.arbiter.submit("operator", seg.cmd, t, deadman=seg.deadman)
        m.arbiter.submit("agent", agent_cmd, t)
        out = m.output(t)
        return out.cmd, out.source, out.limited

    def close(self) -> None:
        pass


class WireMixer:
    """The mixer as a Zenoh node under mutual TLS on loopback (``run_mixer`` on a thread of
    this process, with its own session and certificate); this process speaks for the crane
    (``state``), the agent (``cmd/agent``) and the operator (``cmd/operator``), one session
    and certificate each, and each tick applies the ``cmd/out`` that answers the tick's
    commands (its ``ref`` is the winning command's stamp).

    Args:
        tls: the certificate directory (``craneassist bridge keys --out DIR``).
        fence: the mixer's geo-fence.
        timeout: longest wait for the mixer [s].
    """

    def __init__(self, tls: str, fence: GeoFence, timeout: float = 20.0):
        import socket
        import threading

        from craneassist.bridge.config import TransportConfig
        from craneassist.bridge.nodes.mixer import run_mixer
        from craneassist.bridge.nodes.transport import open_session, session_config, wait_matched

        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        hub = f"tls/127.0.0.1:{port}"
        self.timeout = timeout
        self._stop = threading.Event()
        tc = TransportConfig(listen=(hub,), tls=tls, role="mixer")
        self._thread = threading.Thread(
            target=run_mixer, args=(tc, None, fence), kwargs={"stop": self._stop}, daemon=True
        )
        self._thread.start()
        self.tc = TransportConfig(connect=(hub,), tls=tls, role="sim")
        self._sessions = [
            open_session(session_config(TransportConfig(connect=(hub,), tls=tls, role=role)))
            for role in ("sim", "agent", "operator")
        ]
        sim, agent, operator = self._sessions
        self._cond = threading.Condition()
        self._outs: dict[float, object] = {}
        self._sub = sim.declare_subscriber(self.tc.key("cmd/out"), self._on_out)
        self._pubs = {
            "state": sim.declare_publisher(self.tc.key("state"), express=True),
            "agent": agent.declare_publisher(self.tc.key("cmd/agent"), express=True),
            "operator": operator.declare_publisher(self.tc.key("cmd/operator"), express=True),
        }
        if not wait_matched(self._pubs.values(), timeout):
            self.close()
            raise RuntimeError(f"the mixer on {hub} did not answer within {timeout} s")

    def _on_out(self, sample) -> None:
        from craneassist.bridge import schema
        from craneassist.errors import InvalidInput

        try:
            m = schema.decode_command(sample.payload.to_bytes())
        except InvalidInput:
            return
        if m.ref is not None:
            with self._cond:
                self._outs[m.ref] = m
                self._cond.notify_all()

    def decide(self, t: float, state, agent_cmd, seg):
        """As :meth:`LocalMixer.decide`, over the wire (stamps: this host's wall clock)."""
        import time

        from craneassist.bridge import schema

        msg = schema.StateMsg(time.time(), state.q, state.qdot, state.tip)
        self._pubs["state"].put(msg.to_json())
        want = None
        if seg is not None:
            stamp = time.time()
            self._pubs["operator"].put(schema.encode_command(seg.cmd, stamp, deadman=seg.deadman))
            want = stamp if seg.deadman else None
        stamp = time.time()
        self._pubs["agent"].put(schema.encode_command(agent_cmd, stamp))
        want = stamp if want is None else want  # a held deadman wins over the agent
        with self._cond:
            if not self._cond.wait_for(lambda: want in self._outs, self.timeout):
                raise RuntimeError(f"no cmd/out answered the command stamped {want}")
            out = self._outs.pop(want)
            self._outs.clear()
        return out.cmd, out.source, bool(out.limited)

    def close(self) -> None:
        """Undeclare, close the sessions, stop the mixer node."""
        self._sub.undeclare()
        for s in self._sessions:
            s.close()
        self._stop.set()
        self._thread.join(10)


def run(seconds: float = 34.0, policy: str = "ppo", tls: str | None = None) -> dict:
    """Run the demo for ``seconds`` [s] of sim time with the agent ``policy`` (a registered
    name or a checkpoint); ``tls``: a certificate directory, and the commands go over
    authenticated Zenoh (:class:`WireMixer`). Returns the timeline rows, the fence and whether
    the grasp succeeded.
    """
    sim = SimConfig()
    steps = int(seconds / DT) + 1
    env = make_env(
        EnvConfig(sim=replace(sim, episode=replace(sim.episode, steps=steps)), pile_library="eval")
    )
    fence = GeoFence.from_file(HERE / "zones.toml")
    cab = next(k for k in fence.keepouts if k.name == "cab")
    profile = OperatorProfile.from_dict(PROFILE)
    agent = load(policy)
    agent.reset()
    obs, info = env.reset(seed=PILE, options={"pile": PILE})
    rows = []
    t_op = None  # when the operator took over [s]
    mixer = LocalMixer(fence) if tls is None else WireMixer(tls, fence)
    try:
        for k in range(int(seconds / DT)):
            t = k * DT
            state = env.world.state()
            tip = state.tip.copy()
            if t_op is None and _over_the_pile(info):
                t_op = t
            seg = profile.segment_at(t - t_op) if t_op is not None else None
            # the agent keeps watching while overridden: it acts on every state
            cmd, source, limited = mixer.decide(t, state, agent.act(obs, info), seg)
            obs, _, done, _, info = env.step(env.action_from_command(cmd))
            rows.append(
                (
                    t,
                    *tip,
                    source,
                    limited,
                    cab.signed_distance(tip)[0],
                    getattr(agent, "phase", "-"),
                    seg.label if seg else ("idle" if t_op is None else ""),
                    info["n_grasped"],
                )
            )
            if done:
                break
    finally:
        mixer.close()
        env.close()
    return {"rows": rows, "fence": fence, "success": bool(info.get("is_success"))}


def _over_the_pile(info: dict) -> bool:
    gp, target = np.asarray(info["grasp_point"]), np.asarray(info["target"])
    return bool(np.hypot(*(gp[:2] - target[:2])) < TAKEOVER_XY and gp[2] - target[2] < TAKEOVER_Z)


def timeline(rows) -> list[str]:
    lines, prev = [], None
    for t, x, y, z, src, lim, cab, phase, label, held in rows:
        key = (src, lim, phase, held)
        if key != prev:
            lines.append(
                f"  t={t:5.2f} s  {src:<8} {'LIMITED' if lim else '       '} agent:{phase:<8} "
                f"operator:{label:<24} tip=({x:5.2f}, {y:5.2f}, {z:5.2f}) cab {cab:5.2f} m  held {held}"
            )
            prev = key
    return lines


def plot(rows, fence: GeoFence, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    arr = np.array([r[1:4] for r in rows])
    src = [r[4] for r in rows]
    colours = {"agent": "tab:blue", "operator": "tab:red", "blend": "tab:purple", "none": "grey"}
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.5))
    for k in fence.keepouts:
        if hasattr(k, "radius"):
            ax.add_patch(Circle(k.center, k.radius, color="k", alpha=0.25))
            ax.add_patch(
                Circle(k.center, k.radius + fence.config.margin, fill=False, ls="--", color="k")
            )
        else:
            ax.add_patch(Rectangle(k.min[:2], *(k.max - k.min)[:2], color="k", alpha=0.25))
            m = fence.config.margin
            ax.add_patch(
                Rectangle(
                    k.min[:2] - m, *((k.max - k.min)[:2] + 2 * m), fill=False, ls="--", color="k"
                )
            )
        c = k.center if hasattr(k, "radius") else 0.5 * (k.min + k.max)[:2]
        ax.annotate(k.name, c, ha="center", va="center")
    if fence.max_reach:
        ax.add_patch(Circle(fence.axis, fence.max_reach, fill=False, color="tab:green", ls=":"))
    for s, col in colours.items():
        idx = [i for i, v in enumerate(src) if v == s]
        if idx:
            ax.scatter(arr[idx, 0], arr[idx, 1], s=6, color=col, label=f"{s} in control")
    ax.plot(*arr[0, :2], "k^", label="start")
    ax.set_aspect("equal")
    ax.set_xlim(-7, 9)
    ax.set_ylim(-8, 6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("crane tip path (top view), zones with the fence margin dashed")
    ax.legend(loc="lower left", fontsize=8)
    t = np.array([r[0] for r in rows])
    cab = np.array([r[6] for r in rows])
    ax2.plot(t, cab, "k", label="tip distance to the cab [m]")
    ax2.axhline(fence.config.margin, color="k", ls="--", lw=0.8, label="fence margin")
    ax2.plot(t, arr[:, 2], color="tab:orange", label="tip height z [m]")
    for i in range(len(t)):
        ax2.axvspan(t[i], t[i] + DT, color=colours[src[i]], alpha=0.12, lw=0)
    lim = np.array([r[5] for r in rows])
    ax2.plot(t[lim], np.zeros(lim.sum()) - 0.3, "|", color="tab:red", label="fence limited")
    ax2.set_xlabel("time [s]  (background: blue agent, red operator)")
    ax2.legend(fontsize=8)
    ax2.set_title("who was in control, and the fence")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--policy", default="ppo", help="the agent: a registered policy name or a checkpoint"
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where the figure goes (PNG)")
    p.add_argument("--seconds", type=positive_float, default=34.0, help="sim time to run [s]")
    p.add_argument(
        "--tls",
        default=None,
        metavar="DIR",
        help="run the mixer as a Zenoh node with the certificates in DIR "
        "(craneassist bridge keys --out DIR): every command over authenticated Zenoh",
    )
    args = p.parse_args(argv)
    if args.tls is not None:
        from craneassist.bridge.tls import check_tls_dir

        for role in ("sim", "mixer", "agent", "operator"):
            check_tls_dir(args.tls, role)
    res = run(args.seconds, args.policy, args.tls)
    if args.tls is not None:
        print(f"commands over Zenoh with mutual TLS (certificates in {args.tls})")
    rows, fence = res["rows"], res["fence"]
    print("timeline (source, fence, agent phase, operator segment):")
    print("\n".join(timeline(rows)))
    cab = min(r[6] for r in rows)
    inside = sum(
        bool(fence.violations(r[1:4]))
        and any(k.signed_distance(np.array(r[1:4]))[0] < 0 for k in fence.keepouts)
        for r in rows
    )
    print(
        f"closest approach to the cab: {cab:.3f} m (margin {fence.config.margin} m); "
        f"ticks inside a keep-out volume: {inside}; final agent phase: {rows[-1][7]}, "
        f"logs held {rows[-1][9]}, grasp {'succeeded' if res['success'] else 'not finished'}"
    )
    plot(rows, fence, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
