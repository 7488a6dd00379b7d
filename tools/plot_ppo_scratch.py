"""Figure of the PPO-from-scratch run of record (docs/img/training_ppo_scratch.png).

The run is two commands (``runs/ppo-scratch``, then ``runs/ppo-scratch2`` resumed from its
last checkpoint; docs/training.md): this joins their logs. Usage:
``python tools/plot_ppo_scratch.py runs/ppo-scratch runs/ppo-scratch2 --out docs/img/training_ppo_scratch.png``
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from craneassist.policies.train import chained_evals  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    rows = [r for d in a.runs for r in csv.DictReader((d / "logs" / "progress.csv").open())]
    steps = np.array([float(r["time/total_timesteps"]) for r in rows if r.get("rollout/ep_rew_mean")])
    rew = np.array([float(r["rollout/ep_rew_mean"]) for r in rows if r.get("rollout/ep_rew_mean")])
    succ = np.array([float(r["rollout/success_rate"]) for r in rows if r.get("rollout/ep_rew_mean")])
    cur = [c for d in a.runs for c in json.loads((d / "curriculum.json").read_text())]
    evals = chained_evals(a.runs)

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.2))
    ax0.plot([c["steps"] for c in cur], [100 * c["success"] for c in cur], "o-",
             label="lesson evaluation at d = 0 (20 episodes)")
    ax0.plot([e["env_steps"] for e in evals], [100 * e["success"] for e in evals], "s-",
             label="evaluation at d = 1 (30 held-out piles)")
    ax0.plot(steps, 100 * succ, alpha=0.4, label="training episodes (d = 0, stochastic)")
    ax0.set_xlabel("PPO steps")
    ax0.set_ylabel("success [%]")
    ax0.set_ylim(-3, 103)
    ax0.legend(loc="upper left", fontsize=8)
    ax0.set_title("PPO from scratch, paper's settings: success")

    k = max(1, len(rew) // 20)
    ax1.plot(steps, rew, alpha=0.35, label="episode reward")
    ax1.plot(steps[k - 1:], np.convolve(rew, np.ones(k) / k, mode="valid"), label="smoothed")
    ax1.plot([c["steps"] for c in cur], [c["window_mean"] for c in cur], "k.-",
             label="lesson window mean (10 x 20 episodes)")
    ax1.axhline(21.0, color="r", ls="--", lw=1, label="threshold to leave lesson 0 (21)")
    ax1.set_xlabel("PPO steps")
    ax1.set_ylabel("reward")
    lessons = sorted({c["lesson"] for c in cur})
    ax1.set_title("reward: it never left lesson 0 (d = 0)" if lessons == [0]
                  else f"reward; lessons {', '.join(map(str, lessons))}")
    ax1.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
