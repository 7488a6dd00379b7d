"""What PPO maximises, drawn: E[success x gamma^T] against gamma, and when the grasps succeed.

Reads per-episode records with ``success`` and ``steps`` (``tools/first_close.py --out`` files
or ``craneassist eval`` ``episodes.jsonl``) of policies run on the same piles.

Usage (docs/img/discounted_success.png, docs/training.md session 8):
``python tools/plot_discount.py runs/first-close-ppo.jsonl:ppo runs/first-close-servo.jsonl:servo-loose --out docs/img/discounted_success.png``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read(path: Path) -> tuple[np.ndarray, np.ndarray]:
    recs = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    if not recs or any("success" not in r or "steps" not in r for r in recs):
        raise SystemExit(f"{path}: every line needs 'success' and 'steps'")
    return np.array([r["success"] for r in recs], dtype=float), np.array([r["steps"] for r in recs], dtype=float)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+", help="FILE.jsonl[:label]")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    gammas = np.linspace(0.98, 1.0, 81)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for item in a.records:
        path, _, label = item.partition(":")
        succ, steps = read(Path(path))
        label = label or Path(path).stem
        ax1.plot(gammas, [np.mean(succ * g**steps) for g in gammas], label=f"{label} ({succ.mean():.1%} success)")
        won = np.sort(steps[succ > 0])
        ax2.plot(won, np.arange(1, len(won) + 1) / len(succ), label=f"{label} (median {np.median(won):.0f} steps)")
    ax1.axvline(0.99, color="grey", ls="--", lw=0.8)
    ax1.text(0.9903, ax1.get_ylim()[0] + 0.05, "paper's gamma", color="grey", fontsize=8)
    ax1.set(xlabel="gamma", ylabel="E[success x gamma^T]", title="what PPO maximises (T: steps to success)")
    ax2.set(xlabel="control steps (20 Hz; the episode ends at 200)", ylabel="share of episodes succeeded",
            title="when the grasps succeed", xlim=(0, 200))
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
