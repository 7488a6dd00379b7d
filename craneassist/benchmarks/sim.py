"""``craneassist bench sim``: control steps per second of the World with a 5-log load,
against the same number of bare ``stepSimulation`` calls on the same scene, same run."""

from __future__ import annotations

import argparse
import time

import numpy as np


def _scene(world):
    from craneassist.kinematics.types import TipCommand

    s = world.reset()
    x, y = s.grapple_pos[:2]
    ident = [0.0, 0.0, 0.0, 1.0]
    poses = [[x + 0.5 * k, y + 0.25 * (k - 2), 0.1, *ident] for k in range(5)]
    world.add_logs(poses)
    for _ in range(20):
        world.apply(TipCommand.zero())
        world.step()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="craneassist bench sim", description=__doc__)
    ap.add_argument("--steps", type=int, default=1000, help="control steps per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from craneassist.kinematics.types import TipCommand
    from craneassist.sim.world import World

    world = World()
    p, c = world._p, world.client
    cmds = [TipCommand(v_tip=(0.2 * np.sin(0.05 * k), 0.2 * np.cos(0.05 * k), 0.0), rotate=0.1)
            for k in range(args.steps)]
    world_t, bare_t = [], []
    for _ in range(args.repeats):
        _scene(world)
        t0 = time.perf_counter()
        for cmd in cmds:
            world.apply(cmd)
            world.step()
        world_t.append(time.perf_counter() - t0)
        _scene(world)
        n = args.steps * world.substeps
        t0 = time.perf_counter()
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        bare_t.append(time.perf_counter() - t0)
    world.close()
    w, b = float(np.median(world_t)), float(np.median(bare_t))
    print(f"scene: crane + 5 logs on the plane; {world.substeps} physics steps per control step")
    print(f"world: {args.steps / w:8.0f} control steps/s  ({1e3 * w / args.steps:.3f} ms per step)")
    print(f"bare : {args.steps / b:8.0f} control steps/s  ({1e3 * b / args.steps:.3f} ms per 3 stepSimulation)")
    print(f"overhead of the world over bare physics: {100 * (w / b - 1):.1f} %  (median of {args.repeats})")
    return 0
