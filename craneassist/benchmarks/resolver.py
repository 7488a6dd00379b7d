"""Time the Cartesian resolver per backend against pink on the same random commands.

Each backend solves the same N random (q, v_tip) pairs (q uniform within the limits, v_tip
of uniform direction and speed up to ``--speed``), timing the whole ``solve`` call (input
checks, Jacobian, limits, QP, result; the closed form computes the Jacobian itself, the QP
backends ask Pinocchio through the same tip task). pink (``pin-pink``) solves the same task
on the same URDF: a position-only ``FrameTask`` on the crane tip whose target is p + v dt,
with its default configuration and velocity limits, through the fastest installed solver
that solves every pair. Tracking error is |J q̇ - v| / |v|, averaged over all pairs
(saturated ones included) and over the pairs where the resolver reports ``tracked``.
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from craneassist.argtypes import (
    HelpFormatter,
    description,
    nonnegative_int,
    positive_float,
    positive_int,
)

_PINK_TRIAL = 300  # pairs timed to rank pink's solvers


def _pairs(crane: Any, n: int, seed: int, speed: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    qs = rng.uniform(crane.lower, crane.upper, size=(n, 4))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    vs = d * rng.uniform(0.05, speed, size=(n, 1))
    return qs, vs


def _time_calls(
    fn: Callable[[np.ndarray, np.ndarray], Any], qs: np.ndarray, vs: np.ndarray
) -> tuple[np.ndarray, list[Any]]:
    """Microseconds per call of ``fn(q, v)`` over the pairs, and the answers."""
    out = []
    t = np.empty(len(qs))
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k in range(len(qs)):
            q, v = qs[k], vs[k]
            t0 = clock()
            r = fn(q, v)
            t[k] = clock() - t0
            out.append(r)
    finally:
        gc.enable()
    return t / 1000.0, out


def _errors(crane: Any, qs: np.ndarray, vs: np.ndarray, qdots: Sequence[np.ndarray]) -> np.ndarray:
    e = np.empty(len(qs))
    for k, (q, v, qd) in enumerate(zip(qs, vs, qdots)):
        e[k] = np.linalg.norm(crane.tip_jacobian(q) @ qd - v) / np.linalg.norm(v)
    return e


def _pink_solver(crane: Any, dt: float) -> Callable[[str], Callable[[np.ndarray, np.ndarray], Any]]:
    """A function solver name -> ((q, v) -> q̇ by pink)."""
    import pink
    import pinocchio as pin
    from pink.tasks import FrameTask

    model = crane.model
    data = model.createData()
    task = FrameTask(crane.roles.tip_frame, position_cost=1.0, orientation_cost=0.0)
    conf = pink.Configuration(model, data, crane.neutral())

    def make(solver: str) -> Callable[[np.ndarray, np.ndarray], Any]:
        def solve(q: np.ndarray, v: np.ndarray) -> Any:
            conf.update(q)
            T = conf.get_transform_frame_to_world(crane.roles.tip_frame)
            task.set_target(pin.SE3(T.rotation, T.translation + v * dt))
            return pink.solve_ik(conf, [task], dt, solver=solver, safety_break=False)

        return solve

    return make


def _stats(t: np.ndarray, e: np.ndarray, tracked: np.ndarray) -> dict[str, float]:
    return dict(
        p50=float(np.median(t)),
        p99=float(np.percentile(t, 99)),
        err_all=float(e.mean()),
        err_tracked=float(e[tracked].mean()),
    )


def measure(
    n: int = 10_000,
    seed: int = 0,
    speed: float = 1.0,
    solvers: Sequence[str] | None = None,
    pink: bool = True,
    hydraulics: bool = True,
) -> dict[str, dict[str, Any]]:
    """Time every backend (and pink, and the default backend with the bundled crane's
    hydraulic limits) on the same pairs; {name: {"p50", "p99" [us], "err_all", "err_tracked", "saturated" [-],
    "qdot"}}."""
    import craneassist as ca
    from craneassist.kinematics.resolver import DEFAULT_SOLVER, known_solvers

    crane = ca.CraneModel.default()
    qs, vs = _pairs(crane, n, seed, speed)
    names = list(solvers or known_solvers())
    runs: list[tuple[str, Any]] = [
        (name, ca.CartesianResolver(crane, solver=name))
        for name in [DEFAULT_SOLVER] + [s for s in names if s != DEFAULT_SOLVER]
    ]
    if hydraulics:
        from craneassist.kinematics.hydraulics import HydraulicModel

        r = ca.CartesianResolver(crane, hydraulics=HydraulicModel.default())
        runs.insert(1, (f"{DEFAULT_SOLVER}+hydraulics", r))
    results: dict[str, dict[str, Any]] = {}
    tracked = None
    for name, r in runs:
        _time_calls(r.solve, qs[:200], vs[:200])  # warm up (OSQP workspace, caches)
        t, res = _time_calls(r.solve, qs, vs)
        qd = [x.qdot for x in res]
        e = _errors(crane, qs, vs, qd)
        if tracked is None:
            tracked = np.array([x.status == "tracked" and not x.damped for x in res])
        results[name] = dict(
            _stats(t, e, tracked),
            saturated=float(1 - np.mean([x.status == "tracked" for x in res])),
            qdot=np.array(qd),
        )
    if pink:
        import qpsolvers

        assert tracked is not None
        make = _pink_solver(crane, ca.ResolverConfig().dt)
        trial: dict[str, float] = {}
        for s in qpsolvers.available_solvers:
            try:
                t, _ = _time_calls(make(s), qs[:_PINK_TRIAL], vs[:_PINK_TRIAL])
            except Exception:  # a solver pink cannot drive: skip it
                continue
            trial[s] = float(np.median(t))
        failed = []
        for s in sorted(trial, key=trial.__getitem__):
            try:
                t, qd = _time_calls(make(s), qs, vs)
            except Exception:  # no solution on some pair: the next fastest solver
                failed.append(s)
                continue
            e = _errors(crane, qs, vs, qd)
            results[f"pink[{s}]"] = dict(
                _stats(t, e, tracked),
                saturated=float("nan"),
                qdot=np.array(qd),
                trial=trial,
                failed=failed,
            )
            break
    return results


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist bench resolver``."""
    parser.add_argument("--n", type=positive_int, default=10_000, help="random (q, v_tip) pairs")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the random pairs")
    parser.add_argument(
        "--speed", type=positive_float, default=1.0, help="largest commanded tip speed [m/s]"
    )
    parser.add_argument(
        "--solver",
        action="append",
        default=None,
        help="backend to time (repeatable; default: every installed one)",
    )
    parser.add_argument("--no-pink", action="store_true", help="skip the pink comparison")
    parser.add_argument(
        "--no-hydraulics",
        action="store_true",
        help="skip the default backend with the bundled crane's hydraulic limits",
    )


def run(args: argparse.Namespace) -> int:
    """Time the backends and print the table."""
    from craneassist.kinematics.resolver import DEFAULT_SOLVER, known_solvers

    if args.solver:
        from craneassist.kinematics.qp_backends import make_backend

        for name in args.solver:
            make_backend(name)  # UnknownName, listing the known ones
    res = measure(
        args.n,
        args.seed,
        args.speed,
        args.solver or list(known_solvers()),
        pink=not args.no_pink,
        hydraulics=not args.no_hydraulics,
    )
    ref = res[DEFAULT_SOLVER]["qdot"]
    print(
        f"resolver latency, whole solve() call, {args.n} random (q, v_tip), |v| <= {args.speed} m/s"
    )
    print(
        f"{'backend':<22} {'p50 [us]':>9} {'p99 [us]':>9} {'track err (all)':>16} "
        f"{'track err (feasible)':>21} {'max |dq - default|':>19}"
    )
    for name, r in res.items():
        dev = float(np.abs(r["qdot"] - ref).max())
        tag = " (default)" if name == DEFAULT_SOLVER else ""
        print(
            f"{name + tag:<22} {r['p50']:9.1f} {r['p99']:9.1f} {r['err_all']:16.3e} "
            f"{r['err_tracked']:21.3e} {dev:19.2e}"
        )
    d = res[DEFAULT_SOLVER]
    print(f"commands not fully feasible (scaled down along v): {100 * d['saturated']:.1f} %")
    hyd = res.get(f"{DEFAULT_SOLVER}+hydraulics")
    if hyd is not None:
        print(
            f"with the hydraulic limits (cylinder speeds, pump flow): {100 * hyd['saturated']:.1f} %"
            f" scaled down; p50 {hyd['p50'] / d['p50']:.1f}x the default's"
        )
    pk = [k for k in res if k.startswith("pink")]
    if pk:
        p = res[pk[0]]
        trial = ", ".join(
            f"{k} {v:.0f} us" for k, v in sorted(p["trial"].items(), key=lambda x: x[1])
        )
        print(f"pink solvers tried (p50 on {_PINK_TRIAL} pairs): {trial}")
        if p["failed"]:
            print(f"  (no solution on some pair, so not timed: {', '.join(p['failed'])})")
        fastest = min((k for k in res if not k.startswith("pink")), key=lambda k: res[k]["p50"])
        print(
            f"speed-up of default ({DEFAULT_SOLVER}) over {pk[0]}: {p['p50'] / d['p50']:.1f}x (p50), "
            f"{p['p99'] / d['p99']:.1f}x (p99); fastest backend: {fastest}"
        )
        print(
            f"tracking error on feasible commands: ours {d['err_tracked']:.2e}, pink {p['err_tracked']:.2e}"
        )
    elif not args.no_pink:
        print("pink: no installed solver solved every pair")
    print("(timings on a shared machine: medians over all pairs; rerun for noise)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="craneassist bench resolver",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
