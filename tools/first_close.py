"""Where grasps are won or lost: the first close of every episode (docs/training.md, session 7).

Replays a policy on the piles of a library (episode i on pile i, as ``craneassist eval
--library``) and records, at every close (the grip output crossing 0.5), the grasp point's
height above the target log's centre, its horizontal distance and the yaw error. A first close
"held" when the episode succeeded without another close. Prints the first-close hold rate by
height and by yaw error, and the success of the retries; writes one JSON line per episode.

Usage (the figures of docs/training.md):
``python tools/first_close.py --policy ppo --library runs/piles_eval1000.npz --out runs/first-close-ppo.jsonl``
``python tools/first_close.py --policy servo-loose --library runs/piles_eval1000.npz --out runs/first-close-servo.jsonl``
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np


def _episode(env, policy, spec) -> dict:
    from craneassist.kinematics.types import wrap_half_pi
    from craneassist.policies.evaluate import run_episode

    rows = []

    def rec(obs, action, info):
        t, gp = np.asarray(info["target"]), np.asarray(info["grasp_point"])
        rows.append(
            (
                float(gp[2] - t[2]),
                float(np.hypot(*(gp[:2] - t[:2]))),
                abs(float(wrap_half_pi(info["grapple_yaw"] - t[3]))),
                float(action[4]),
            )
        )

    out = run_episode(env, policy, spec, recorder=rec)
    a = np.array(rows)
    on = [k for k in range(1, len(a)) if a[k, 3] > 0.5 and a[k - 1, 3] <= 0.5]
    return {
        "key": spec.episode,
        "episode": spec.episode,
        "n_logs": out["n_logs"],
        "success": bool(out["success"]),
        "steps": len(a),
        "closes": on,
        "height": [round(float(a[k, 0]), 4) for k in on],
        "distance": [round(float(a[k, 1]), 4) for k in on],
        "yaw": [round(float(a[k, 2]), 4) for k in on],
    }


def summarise(recs: list[dict]) -> str:
    """The first-close table of a run's records (also used on a finished ``--out`` file)."""
    closed = [r for r in recs if r["closes"]]
    held = np.array([r["success"] and len(r["closes"]) == 1 for r in closed])
    h = np.array([r["height"][0] for r in closed])
    y = np.array([r["yaw"][0] for r in closed])
    lines = [
        f"episodes {len(recs)}, success {np.mean([r['success'] for r in recs]):.3f}, "
        f"with a close {len(closed)}; first close held {held.mean():.3f}; "
        f"median step of the first close {np.median([r['closes'][0] for r in closed]):.0f}"
    ]

    def row(name, m):
        return f"  {name:34} {int(m.sum()):4d} closes ({m.mean():5.1%}), held {held[m].mean() if m.any() else float('nan'):5.1%}"

    for lo, hi in ((-9, 0.15), (0.15, 0.25), (0.25, 9)):
        lines.append(
            row(
                f"height above the log's centre {lo:g}..{hi:g} m".replace("-9..", "<").replace(
                    "..9 m", "+ m"
                ),
                (h > lo) & (h <= hi),
            )
        )
    for lo, hi in ((0, 0.2), (0.2, 0.5), (0.5, 9)):
        lines.append(
            row(
                f"|yaw error| {lo:g}..{hi:g} rad".replace("..9 rad", "+ rad"),
                (y > lo) & (y <= hi) if lo else y <= hi,
            )
        )
    for k in (2, 3):
        tried = [r for r in closed if len(r["closes"]) >= k]
        won = [r for r in tried if r["success"] and len(r["closes"]) == k]
        if tried:
            lines.append(
                f"  close number {k}: {len(tried)} episodes got to it, {len(won) / len(tried):.1%} held"
            )
    # what PPO maximises: the success reward discounted by gamma^steps (session 8: at the
    # paper's 0.99 a fast, less reliable agent beats a slower, more reliable one)
    succ = np.array([r["success"] for r in recs], dtype=float)
    steps = np.array([r["steps"] for r in recs], dtype=float)
    lines.append(
        "  discounted success E[success * gamma^steps]: "
        + ", ".join(f"gamma {g:g} {np.mean(succ * g**steps):.4f}" for g in (0.99, 0.995, 0.999, 1.0))
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="ppo")
    ap.add_argument("--library", default="runs/piles_eval1000.npz")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, one per episode")
    ap.add_argument("--resume", action="store_true", help="run only the episodes --out lacks")
    a = ap.parse_args()
    from craneassist.policies.evaluate import episode_specs
    from craneassist.sim.config import EnvConfig
    from craneassist.studies.runner import run_logged

    specs = [replace(s, pile=s.episode) for s in episode_specs(a.episodes, 1, (2, 5), 1.0)]
    env_kwargs = {"config": replace(EnvConfig(), pile_library=a.library)}
    done = run_logged(
        a.out,
        a.resume,
        _episode,
        specs,
        lambda s: s.episode,
        a.policy,
        env_kwargs,
        a.workers,
        None,
        "first close",
        True,
    )
    recs = [done[k] for k in sorted(done)]
    print(summarise(recs))


if __name__ == "__main__":
    main()
