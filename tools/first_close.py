"""Where grasps are won or lost: the first close of every episode (docs/training.md, session 7).

Replays a policy on the piles of a library (episode i on pile i, as ``craneassist eval
--library``) and records, at every close (the grip output crossing 0.5), the grasp point's
height above the target log's centre, its horizontal distance and the yaw error. A first close
"held" when the episode succeeded without another close. Prints the first-close hold rate by
height and by yaw error, and the success of the retries; writes one JSON line per episode.

Session 12 added, at every close: what the teacher ``servo-fast`` would do in that state (its
phase: "close" where it would close too, "approach" or "descend" where it would not yet), what
the jaws touch (the target log T, another log L, the ground G, per jaw), and how far the target
log has moved from where the observation places it (the target is fixed at reset). Printed for
all closes that time did not cut: hold rate by the teacher's phase, by jaw contacts, and for
retries by how far the target log had moved.

Usage (the figures of docs/training.md):
``python tools/first_close.py --policy ppo --library runs/piles_eval1000.npz --out runs/first-close-ppo.jsonl``
``python tools/first_close.py --policy servo-loose --library runs/piles_eval1000.npz --out runs/first-close-servo.jsonl``
(session 12: ``--policy servo-fast --out runs/first-close-servo-fast.jsonl`` and ``--policy ppo
--out runs/first-close-ppo-s10.jsonl``)
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np


def _jaw_contacts(world) -> str:
    """What each jaw touches: "T" the target log, "L" another log, "G" anything else (the
    ground), "-" nothing; e.g. "L/G" (left jaw / right jaw)."""
    p, c = world._p, world.client
    _, jl, jr = world._idx.grapple_links
    logs, tid = set(world.log_ids), world.pile.target_id
    seen = {jl: set(), jr: set()}
    for cp in p.getContactPoints(bodyA=world.crane_id, physicsClientId=c):
        if cp[3] in seen:
            seen[cp[3]].add("T" if cp[2] == tid else ("L" if cp[2] in logs else "G"))
    return "/".join("".join(sorted(seen[j])) or "-" for j in (jl, jr))


def _episode(env, policy, spec) -> dict:
    from craneassist.kinematics.types import wrap_half_pi
    from craneassist.policies.evaluate import run_episode
    from craneassist.policies.servo import fast_servo, servo_command

    rows, on, extra = [], [], []  # per step; the steps where a close begins; what each close saw
    world = env.unwrapped.world
    cfg = fast_servo().config  # the shipped agent's teacher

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
        if len(rows) >= 2 and rows[-1][3] > 0.5 and rows[-2][3] <= 0.5:  # a close begins
            on.append(len(rows) - 1)
            phase = servo_command(obs["state"], float(t[3]) - float(info["grapple_yaw"]), cfg)[3]
            pos = world._p.getBasePositionAndOrientation(world.pile.target_id, physicsClientId=world.client)[0]
            extra.append((phase, _jaw_contacts(world), round(float(np.linalg.norm(np.subtract(pos, t[:3]))), 3)))

    out = run_episode(env, policy, spec, recorder=rec)
    a = np.array(rows)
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
        "teacher_phase": [e[0] for e in extra],
        "jaws": [e[1] for e in extra],
        "target_moved": [e[2] for e in extra],
    }


def close_table(recs: list[dict]) -> str:
    """Every close that time did not cut (a failure's last close is left out), held or not
    (held: the episode's last close, in a success): by the teacher's phase in that state, by
    what the jaws touch, and the retries by how far the target log had moved."""
    rows = []  # (phase, jaws, moved, index, held)
    for r in recs:
        if "teacher_phase" not in r:
            continue
        n = len(r["closes"])
        for i in range(n if r["success"] else n - 1):
            rows.append((r["teacher_phase"][i], r["jaws"][i], r["target_moved"][i], i, r["success"] and i == n - 1))
    if not rows:
        return ""
    lines = [f"  {len(rows)} closes not cut by time, {np.mean([x[4] for x in rows]):.1%} held"]

    def group(name, key, subset=rows):
        out = {}
        for x in subset:
            out.setdefault(key(x), []).append(x[4])
        for k, v in sorted(out.items(), key=lambda kv: -len(kv[1])):
            lines.append(f"    {name}: {k:12} {len(v):5d} closes, held {np.mean(v):5.1%}")

    group("teacher's phase", lambda x: x[0])
    group("jaws touch", lambda x: "".join(sorted(set(x[1].replace("/", "")) - {"-"})) or "nothing")
    group("retries, target log moved", lambda x: "over 0.25 m" if x[2] > 0.25 else "under 0.25 m",
          [x for x in rows if x[3] >= 1])
    return "\n".join(lines)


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
    print(close_table(recs))


if __name__ == "__main__":
    main()
