"""Measure the World's control steps per second with a 5-log load against the same number of
bare ``stepSimulation`` calls on the same scene, in the same run.

Two scenes, each timed in the same run:

* ``pile``: a 5-log pile of the shipped evaluation library (``load_library("eval")``:
  Perlin heightfield patch at the library's terrain grid, apron, settled logs) spawned by
  ``World.reset(pile=..., pile_pose=...)`` just under the grapple (difficulty 0); the heightfield and the log contacts make the physics dearer.
* ``plane``: crane and 5 logs laid on the ground plane near the grapple (cheap physics,
  so the world's own Python shows the most).

The crane follows a slow circle of tip velocities (0.2 m/s) with the rotator turning; the
bare run steps the same scene from the same settled start with the crane holding still.
Because the bare run and the world's run do not follow the same trajectory, the world's
own time is also measured directly: the same commanded run again, with the world's
``stepSimulation`` calls timed (through a copy of the pybullet module), and their time taken
out. Each figure is the median of ``--repeats`` runs on a shared machine.
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np

from craneassist.argtypes import HelpFormatter, description, positive_int
from craneassist.errors import InvalidInput

#: Targets: overhead over bare physics and cost of one control step.
TARGET_OVERHEAD = 0.25
TARGET_STEP_S = 2e-3


def _plane_scene(world) -> None:
    s = world.reset()
    x, y = s.grapple_pos[:2]
    ident = [0.0, 0.0, 0.0, 1.0]
    world.add_logs([[x + 0.5 * k, y + 0.25 * (k - 2), 0.1, *ident] for k in range(5)])


def _settle(world) -> None:
    from craneassist.kinematics.types import TipCommand

    for _ in range(20):
        world.apply(TipCommand.zero())
        world.step()


def _timed_pybullet(p, acc: list[float]):
    """A copy of the pybullet module whose stepSimulation adds its seconds to ``acc[0]``."""
    proxy = types.ModuleType("pybullet_timed")
    proxy.__dict__.update(p.__dict__)
    step, pc = p.stepSimulation, time.perf_counter

    def stepSimulation(*a, **kw):
        t = pc()
        try:
            return step(*a, **kw)
        finally:
            acc[0] += pc() - t

    proxy.stepSimulation = stepSimulation
    return proxy


def _time_scene(world, setup, cmds, repeats: int) -> tuple[float, float, float]:
    """Median seconds of len(cmds) control steps, of as many bare physics steps, and of the
    world's own time in those control steps (total minus its timed stepSimulation calls)."""
    p, c = world.bullet, world.client
    world_t, bare_t, own_t = [], [], []
    timed = [0.0]
    proxy = _timed_pybullet(p, timed)
    for _ in range(repeats):
        setup()
        _settle(world)
        t0 = time.perf_counter()
        for cmd in cmds:
            world.apply(cmd)
            world.step()
        world_t.append(time.perf_counter() - t0)
        # the same run again with the physics calls timed: the world's own share
        setup()
        _settle(world)
        timed[0] = 0.0
        world.bullet = proxy
        try:
            t0 = time.perf_counter()
            for cmd in cmds:
                world.apply(cmd)
                world.step()
            own_t.append(time.perf_counter() - t0 - timed[0])
        finally:
            world.bullet = p
        setup()
        _settle(world)
        n = len(cmds) * world.substeps
        t0 = time.perf_counter()
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        bare_t.append(time.perf_counter() - t0)
    return float(np.median(world_t)), float(np.median(bare_t)), float(np.median(own_t))


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist bench sim``."""
    parser.add_argument("--steps", type=positive_int, default=1000, help="control steps per repeat")
    parser.add_argument(
        "--repeats", type=positive_int, default=5, help="timed repeats (the median is shown)"
    )
    parser.add_argument(
        "--library",
        default="eval",
        help="pile library of the pile scene (train, eval or a path); its first 5-log pile is used",
    )


def run(args: argparse.Namespace) -> int:
    """Time both scenes, print the figures; exit 1 if a target is missed."""
    from craneassist.kinematics.types import TipCommand
    from craneassist.sim.library import load_library
    from craneassist.sim.placement import pile_pose
    from craneassist.sim.world import World

    lib = load_library(args.library)
    five = [k for k, pl in enumerate(lib) if pl.n_logs == 5]
    if not five:
        raise InvalidInput(f"library {args.library!r} has no 5-log pile")
    pile = lib[five[0]]
    world = World()
    pose = pile_pose(
        0.0, np.random.default_rng(0), world.start_tip_xy, world.config, target_xy=pile.target[:2]
    )
    cmds = [
        TipCommand(v_tip=(0.2 * np.sin(0.05 * k), 0.2 * np.cos(0.05 * k), 0.0), rotate=0.1)
        for k in range(args.steps)
    ]
    scenes = [
        (
            f"pile: library {args.library!r} pile {five[0]} (5 logs, seed {pile.seed}), "
            f"{pile.terrain.grid} x {pile.terrain.grid} heightfield over "
            f"{world.config.terrain.size:g} m, under the grapple",
            lambda: world.reset(pile=pile, pile_pose=pose),
        ),
        ("plane: crane + 5 logs on the ground plane", lambda: _plane_scene(world)),
    ]
    ok = True
    print(
        f"{world.substeps} physics steps per control step ({world.config.machine.physics_hz:g} Hz "
        f"physics, {world.config.machine.control_hz:g} Hz control); medians of {args.repeats} "
        f"x {args.steps} control steps on a shared machine"
    )
    for name, setup in scenes:
        w, b, own = _time_scene(world, setup, cmds, args.repeats)
        over = w / b - 1
        step = w / args.steps
        ok &= over < TARGET_OVERHEAD and step < TARGET_STEP_S
        print(f"\n{name}")
        print(f"  world: {args.steps / w:8.0f} control steps/s  ({1e3 * step:.3f} ms per step)")
        print(
            f"  bare : {args.steps / b:8.0f} control steps/s  ({1e3 * b / args.steps:.3f} ms per "
            f"{world.substeps} stepSimulation)"
        )
        print(
            f"  overhead of the world over bare physics: {100 * over:.1f} %, "
            f"{1e6 * (w - b) / args.steps:.0f} us per control step "
            f"(targets: < {100 * TARGET_OVERHEAD:.0f} %, step < {1e3 * TARGET_STEP_S:g} ms)"
        )
        print(
            f"  the world's own time (resolver + bookkeeping; its stepSimulation calls timed "
            f"out, same trajectory): {1e6 * own / args.steps:.0f} us per control step, "
            f"{100 * own / (w - own):.1f} % of its physics"
        )
    world.close()
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="craneassist bench sim",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
