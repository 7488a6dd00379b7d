"""Time the Cartesian resolver per backend against pink on the same random commands.

Each backend solves the same N random (q, v_tip) pairs (q uniform within the limits, v_tip
of uniform direction and speed up to ``--speed``), timing the whole ``solve`` call (input
checks, Jacobian, limits, QP, result; the closed form computes the Jacobian itself, the QP
backends ask Pinocchio through the same tip task). pink (``pin-pink``) solves the same task
on the same URDF: a position-only ``FrameTask`` on the crane tip whose target is p + v dt,
with its default configuration and velocity limits, through the fastest installed solver
that solves every pair. Tracking error is |J q̇ - v| / |v|, averaged over all pairs
(saturated ones included) and over the pairs where the resolver reports ``tracked``.

With the bundled crane's hydraulic model the default backend also solves the same pairs,
and, at full demand, the same q and directions at ``--full-speed`` (where the pump holds
most commands back), against the plain resolver and pink on those. The runs take turns
over blocks of pairs, so that a shared machine's load falls on all of them alike.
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
_BLOCK = 250  # pairs each run times before the next takes its turn
FULL = " @ full"  # suffix of the full-demand runs
HYD = "+hydraulics"  # suffix of the runs under the hydraulic model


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
    return _time_runs([(fn, qs, vs)])[0]


def _time_runs(
    runs: Sequence[tuple[Callable[[np.ndarray, np.ndarray], Any], np.ndarray, np.ndarray]],
) -> list[tuple[np.ndarray, list[Any]]]:
    """Microseconds per call and the answers of each run ``(fn, qs, vs)`` (same length),
    the runs taking turns over blocks of ``_BLOCK`` pairs."""
    n = len(runs[0][1])
    times = [np.empty(n) for _ in runs]
    answers: list[list[Any]] = [[] for _ in runs]
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for start in range(0, n, _BLOCK):
            for (fn, qs, vs), t, out in zip(runs, times, answers):
                for k in range(start, min(start + _BLOCK, n)):
                    q, v = qs[k], vs[k]
                    t0 = clock()
                    r = fn(q, v)
                    t[k] = clock() - t0
                    out.append(r)
    finally:
        gc.enable()
    return [(t / 1000.0, out) for t, out in zip(times, answers)]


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


def _failsafe(fn: Callable[[np.ndarray, np.ndarray], Any]) -> Callable[..., Any]:
    """``fn``, answering ``None`` where it raises (a solver pink cannot drive on a pair)."""

    def call(q: np.ndarray, v: np.ndarray) -> Any:
        try:
            return fn(q, v)
        except Exception:
            return None

    return call


def measure(
    n: int = 10_000,
    seed: int = 0,
    speed: float = 1.0,
    solvers: Sequence[str] | None = None,
    pink: bool = True,
    hydraulics: bool = True,
    full_speed: float | None = 2.0,
) -> dict[str, dict[str, Any]]:
    """Time every backend (and pink, and the default backend with the bundled crane's
    hydraulic limits) on the same pairs; with ``hydraulics`` and ``full_speed``, also the
    default backend with and without them, and pink, at full demand (the same q and
    directions at ``full_speed`` [m/s]). {name: {"p50", "p99" [us], "err_all",
    "err_tracked", "saturated" [-], "qdot", and for the resolver "binding" (fraction of
    the pairs each limit holds back)}}."""
    import craneassist as ca
    from craneassist.kinematics.resolver import DEFAULT_SOLVER, known_solvers

    crane = ca.CraneModel.default()
    qs, vs = _pairs(crane, n, seed, speed)
    full = None
    if hydraulics and full_speed is not None:
        full = vs / np.linalg.norm(vs, axis=1, keepdims=True) * full_speed
    names = list(solvers or known_solvers())
    resolvers: list[tuple[str, Any, np.ndarray]] = [
        (name, ca.CartesianResolver(crane, solver=name), vs)
        for name in [DEFAULT_SOLVER] + [s for s in names if s != DEFAULT_SOLVER]
    ]
    if hydraulics:
        from craneassist.kinematics.hydraulics import HydraulicModel

        r = ca.CartesianResolver(crane, hydraulics=HydraulicModel.default())
        resolvers.insert(1, (DEFAULT_SOLVER + HYD, r, vs))
        if full is not None:
            resolvers += [
                (DEFAULT_SOLVER + FULL, resolvers[0][1], full),
                (DEFAULT_SOLVER + HYD + FULL, r, full),
            ]
    runs: list[tuple[str, Callable[..., Any], np.ndarray]] = [
        (name, r.solve, v) for name, r, v in resolvers
    ]
    trial: dict[str, float] = {}
    failed: list[str] = []
    ranked: list[str] = []
    if pink:
        import qpsolvers

        make = _pink_solver(crane, ca.ResolverConfig().dt)
        for s in qpsolvers.available_solvers:
            try:
                t, _ = _time_calls(make(s), qs[:_PINK_TRIAL], vs[:_PINK_TRIAL])
            except Exception:  # a solver pink cannot drive: skip it
                continue
            trial[s] = float(np.median(t))
        ranked = sorted(trial, key=trial.__getitem__)
    for _, r, v in resolvers:
        _time_calls(r.solve, qs[:200], v[:200])  # warm up (OSQP workspace, caches)
    timed: dict[str, tuple[np.ndarray, list[Any]]] = {}
    todo = runs
    while True:
        extra = []
        if pink and ranked:  # the fastest pink solver not yet failed, in the same turns
            name = f"pink[{ranked.pop(0)}]"
            fn = _failsafe(make(name[5:-1]))
            extra = [(name, fn, vs)] + ([] if full is None else [(name + FULL, fn, full)])
        todo = todo + extra
        if todo:
            for (name, _, _), res in zip(todo, _time_runs([(fn, qs, v) for _, fn, v in todo])):
                timed[name] = res
        if not extra or all(x is not None for name, _, _ in extra for x in timed[name][1]):
            break
        failed.append(extra[0][0][5:-1])  # no solution on some pair: the next fastest
        for name, _, _ in extra:
            del timed[name]
        todo = []
    results: dict[str, dict[str, Any]] = {}
    tracked = {}
    for name, (t, res) in timed.items():
        v = full if name.endswith(FULL) else vs
        key = FULL if name.endswith(FULL) else ""
        if name.startswith("pink"):
            qd = [np.asarray(x) for x in res]
            e = _errors(crane, qs, v, qd)
            results[name] = dict(
                _stats(t, e, tracked[key]),
                saturated=float("nan"),
                qdot=np.array(qd),
                trial=trial,
                failed=failed,
            )
            continue
        qd = [x.qdot for x in res]
        e = _errors(crane, qs, v, qd)
        if key not in tracked:  # the plain default backend's feasible pairs
            tracked[key] = np.array([x.status == "tracked" and not x.damped for x in res])
        binding: dict[str, float] = {}
        for x in res:
            for b in x.binding:
                binding[b] = binding.get(b, 0.0) + 1.0 / len(res)
        results[name] = dict(
            _stats(t, e, tracked[key]),
            saturated=float(1 - np.mean([x.status == "tracked" for x in res])),
            qdot=np.array(qd),
            binding=binding,
        )
    return results


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist bench resolver``."""
    parser.add_argument("--n", type=positive_int, default=10_000, help="random (q, v_tip) pairs")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the random pairs")
    parser.add_argument(
        "--speed", type=positive_float, default=1.0, help="largest commanded tip speed [m/s]"
    )
    parser.add_argument(
        "--full-speed",
        type=positive_float,
        default=2.0,
        help="tip speed of the full-demand commands under the hydraulic model [m/s]",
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


def _held(r: dict[str, Any]) -> str:
    """The fractions of commands each limit holds back, as text."""
    b = r["binding"]
    return ", ".join(f"{k} {100 * v:.1f} %" for k, v in sorted(b.items(), key=lambda x: -x[1]))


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
        full_speed=args.full_speed,
    )
    print(
        f"resolver latency, whole solve() call, {args.n} random (q, v_tip), |v| <= {args.speed} m/s"
        + ("" if args.no_hydraulics else f"; '{FULL.strip()}': |v| = {args.full_speed} m/s")
    )
    print(
        f"{'backend':<30} {'p50 [us]':>9} {'p99 [us]':>9} {'track err (all)':>16} "
        f"{'track err (feasible)':>21} {'max |dq - default|':>19}"
    )
    for name, r in res.items():
        ref = res[DEFAULT_SOLVER + (FULL if name.endswith(FULL) else "")]["qdot"]
        dev = float(np.abs(r["qdot"] - ref).max())
        tag = " (default)" if name == DEFAULT_SOLVER else ""
        print(
            f"{name + tag:<30} {r['p50']:9.1f} {r['p99']:9.1f} {r['err_all']:16.3e} "
            f"{r['err_tracked']:21.3e} {dev:19.2e}"
        )
    d = res[DEFAULT_SOLVER]
    print(f"commands not fully feasible (scaled down along v): {100 * d['saturated']:.1f} %")
    pk = [k for k in res if k.startswith("pink") and not k.endswith(FULL)]
    p = res[pk[0]] if pk else None
    if p is not None:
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
    for key, what in (("", f"|v| <= {args.speed} m/s"), (FULL, f"|v| = {args.full_speed} m/s")):
        hyd = res.get(DEFAULT_SOLVER + HYD + key)
        if hyd is None:
            continue
        plain = res[DEFAULT_SOLVER + key]
        line = (
            f"hydraulic model, {what}: p50 {hyd['p50']:.1f} us, "
            f"{hyd['p50'] / plain['p50']:.2f}x the plain resolver's {plain['p50']:.1f} us"
        )
        pink_key = pk[0] + key if pk else None
        if pink_key in res:
            line += f"; {pink_key} {res[pink_key]['p50'] / hyd['p50']:.1f}x slower"
        print(line)
        print(
            f"  scaled down {100 * hyd['saturated']:.1f} % (plain {100 * plain['saturated']:.1f} %); "
            f"held back by {_held(hyd) or 'nothing'}"
        )
    print(
        "(timings on a shared machine: medians over all pairs, the runs taking turns; rerun for noise)"
    )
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
