"""Shared control, in one process: an agent loads logs, a scripted operator takes over
mid-grasp, pushes the crane towards the cab (the geo-fence holds), releases, and the agent
resumes. Prints a timeline and writes a PNG (tip path, zones, who was in control).

The same objects as the Zenoh mixer node (``craneassist.bridge.Mixer``: Arbiter + GeoFence)
sit between the command sources and the resolver; the crane is the bundled crane's
kinematics (q += qdot * dt through ``CartesianResolver`` with the fence's barrier rows).
Over Zenoh instead: ``craneassist bridge all --profile examples/operator_takeover.toml``.

    python examples/teleop_agent_demo.py --out docs/img/teleop_demo.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from craneassist.bridge import Arbiter, GeoFence, Mixer
from craneassist.bridge.profile import OperatorProfile
from craneassist.kinematics.crane_model import CraneModel
from craneassist.kinematics.resolver import CartesianResolver
from craneassist.kinematics.types import TipCommand

HERE = Path(__file__).resolve().parent
DT = 0.05

# Operator: idle, takes over mid-grasp (deadman) and drives towards the cab, releases.
PROFILE = {
    "rate": 20.0,
    "segment": [
        {"duration": 6.5, "deadman": False, "label": "idle"},
        {"duration": 1.0, "deadman": True, "v_tip": [0.0, 0.0, 0.5], "label": "take over: lift"},
        {"duration": 9.0, "deadman": True, "v_tip": [-0.9, 0.3, 0.0], "label": "push towards the cab"},
        {"duration": 1.0, "deadman": True, "v_tip": [0.0, 0.0, 0.0], "label": "hold"},
        {"duration": 15.0, "deadman": False, "label": "release"},
    ],
}


class LoadingAgent:
    """A phased grasp planner on a known log: above it, down, close, lift (a stand-in for
    ``craneassist.policies.load("ppo")``, which needs the simulator's camera)."""

    def __init__(self, log: np.ndarray, speed: float = 0.6):
        self.log, self.speed, self.phase, self.closed = np.asarray(log, float), speed, "approach", 0

    def act(self, tip: np.ndarray) -> TipCommand:
        above = self.log + [0.0, 0.0, 1.2]
        if self.phase in ("approach", "descend"):
            goal = above if self.phase == "approach" else self.log + [0.0, 0.0, 0.45]
            err = goal - tip
            if np.linalg.norm(err) < 0.05:
                self.phase = "descend" if self.phase == "approach" else "close"
            v = np.clip(1.5 * err, -self.speed, self.speed)
            return TipCommand(v_tip=v, grip=-1.0)
        if self.phase == "close":
            self.closed += 1
            if self.closed > 20:
                self.phase = "lift"
            return TipCommand(grip=1.0)
        return TipCommand(v_tip=np.clip(1.5 * (above + [0, 0, 0.8] - tip), -self.speed, self.speed), grip=1.0)


def run(seconds: float = 32.0) -> dict:
    crane = CraneModel.default()
    resolver = CartesianResolver(crane)
    fence = GeoFence.from_file(HERE / "zones.toml")
    mixer = Mixer(Arbiter(), fence)
    profile = OperatorProfile.from_dict(PROFILE)
    q = crane.neutral()
    agent = LoadingAgent(log=np.array([5.5, -2.5, 0.3]))
    rows = []
    for k in range(int(seconds / DT)):
        t = k * DT
        tip = crane.tip_position(q)
        mixer.update_tip(tip)
        seg = profile.segment_at(t)
        if seg is not None:
            mixer.arbiter.submit("operator", seg.cmd, t, deadman=seg.deadman)
        if not (seg is not None and seg.deadman):  # the agent re-plans when it has control back
            mixer.arbiter.submit("agent", agent.act(tip), t)
        out = mixer.output(t)
        A, b = fence.constraints(tip)
        res = resolver.solve(q, out.cmd.v_tip, A, b)
        q = q + DT * res.qdot
        cab = fence.keepouts[0].signed_distance(tip)[0]
        rows.append((t, *tip, out.source, out.limited, cab, agent.phase, seg.label if seg else ""))
    return {"rows": rows, "fence": fence}


def timeline(rows) -> list[str]:
    lines, prev = [], None
    for t, x, y, z, src, lim, cab, phase, label in rows:
        key = (src, lim, phase)
        if key != prev:
            lines.append(f"  t={t:5.2f} s  {src:<8} {'LIMITED' if lim else '       '} agent:{phase:<8} "
                         f"operator:{label:<22} tip=({x:5.2f}, {y:5.2f}, {z:5.2f}) cab distance {cab:5.2f} m")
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
            ax.add_patch(Circle(k.center, k.radius + fence.config.margin, fill=False, ls="--", color="k"))
        else:
            ax.add_patch(Rectangle(k.min[:2], *(k.max - k.min)[:2], color="k", alpha=0.25))
            m = fence.config.margin
            ax.add_patch(Rectangle(k.min[:2] - m, *((k.max - k.min)[:2] + 2 * m), fill=False, ls="--", color="k"))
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
    ax.set_xlim(-3, 9)
    ax.set_ylim(-6, 5)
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
    p.add_argument("--out", type=Path, default=Path("teleop_demo.png"))
    p.add_argument("--seconds", type=float, default=32.0)
    args = p.parse_args(argv)
    res = run(args.seconds)
    rows, fence = res["rows"], res["fence"]
    print("timeline (source, fence, agent phase, operator segment):")
    print("\n".join(timeline(rows)))
    cab = min(r[6] for r in rows)
    inside = sum(bool(fence.violations(r[1:4])) and any(
        k.signed_distance(np.array(r[1:4]))[0] < 0 for k in fence.keepouts) for r in rows)
    print(f"closest approach to the cab: {cab:.3f} m (margin {fence.config.margin} m); "
          f"ticks inside a keep-out volume: {inside}; final agent phase: {rows[-1][7]}")
    plot(rows, fence, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
