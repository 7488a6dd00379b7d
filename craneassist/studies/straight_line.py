"""Straight tip moves at full demand under the hydraulic model: coordinated and per joint.

The crane tip is driven ``--length`` (3 m) along a straight line in PyBullet, commanded at
full demand (``--speed``, 4 m/s, the environment's full-scale action: a tip speed the pump
cannot feed), in two ways:

- **coordinated**: the resolver under the hydraulic model
  (``CartesianResolver(crane, hydraulics=...)``, ``CraneConfig(hydraulics="default")``):
  every cylinder within its speed and the pump within its flow, the motion scaled along the
  commanded direction;
- **per-joint clipping**, as a crane without coordination (:class:`PerJointClipping`): the
  resolver without the model (joint limits only) gives q̇; each joint is clipped to its own
  cylinder's speed; where the functions then need more flow than the pump gives, the pump
  feeds them in order of rising load pressure (by default slew, telescope, outer boom, main
  boom: the main boom, lifting everything, has the highest) and the function it cannot feed
  fully gets what is left, those after it nothing (they stall).

Both are driven by the same operator: the full demand along the line plus a cross-track
correction ``--gain`` x (closest point on the line - tip), without which the tip would drift
off a straight line even when every tick moves it along the command (the joints' paths are
curves, each tick holds q̇ for one control period, and the simulated joints lag). The move
ends when the tip has gone ``--length`` along the line, then the crane is stopped and
watched for ``--settle`` s.

The moves (:data:`MOVES`; ``--move``, or a move of one's own with ``--start-q`` and
``--direction``): ``lift``, 3 m straight up from 5.5 m out and 2.8 m up, where the pump is
the one limit that holds the command back; ``swing_in``, 3 m in and up towards the load
space from there, where the telescope's cylinder is at its top speed as well.

Writes ``straight_line.json`` (the figures, and each run's track) and ``straight_line.png``
(the paths and their distance from the line) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.argtypes import nonnegative_float, positive_float
from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import CraneModel
from craneassist.kinematics.hydraulics import HydraulicModel
from craneassist.kinematics.resolver import CartesianResolver, Resolution, ResolverConfig

#: Start configuration (a)-(d) of the study's moves [rad, rad, rad, m]: the tip 5.5 m out
#: and 2.8 m up, the telescope 1.2 m out.
START_Q = (0.0, 0.7, -1.5, 1.2)
#: The pump feeds the functions in this order (joints (a)-(d)): the one it cannot feed
#: fully slows, those after it stall.
FEED_ORDER = (0, 3, 2, 1)


class PerJointClipping(CartesianResolver):
    """A resolver as a crane without coordination moves: each cylinder saturates on its own.

    ``solve`` takes the answer of the resolver without the hydraulic model (joint limits
    only), clips each joint to its cylinder's speed at q
    (:meth:`~craneassist.kinematics.hydraulics.HydraulicModel.joint_speed_limits`), then
    shares the pump: the functions in ``order`` each get the flow they need while it lasts;
    the first that does not fit gets what is left (its joint slowed by that fraction), the
    rest none. The answer is that :class:`Resolution` with this q̇, its tip velocity and
    its flow.

    Args:
        crane: The crane model.
        hydraulics: The crane's hydraulic model.
        config: Resolver parameters.
        order: Joints (0-3) in the order the pump feeds them.
    """

    def __init__(
        self,
        crane: CraneModel,
        hydraulics: HydraulicModel,
        config: ResolverConfig | None = None,
        order: Sequence[int] = FEED_ORDER,
    ):
        if sorted(order) != [0, 1, 2, 3]:
            raise InvalidInput(f"order must list the joints 0-3 once each, got {list(order)}")
        super().__init__(crane, config=config)
        self.model = hydraulics
        self.order = tuple(order)

    def solve(self, q: Any, v_tip: Any, A: Any = None, b: Any = None) -> Resolution:
        res = super().solve(q, v_tip, A, b)
        h = self.model
        vmax = np.array(h.joint_speed_limits(q))
        qdot = np.clip(res.qdot, -vmax, vmax)
        flows = h.flows(q, qdot)
        left = h.pump_max_flow
        for k in self.order:
            if flows[k] <= left:
                left -= flows[k]
            else:
                qdot[k] *= left / flows[k]
                left = 0.0
        v = self.crane.tip_jacobian(q) @ qdot
        return res._replace(qdot=qdot, v_tip=v, flow=h.flow(q, qdot.tolist()))


@dataclass(frozen=True)
class Move:
    """The straight move of the study (defaults: the module's constants)."""

    start_q: tuple[float, float, float, float] = START_Q
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    length: float = 3.0  # along the line [m]
    speed: float = 4.0  # commanded tip speed along the line (full demand) [m/s]
    gain: float = 5.0  # cross-track correction [1/s]
    settle: float = 0.5  # watched after the stop [s]
    max_time: float = 15.0  # the move gives up after this [s]


#: The study's moves.
MOVES = {
    "lift": Move(direction=(0.0, 0.0, 1.0)),
    "swing_in": Move(direction=(-0.6, 0.0, 0.8)),
}


def drive(world: Any, move: Move) -> dict[str, Any]:
    """Drive ``world``'s tip along ``move`` (its resolver as it is); the track and figures.

    Returns {"t", "tip", "along", "cross", "flow", "scale", "binding"} per control tick
    (lists), and "completed" (the tip went the whole length), "duration" [s] (to the end of
    the move), "max_cross" and "end_cross" [m] (largest distance from the line, over the
    move and the settling, and at the end), "mean_speed" [m/s], "max_flow" [L/min],
    "held_back" (of the ticks the answer was slowed, the fraction each limit held it).
    """
    from craneassist.kinematics.types import TipCommand

    d = np.asarray(move.direction, dtype=float)
    d /= np.linalg.norm(d)
    state = world.reset(q0=np.asarray(move.start_q, dtype=float))
    p0 = state.tip.copy()
    keys = ("t", "tip", "along", "cross", "flow", "scale", "binding")
    rec: dict[str, list] = {k: [] for k in keys}
    end_t, completed, stop_ticks = None, False, 0
    settle_ticks = int(round(move.settle / world.dt))
    while True:
        r = state.tip - p0
        along = float(r @ d)
        perp = r - along * d
        moving = end_t is None
        if moving and along >= move.length:
            end_t, completed = state.t, True
            moving = False
        if moving and state.t >= move.max_time:
            end_t, moving = state.t, False
        v = move.speed * d - move.gain * perp if moving else np.zeros(3)
        res = world.apply(TipCommand(v_tip=v))
        rec["t"].append(state.t)
        rec["tip"].append(state.tip.tolist())
        rec["along"].append(along)
        rec["cross"].append(float(np.linalg.norm(perp)))
        rec["flow"].append(res.flow)
        rec["scale"].append(float(res.scale))
        rec["binding"].append(list(res.binding) if moving else [])
        if not moving:
            stop_ticks += 1
            if stop_ticks > settle_ticks:
                break
        state = world.step()
    assert end_t is not None
    k_end = rec["t"].index(end_t)
    flows = [f for f in rec["flow"] if f is not None]
    slowed = [b for b in rec["binding"] if b]
    held = {name: sum(name in b for b in slowed) / len(slowed) for b in slowed for name in b}
    return dict(
        rec,
        held_back=held,
        completed=completed,
        duration=end_t,
        max_cross=max(rec["cross"]),
        end_cross=rec["cross"][k_end],
        mean_speed=rec["along"][k_end] / end_t if end_t > 0 else 0.0,
        max_flow=max(flows) if flows else None,
    )


def run_study(moves: dict[str, Move] | None = None) -> dict[str, Any]:
    """Both runs of each move (default :data:`MOVES`): {name: {"move", "coordinated",
    "per_joint"}}, each run as :func:`drive` gives it."""
    from craneassist.sim.config import CraneConfig, SimConfig
    from craneassist.sim.world import World

    moves = MOVES if moves is None else moves
    out: dict[str, Any] = {}
    for name, move in moves.items():
        d = np.asarray(move.direction, dtype=float)
        if not (np.all(np.isfinite(d)) and np.linalg.norm(d) > 1e-9):
            raise InvalidInput(f"--direction must be a finite non-zero vector, got {list(d)}")
        out[name] = {"move": {**move.__dict__, "direction": (d / np.linalg.norm(d)).tolist()}}
    with World(SimConfig(crane=CraneConfig(hydraulics="default"))) as world:
        for name, move in moves.items():
            world.crane.check_configuration(np.asarray(move.start_q, dtype=float), 0.0)
            out[name]["coordinated"] = drive(world, move)
    with World(SimConfig()) as world:
        world.resolver = PerJointClipping(
            world.crane, HydraulicModel.default(), world.resolver.config
        )
        for name, move in moves.items():
            out[name]["per_joint"] = drive(world, move)
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    """For each move, both paths seen from the side (distance from the slew axis, height)
    and their distance from the line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = (
        ("coordinated", "coordinated (hydraulic model)", "tab:blue"),
        ("per_joint", "per-joint clipping", "tab:red"),
    )
    fig, axes = plt.subplots(len(result), 2, figsize=(11, 4.2 * len(result)), squeeze=False)
    for (ax, bx), (name, res) in zip(axes, result.items()):
        move = res["move"]
        d = np.asarray(move["direction"])
        p0 = np.asarray(res["coordinated"]["tip"][0])
        # side view: distance from the slew axis, height
        for key, label, colour in runs:
            tip = np.asarray(res[key]["tip"])
            ax.plot(np.hypot(tip[:, 0], tip[:, 1]), tip[:, 2], color=colour, label=label)
            cm = np.maximum(100 * np.asarray(res[key]["cross"]), 1e-2)
            bx.plot(
                res[key]["along"],
                cm,
                color=colour,
                label=f"{label}: max {100 * res[key]['max_cross']:.1f} cm",
            )
        line = p0 + np.linspace(0.0, move["length"], 50)[:, None] * d
        ax.plot(np.hypot(line[:, 0], line[:, 1]), line[:, 2], "k--", lw=1, label="the line")
        ax.set_xlabel("distance from the slew axis [m]")
        ax.set_ylabel("height [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
        ax.set_title(f"{name}: tip path, {move['length']:g} m at {move['speed']:g} m/s demand")
        bx.axhline(2.0, color="k", lw=0.8, ls=":", label="2 cm")
        bx.set_yscale("log")
        bx.set_ylim(1e-2, None)
        bx.set_xlabel("progress along the line [m]")
        bx.set_ylabel("distance from the line [cm]")
        bx.legend(fontsize=8)
        bx.set_title(f"{name}: off the line")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist study straight-line``."""
    m = Move()
    parser.add_argument(
        "--out", type=Path, default=Path("runs/straight_line"), help="output folder"
    )
    parser.add_argument(
        "--move",
        action="append",
        choices=sorted(MOVES),
        default=None,
        help="a move of the study (repeatable; default: all)",
    )
    parser.add_argument(
        "--start-q",
        type=float,
        nargs=4,
        default=None,
        metavar=("A", "B", "C", "D"),
        help="a move of one's own: start configuration (a)-(d) [rad, rad, rad, m] "
        f"(with --direction; default {list(m.start_q)})",
    )
    parser.add_argument(
        "--direction",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="a move of one's own: its direction, world frame",
    )
    parser.add_argument("--length", type=positive_float, default=m.length, help="move length [m]")
    parser.add_argument(
        "--speed",
        type=positive_float,
        default=m.speed,
        help="commanded tip speed along the line, full demand [m/s]",
    )
    parser.add_argument(
        "--gain", type=nonnegative_float, default=m.gain, help="cross-track correction [1/s]"
    )
    parser.add_argument(
        "--settle", type=nonnegative_float, default=m.settle, help="watched after the stop [s]"
    )
    parser.add_argument(
        "--max-time", type=positive_float, default=m.max_time, help="give up after this [s]"
    )


def run(args: argparse.Namespace) -> int:
    """Run the moves, write the JSON and the plot, print the figures."""
    common = dict(
        length=args.length,
        speed=args.speed,
        gain=args.gain,
        settle=args.settle,
        max_time=args.max_time,
    )
    if args.start_q is not None or args.direction is not None:
        if args.move:
            raise InvalidInput("give --move or a move of one's own (--start-q, --direction)")
        start = Move().start_q if args.start_q is None else tuple(args.start_q)
        if args.direction is None:
            raise InvalidInput("a move of one's own needs --direction")
        if not all(math.isfinite(x) for x in (*start, *args.direction)):
            raise InvalidInput("--start-q and --direction must be finite numbers")
        moves = {"custom": Move(start_q=start, direction=tuple(args.direction), **common)}
    else:
        moves = {k: replace(MOVES[k], **common) for k in (args.move or MOVES)}
    result = run_study(moves)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "straight_line.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, out / "straight_line.png")
    for name, res in result.items():
        for key, label in (("coordinated", "coordinated"), ("per_joint", "per-joint clipping")):
            r = res[key]
            flow = "" if r["max_flow"] is None else f", flow <= {r['max_flow']:.0f} L/min"
            print(
                f"{name}, {label:<18} off the line: max {100 * r['max_cross']:.2f} cm "
                f"(at the end {100 * r['end_cross']:.2f} cm); "
                f"{'done' if r['completed'] else 'NOT done'} in {r['duration']:.2f} s, "
                f"{r['mean_speed']:.2f} m/s{flow}"
            )
        held = res["coordinated"]["held_back"]
        if held:
            what = ", ".join(
                f"{k} {100 * v:.0f} %" for k, v in sorted(held.items(), key=lambda x: -x[1])
            )
            print(f"{name}, coordinated: of the ticks slowed, held back by {what}")
    print(f"wrote {out / 'straight_line.json'} and {out / 'straight_line.png'}")
    return 0
