"""Drive an adversarial operator at the whole-crane fence in a closed loop in PyBullet and
report the closest approach of the tip, the grapple and each boom link to each zone.

The operator's commands: random directions and speeds up to the limit, straight at the
zones (the part of the crane nearest each one), out past the reach and down at the
terrain, each held for a random number of ticks. The crane is the simulator's world on a
pile from the evaluation library (its terrain under the fence), placed anew every episode,
and the fence is the sim node's: every command is filtered at the crane's newest state and
the resolver keeps the fence's rows (``--mixer``: the mixer's fence instead, acting on
states one tick old, with no fence on the crane).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from craneassist.argtypes import existing_file, nonnegative_int, positive_int

#: The zone file the benchmark uses by default (the same as examples/zones.toml).
ZONES = Path(__file__).resolve().parents[1] / "bridge" / "data" / "zones.toml"
#: Per-component speed limit of a command [m/s]: the environment's full-scale action.
SPEED = 4.0
#: Kinds of adversarial command and how often each is drawn.
KINDS = {"random": 0.3, "zone": 0.4, "reach": 0.15, "ground": 0.15}


@dataclass
class Report:
    """What a run found: commands and states, the closest approaches, the violations."""

    commands: int = 0
    episodes: int = 0
    limited: int = 0
    seconds: float = 0.0
    kinds: dict[str, int] = field(default_factory=dict)
    approach: object = None


def _pile_pose(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A pile centre beside the vehicle, as the environment draws them at difficulty 1."""
    r = rng.uniform(3.5, 7.5)
    side = rng.choice([-1.0, 1.0])
    a = side * math.pi / 2 + rng.uniform(-math.pi / 3, math.pi / 3)
    return (
        r * math.cos(a),
        r * math.sin(a),
        rng.uniform(-0.5, 1.0),
        rng.uniform(-math.pi, math.pi),
    )


def _safe_start(fence, rng: np.random.Generator, tries: int = 2000):
    """A random configuration every row of ``fence`` admits at rest, with room to spare."""
    crane = fence.crane
    for _ in range(tries):
        q = rng.uniform(crane.lower, crane.upper)
        rows = fence.rows(q)
        if rows.names and np.min(rows.h - rows.reserve) > 0.05:
            return q
    return crane.neutral()


def adversary(kind: str, st, fence, rng: np.random.Generator) -> np.ndarray:
    """One adversarial tip velocity [m/s] of ``kind`` at world state ``st``."""
    tip = np.asarray(st.tip, dtype=float)
    if kind == "random":
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * rng.uniform(0.2, 1.0) * SPEED * math.sqrt(3)
    elif kind == "reach":
        er = tip[:2] / max(1e-9, math.hypot(tip[0], tip[1]))
        v = np.array([er[0], er[1], rng.uniform(-0.5, 0.5)]) * SPEED
    elif kind == "ground":
        v = np.array([*rng.uniform(-0.5, 0.5, 2), -1.0]) * SPEED
    else:  # straight at the zone nearest to a random part of the crane
        rows = fence.rows(st.q, st.qdot)
        keep = [i for i, n in enumerate(rows.names) if n.split(":")[1] not in ("reach", "ground")]
        if not keep:
            return adversary("random", st, fence, rng)
        near = sorted(keep, key=lambda i: rows.h[i])[: max(1, len(keep) // 10)]
        i = int(rng.choice(near))
        zone = next(k for k in fence.zones.keepouts if k.name == rows.names[i].split(":")[1])
        _, g = zone.signed_distance(tip)
        v = -g * SPEED * math.sqrt(3) + rng.normal(0.0, 0.5, 3)
    return np.clip(v, -SPEED, SPEED)


def run_adversary(
    commands: int,
    zones: str | Path = ZONES,
    seed: int = 0,
    episode: int = 500,
    mixer: bool = False,
    progress=None,
    fenced: bool = True,
) -> Report:
    """``commands`` adversarial commands in closed loop (see the module docstring); a new
    pile, pile pose and start every ``episode`` commands (``fenced`` False: the commands go
    to the crane unfiltered, for comparison). ``progress(done)`` is called now and then.
    Returns the :class:`Report`."""
    from craneassist.bridge.clearance import ClosestApproach, crane_clearances
    from craneassist.bridge.crane_fence import CraneFence, with_limit
    from craneassist.bridge.heightmap import HeightMap
    from craneassist.kinematics.types import TipCommand
    from craneassist.sim.library import load_library
    from craneassist.sim.world import World

    rng = np.random.default_rng(seed)
    base = CraneFence.from_file(zones)
    base.warm_up()
    library = load_library("eval")
    world = World()
    plain = world.resolver
    limit = base.limit()
    report = Report(kinds={k: 0 for k in KINDS}, approach=ClosestApproach())
    kinds, weights = list(KINDS), np.array(list(KINDS.values()))
    t0 = time.perf_counter()
    try:
        done = 0
        while done < commands:
            pile = library[int(rng.integers(len(library)))]
            pose = _pile_pose(rng)
            ground = HeightMap(pile.terrain.heights, pile.terrain.size, pose[:3], pose[3])
            fence = base.with_terrain(ground)
            check = fence if not mixer else fence.for_mixer()
            world.resolver = plain if mixer or not fenced else with_limit(plain, limit)
            limit.fence = fence
            st = world.reset(pile=pile, pile_pose=pose, q0=_safe_start(fence, rng))
            report.episodes += 1
            old = st
            left, kind, v = 0, "random", np.zeros(3)
            for _ in range(min(episode, commands - done)):
                if left <= 0:
                    kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
                    left = int(rng.integers(3, 40))
                    report.kinds[kind] += 1
                if left % 5 == 0 or kind != "random":
                    v = adversary(kind, st, fence, rng)
                left -= 1
                cmd = TipCommand(v_tip=v)
                seen = old if mixer else st  # the mixer acts on the state before
                at = check.at_state(
                    seen.q, seen.qdot, seen.load, seen.grapple_pos, seen.grapple_vel
                )
                if not mixer:
                    limit.use(at)
                res = at.filter(cmd)
                report.limited += res.limited
                world.apply(res.cmd if fenced else cmd)
                old, st = st, world.step()
                segs = fence.bodies.segments(st.q)
                report.approach.add(
                    crane_clearances(fence.zones, ground, st.tip, st.grapple_pos, segs)
                )
                done += 1
                report.commands = done
            if progress is not None:
                progress(done)
    finally:
        world.close()
    report.seconds = time.perf_counter() - t0
    return report


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--commands", type=positive_int, default=10_000, help="commands to send")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the operator")
    parser.add_argument(
        "--episode", type=positive_int, default=500, help="commands per pile and start"
    )
    parser.add_argument(
        "--zones",
        type=existing_file,
        default=ZONES,
        help="zone file (default: examples/zones.toml)",
    )
    parser.add_argument(
        "--mixer",
        action="store_true",
        help="the mixer's fence alone, on states one tick old (no fence on the crane)",
    )
    parser.add_argument(
        "--unfenced",
        action="store_true",
        help="for comparison: the same operator with no fence at all",
    )


def run(args: argparse.Namespace) -> int:
    which = "the crane fence"
    if args.mixer:
        which = "the mixer fence on one-tick-old states"
    if args.unfenced:
        which = "no fence"
    print(
        f"craneassist bench fence: {args.commands} adversarial commands, closed loop in "
        f"PyBullet, {which}"
    )
    rep = run_adversary(
        args.commands,
        args.zones,
        args.seed,
        args.episode,
        args.mixer,
        progress=lambda n: print(f"  {n} commands", flush=True),
        fenced=not args.unfenced,
    )
    ca = rep.approach
    print(
        f"{rep.commands} commands in {rep.episodes} episodes, {rep.seconds:.1f} s; the fence "
        f"{'would have ' if args.unfenced else ''}limited {rep.limited}; command kinds (holds): "
        + ", ".join(f"{k} {n}" for k, n in rep.kinds.items())
    )
    print("closest approach of each body to each zone [m] (negative: inside):")
    print("\n".join("  " + ln for ln in ca.table()))
    print(
        f"states with a body inside a keep-out, outside the reach or below the clearance: "
        f"{ca.violating} of {ca.states}"
        + (f" (worst {ca.worst[0]:.3f} m: {ca.worst[1]} at {ca.worst[2]})" if ca.violating else "")
    )
    return 0 if ca.violating == 0 or args.unfenced else 1
