"""Measure the grasping env's steps per second on one core and in subprocess workers, and
where one step's time goes.

The env is ``make_env(EnvConfig(pile_library="eval"))`` (camera included), driven by
uniform random actions (``--policy random``, seeded) or the scripted expert
(``--policy scripted``). Resets (every 200 steps, or on success) count in the throughput,
as they do in training; their mean cost is printed too.

1. One core: one env in this process, ``--steps`` steps per repeat, median of ``--repeats``.
2. ``--workers`` subprocess envs (SB3 ``SubprocVecEnv``, ``forkserver``): env steps per
   second summed over the workers (the machine's other load shares those cores).
3. A profiling run: the calls of interest are timed by wrapping them on this env's
   instances (not in library code): PyBullet ``stepSimulation`` (through a copy of the
   module the world calls), the camera's ``render`` and the resolver's ``solve``; the rest
   is the env's and the world's own Python per step (state reads, contacts, observation,
   reward, info). Reset time is kept apart.
4. The ratio of an env step to a fixed reference workload timed in the same run: 3 physics
   steps at 60 Hz with 50 solver iterations (PyBullet's other solver defaults) of a plane and
   five 112 kg, 3.5 m x 0.2 m x 0.2 m boxes resting in a heap, sleeping off. The reference
   does not follow the env's physics settings, so the ratio compares any two of them. The two are timed in alternating blocks (``--blocks`` of
   ``--block-steps`` env steps, resets excluded) and the ratio is of their medians per step,
   so it says how dear the simulator is whatever else loads the machine.
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np

from craneassist.argtypes import (
    HelpFormatter,
    description,
    nonnegative_int,
    positive_float,
    positive_int,
)

TARGET_STEPS_PER_S = 500.0
#: the reference workload: physics steps per env step, their rate [Hz], solver iterations
REFERENCE_STEPS, REFERENCE_HZ, REFERENCE_ITERATIONS = 3, 60.0, 50


def _make_env(freeze_logs: bool = False, physics: dict | None = None):
    """Factory of the benchmarked env (module level, so subprocess workers can pickle it);
    ``physics``: :class:`~craneassist.sim.config.MachineConfig` fields to change."""
    from dataclasses import replace

    from craneassist.sim.config import EnvConfig, ShortcutConfig
    from craneassist.sim.env import make_env

    cfg = EnvConfig(pile_library="eval")
    sim = cfg.sim
    if freeze_logs:
        sim = replace(sim, shortcuts=ShortcutConfig(freeze_logs=True))
    if physics:
        sim = replace(sim, machine=replace(sim.machine, **physics))
    return make_env(replace(cfg, sim=sim))


def _physics(args: argparse.Namespace) -> dict:
    """The MachineConfig fields the physics options change (those given)."""
    given = {
        "physics_hz": args.physics_hz,
        "solver_iterations": args.solver_iterations,
        "solver_residual": args.solver_residual,
        "cone_friction": False if args.pyramid_friction else None,
    }
    return {k: v for k, v in given.items() if v is not None}


class _Driver:
    """Produces actions: uniform random, or the scripted expert reading the env's info."""

    def __init__(self, env, policy: str, seed: int) -> None:
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.policy = None
        if policy == "scripted":
            from craneassist.policies import registry

            self.policy = registry.load("scripted")

    def reset(self) -> None:
        if self.policy is not None:
            self.policy.reset()

    def action(self, obs, info) -> np.ndarray:
        if self.policy is None:
            return self.rng.uniform(-1.0, 1.0, 5).astype(np.float32)
        return self.env.action_from_command(self.policy.act(obs, info))


def _run(env, driver: _Driver, steps: int, seed: int) -> tuple[float, int, float]:
    """``steps`` env steps with resets as needed: (seconds, resets, seconds in reset)."""
    t_reset = 0.0
    resets = 0
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    t_reset += time.perf_counter() - t0
    driver.reset()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(driver.action(obs, info))
        if term or trunc:
            t = time.perf_counter()
            obs, info = env.reset()
            t_reset += time.perf_counter() - t
            resets += 1
            driver.reset()
    return time.perf_counter() - t0, resets, t_reset


def _timed(fn, acc: list[float]):
    pc = time.perf_counter

    def wrapper(*a, **kw):
        t = pc()
        try:
            return fn(*a, **kw)
        finally:
            acc[0] += pc() - t

    return wrapper


def _profile(env, driver: _Driver, steps: int, seed: int) -> dict[str, float]:
    """Seconds per step in physics, camera, resolver and the rest (resets excluded)."""
    from craneassist.sim.bullet import import_pybullet

    pybullet = import_pybullet()

    world = env.world
    acc = {k: [0.0] for k in ("physics", "camera", "resolver", "policy")}
    proxy = types.ModuleType("pybullet_timed")
    proxy.__dict__.update(pybullet.__dict__)
    proxy.stepSimulation = _timed(pybullet.stepSimulation, acc["physics"])
    saved = (world.bullet, env.camera.render, world.resolver.solve)
    world.bullet = proxy
    env.camera.render = _timed(env.camera.render, acc["camera"])
    world.resolver.solve = _timed(world.resolver.solve, acc["resolver"])
    driver.action = _timed(driver.action, acc["policy"])  # the action draw is not the env's
    try:
        total, _, t_reset = _run(env, driver, steps, seed)
    finally:
        world.bullet = saved[0]
        del env.camera.render
        del world.resolver.solve
        del driver.action
    stepping = total - t_reset - acc.pop("policy")[0]
    shares = {k: v[0] / steps for k, v in acc.items()}
    shares["rest"] = stepping / steps - sum(shares.values())
    shares["total"] = stepping / steps
    return shares


def reference_workload(physics_hz: float, iterations: int):
    """A DIRECT client holding the reference heap (see the module docstring), settled; returns
    ``(client, run)`` where ``run(n)`` steps it ``n`` times from the same settled state."""
    from craneassist.sim.bullet import import_pybullet

    p = import_pybullet()
    c = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=c)
    p.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / physics_hz,
        numSolverIterations=iterations,
        deterministicOverlappingPairs=1,
        physicsClientId=c,
    )
    p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
    box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1.75, 0.1, 0.1], physicsClientId=c)
    heap = (
        (0.0, 0.0, 0.0),
        (0.3, 0.1, 0.5),
        (-0.2, 0.2, -0.4),
        (0.1, -0.3, 0.2),
        (-0.1, 0.0, -0.6),
    )
    for k, (x, y, yaw) in enumerate(heap):
        q = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        b = p.createMultiBody(112.0, box, -1, [x, y, 0.11 + 0.2 * k], q, physicsClientId=c)
        p.changeDynamics(
            b, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c
        )
    for _ in range(int(2 * physics_hz)):  # 2 s: the heap comes to rest
        p.stepSimulation(physicsClientId=c)
    settled = p.saveState(physicsClientId=c)

    def run(n: int) -> None:
        p.restoreState(settled, physicsClientId=c)
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)

    return c, run


def _env_block(env, driver: _Driver, steps: int, state: dict) -> float:
    """Seconds in ``env.step`` over ``steps`` steps (resets as needed, not timed)."""
    obs, info = state.get("obs"), state.get("info")
    if obs is None:
        obs, info = env.reset(seed=state["seed"])
        driver.reset()
    spent = 0.0
    for _ in range(steps):
        action = driver.action(obs, info)
        t = time.perf_counter()
        obs, _, term, trunc, info = env.step(action)
        spent += time.perf_counter() - t
        if term or trunc:
            obs, info = env.reset()
            driver.reset()
    state["obs"], state["info"] = obs, info
    return spent


def reference_ratio(env, driver: _Driver, blocks: int, block_steps: int, seed: int) -> dict:
    """Median seconds per env step and per reference control period, alternating in blocks."""
    from craneassist.sim.bullet import import_pybullet

    client, ref = reference_workload(REFERENCE_HZ, REFERENCE_ITERATIONS)
    n_ref = block_steps * REFERENCE_STEPS
    state = {"seed": seed}
    env_t, ref_t = [], []
    try:
        _env_block(env, driver, 20, state)  # warm-up
        ref(n_ref)
        for _ in range(blocks):
            env_t.append(_env_block(env, driver, block_steps, state) / block_steps)
            t = time.perf_counter()
            ref(n_ref)
            ref_t.append((time.perf_counter() - t) / block_steps)
    finally:
        import_pybullet().disconnect(physicsClientId=client)
    e, r = float(np.median(env_t)), float(np.median(ref_t))
    return {"env": e, "reference": r, "ratio": e / r}


def _vec_rate(
    workers: int, steps: int, seed: int, freeze_logs: bool = False, physics: dict | None = None
) -> float:
    """Env steps per second of ``workers`` SubprocVecEnv workers (random actions)."""
    from functools import partial

    from stable_baselines3.common.vec_env import SubprocVecEnv

    factory = partial(_make_env, freeze_logs, physics)
    vec = SubprocVecEnv([factory] * workers, start_method="forkserver")
    try:
        vec.seed(seed)
        vec.reset()
        rng = np.random.default_rng(seed)
        for _ in range(20):  # warm up the pipes
            vec.step(rng.uniform(-1, 1, (workers, 5)).astype(np.float32))
        n = max(1, steps // workers)
        t0 = time.perf_counter()
        for _ in range(n):
            vec.step(rng.uniform(-1, 1, (workers, 5)).astype(np.float32))
        return n * workers / (time.perf_counter() - t0)
    finally:
        vec.close()


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist bench env``."""
    parser.add_argument("--steps", type=positive_int, default=2000, help="env steps per repeat")
    parser.add_argument(
        "--repeats", type=positive_int, default=3, help="timed repeats (the median is shown)"
    )
    parser.add_argument(
        "--policy",
        choices=("random", "scripted"),
        default="random",
        help="what drives the env: seeded uniform random actions or the scripted expert",
    )
    parser.add_argument(
        "--workers", type=nonnegative_int, default=2, help="subprocess envs timed (0: skip)"
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the actions and the resets"
    )
    parser.add_argument(
        "--blocks",
        type=positive_int,
        default=10,
        help="alternating blocks of env steps and reference workload for the ratio",
    )
    parser.add_argument(
        "--block-steps", type=positive_int, default=100, help="env steps per block of the ratio"
    )
    parser.add_argument(
        "--freeze-logs",
        action="store_true",
        help="the physics shortcut ShortcutConfig(freeze_logs=True): a pile sleeps until the "
        "grapple comes near",
    )
    physics = parser.add_argument_group(
        "physics", "MachineConfig settings to time instead of the defaults (docs/results.md)"
    )
    physics.add_argument(
        "--physics-hz",
        type=positive_float,
        help="physics rate [Hz], a multiple of the 20 Hz control rate (default: 60)",
    )
    physics.add_argument(
        "--solver-iterations", type=positive_int, help="contact solver iterations (default: 50)"
    )
    physics.add_argument(
        "--solver-residual",
        type=positive_float,
        help="velocity error [m/s] below which the solver stops early (default: 1e-7)",
    )
    physics.add_argument(
        "--pyramid-friction",
        action="store_true",
        help="the pyramid friction model instead of the friction cone",
    )


def run(args: argparse.Namespace) -> int:
    """Time the env, print the figures; exit 1 if one core is below the target rate."""
    physics = _physics(args)
    env = _make_env(args.freeze_logs, physics)
    driver = _Driver(env, args.policy, args.seed)
    _run(env, driver, 50, args.seed)  # warm-up: library load, caches
    rates, reset_costs = [], []
    for r in range(args.repeats):
        total, resets, t_reset = _run(env, driver, args.steps, args.seed + 1 + r)
        rates.append(args.steps / total)
        reset_costs.append(t_reset / (resets + 1))
    prof = _profile(env, driver, args.steps, args.seed + 100)
    ref = reference_ratio(env, driver, args.blocks, args.block_steps, args.seed + 200)
    env.close()
    rate = float(np.median(rates))
    frozen = ", logs frozen until approached" if args.freeze_logs else ""
    if physics:
        frozen += ", physics " + ", ".join(f"{k}={v}" for k, v in physics.items())
    print(
        f"env: craneassist/MultiLogGrasp-v0, pile library 'eval', {args.policy} actions, "
        f"camera on{frozen}; medians of {args.repeats} x {args.steps} steps on a shared machine"
    )
    print(
        f"one core:  {rate:7.0f} env steps/s  ({1e3 / rate:.3f} ms per step, resets included; "
        f"a reset costs {1e3 * float(np.median(reset_costs)):.1f} ms)"
    )
    print(
        f"target >= {TARGET_STEPS_PER_S:.0f} env steps/s on one core: "
        f"{'met' if rate >= TARGET_STEPS_PER_S else 'NOT met'}"
    )
    if args.workers:
        vrate = _vec_rate(args.workers, args.steps, args.seed, args.freeze_logs, physics)
        print(
            f"{args.workers} subprocess envs (SubprocVecEnv, forkserver): {vrate:7.0f} env steps/s "
            f"in all ({vrate / rate:.2f}x one core)"
        )
    tot = prof["total"]
    print(f"time per step (profiling run, resets excluded): {1e3 * tot:.3f} ms")
    for k in ("physics", "camera", "resolver", "rest"):
        print(f"  {k:9s} {1e6 * prof[k]:8.1f} us  {100 * prof[k] / tot:5.1f} %")
    print(
        f"env step / reference workload: {ref['ratio']:.2f}  (medians of {args.blocks} "
        f"alternating blocks: env step {1e3 * ref['env']:.3f} ms, reference "
        f"{1e3 * ref['reference']:.3f} ms = {REFERENCE_STEPS} physics steps of a plane + "
        "5 boxes in a heap)"
    )
    return 0 if rate >= TARGET_STEPS_PER_S else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="craneassist bench env",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
