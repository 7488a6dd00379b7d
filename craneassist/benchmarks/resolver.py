"""``craneassist bench resolver``: latency of ``CartesianResolver.solve`` per backend vs pink.

Each backend solves the same N random (q, v_tip) pairs (q uniform within the limits, v_tip
of uniform direction and speed up to ``--speed``), timing the whole call (input checks,
Jacobian, weights, QP, result; the analytic backend's fast path computes the Jacobian in
closed form, the others ask Pinocchio). pink (``pin-pink``) solves the same task on the
same URDF: a position-only ``FrameTask`` on the crane tip whose target is p + v dt, with
its default configuration and velocity limits, through its fastest installed solver.
Tracking error is |J q̇ - v| / |v|, averaged over all pairs (saturated ones included) and
over the pairs where our resolver reports ``tracked``.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np


def _pairs(crane, n: int, seed: int, speed: float):
    rng = np.random.default_rng(seed)
    qs = rng.uniform(crane.lower, crane.upper, size=(n, 4))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    vs = d * rng.uniform(0.05, speed, size=(n, 1))
    return qs, vs


def _time_calls(fn, qs, vs) -> tuple[np.ndarray, list]:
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


def _errors(crane, qs, vs, qdots) -> np.ndarray:
    e = np.empty(len(qs))
    for k, (q, v, qd) in enumerate(zip(qs, vs, qdots)):
        e[k] = np.linalg.norm(crane.tip_jacobian(q) @ qd - v) / np.linalg.norm(v)
    return e


def _pink_solver(crane, dt: float):
    """A function (q, v) -> q̇ solving the task with pink, and the solver names to try."""
    import pink
    import pinocchio as pin
    from pink.tasks import FrameTask

    model = crane.model
    data = model.createData()
    task = FrameTask(crane.roles.tip_frame, position_cost=1.0, orientation_cost=0.0)
    conf = pink.Configuration(model, data, crane.neutral())

    def make(solver: str):
        def run(q, v):
            conf.update(q)
            T = conf.get_transform_frame_to_world(crane.roles.tip_frame)
            task.set_target(pin.SE3(T.rotation, T.translation + v * dt))
            return pink.solve_ik(conf, [task], dt, solver=solver, safety_break=False)

        return run

    return make


def run(
    n: int = 10_000,
    seed: int = 0,
    speed: float = 1.0,
    solvers: list[str] | None = None,
    pink: bool = True,
) -> dict:
    """Run the benchmark; returns {name: {"p50", "p99", "err_all", "err_tracked"}} [us, -]."""
    import craneassist as ca
    from craneassist.kinematics.resolver import DEFAULT_SOLVER, known_solvers

    crane = ca.CraneModel.default()
    qs, vs = _pairs(crane, n, seed, speed)
    names = solvers or list(known_solvers())
    results: dict[str, dict] = {}
    tracked = None
    for name in [DEFAULT_SOLVER] + [s for s in names if s != DEFAULT_SOLVER]:
        r = ca.CartesianResolver(crane, solver=name)
        _time_calls(r.solve, qs[:200], vs[:200])  # warm up (OSQP workspace, caches)
        t, res = _time_calls(r.solve, qs, vs)
        qd = [x.qdot for x in res]
        e = _errors(crane, qs, vs, qd)
        if tracked is None:
            tracked = np.array([x.status == "tracked" and not x.damped for x in res])
        results[name] = dict(
            p50=float(np.median(t)),
            p99=float(np.percentile(t, 99)),
            err_all=float(e.mean()),
            err_tracked=float(e[tracked].mean()),
            saturated=float(1 - np.mean([x.status == "tracked" for x in res])),
            qdot=np.array(qd),
        )
    if pink:
        import qpsolvers

        make = _pink_solver(crane, ca.ResolverConfig().dt)
        trial = {}
        for s in qpsolvers.available_solvers:
            try:
                t, _ = _time_calls(make(s), qs[:300], vs[:300])
            except Exception:  # a solver pink cannot drive: skip it
                continue
            trial[s] = float(np.median(t))
        best = min(trial, key=trial.get)
        t, qd = _time_calls(make(best), qs, vs)
        e = _errors(crane, qs, vs, qd)
        results[f"pink[{best}]"] = dict(
            p50=float(np.median(t)),
            p99=float(np.percentile(t, 99)),
            err_all=float(e.mean()),
            err_tracked=float(e[tracked].mean()),
            saturated=float("nan"),
            qdot=np.array(qd),
            trial=trial,
        )
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="craneassist bench resolver", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--n", type=int, default=10_000, help="random (q, v_tip) pairs (default 10000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", type=float, default=1.0, help="largest commanded tip speed [m/s]")
    ap.add_argument("--solver", action="append", help="backend to time (repeatable; default all)")
    ap.add_argument("--no-pink", action="store_true", help="skip the pink comparison")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be positive")
    from craneassist.kinematics.resolver import DEFAULT_SOLVER

    res = run(args.n, args.seed, args.speed, args.solver, pink=not args.no_pink)
    ref = res["analytic"]["qdot"] if "analytic" in res else None
    print(
        f"resolver latency, whole solve() call, {args.n} random (q, v_tip), |v| <= {args.speed} m/s"
    )
    print(
        f"{'backend':<16} {'p50 [us]':>9} {'p99 [us]':>9} {'track err (all)':>16} "
        f"{'track err (feasible)':>21} {'max |dq - analytic|':>20}"
    )
    for name, r in res.items():
        dev = float(np.abs(r["qdot"] - ref).max()) if ref is not None else float("nan")
        tag = " (default)" if name == DEFAULT_SOLVER else ""
        print(
            f"{name + tag:<16} {r['p50']:9.1f} {r['p99']:9.1f} {r['err_all']:16.3e} "
            f"{r['err_tracked']:21.3e} {dev:20.2e}"
        )
    sat = res[DEFAULT_SOLVER]["saturated"]
    print(f"commands not fully feasible (scaled down along v): {100 * sat:.1f} %")
    pk = [k for k in res if k.startswith("pink")]
    if pk:
        p = res[pk[0]]
        trial = ", ".join(
            f"{k} {v:.0f} us" for k, v in sorted(p["trial"].items(), key=lambda x: x[1])
        )
        print(f"pink solvers tried (p50 on 300 pairs): {trial}")
        d = res[DEFAULT_SOLVER]
        fastest = min((k for k in res if not k.startswith("pink")), key=lambda k: res[k]["p50"])
        print(
            f"speed-up of default ({DEFAULT_SOLVER}) over {pk[0]}: {p['p50'] / d['p50']:.1f}x (p50), "
            f"{p['p99'] / d['p99']:.1f}x (p99); fastest backend: {fastest}"
        )
        print(
            f"tracking error on feasible commands: ours {d['err_tracked']:.2e}, pink {p['err_tracked']:.2e}"
        )
    print("(timings on a shared machine: medians over all pairs; rerun for noise)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
