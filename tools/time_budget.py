"""Success against the episode's time budget (session 9): is the paper's 10 s the limit?

Runs a policy on the first ``--episodes`` piles of a library with episodes of ``--steps``
actions instead of the paper's 200 (10 s at 20 Hz), and prints how many succeeded within each
budget up to that. Nothing the policy sees depends on the elapsed time, so the first 200
steps are the 10 s episode itself; the successes within 200 steps reproduce the evaluation
of record on the same piles.

``python tools/time_budget.py --policy servo-loose --out runs/time15-servo-loose``
``python tools/time_budget.py --policy ppo --out runs/time15-ppo``
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="registry name or checkpoint")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--steps", type=int, default=300, help="actions per episode (the paper: 200)")
    ap.add_argument("--library", default="runs/piles_eval1000.npz")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if a.steps < 1 or a.episodes < 1:
        raise SystemExit("--steps and --episodes must be at least 1")

    from craneassist.policies.evaluate import evaluate, read_records
    from craneassist.sim.config import EnvConfig, EpisodeConfig, SimConfig

    cfg = EnvConfig(sim=SimConfig(episode=EpisodeConfig(steps=a.steps)))
    evaluate(a.policy, episodes=a.episodes, seed=a.seed, out=a.out, workers=a.workers, progress=True,
             env_kwargs={"config": cfg}, library=a.library)
    rows = read_records(a.out / "episodes.jsonl")
    control_hz = cfg.sim.machine.control_hz
    budgets = sorted({b for b in (100, 150, 200, 250, 300, 400) if b <= a.steps} | {a.steps})
    print(f"{a.policy}: {len(rows)} piles of {a.library}, successes within")
    for b in budgets:
        k = sum(r["success"] and r["steps"] <= b for r in rows)
        print(f"  {b:4d} steps ({b / control_hz:4.1f} s): {k:4d}  {k / len(rows):.3f}")


if __name__ == "__main__":
    main()
