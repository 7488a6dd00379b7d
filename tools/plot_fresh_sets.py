"""The issue's two figures on the fresh pile sets, drawn: success overall and on 5-log piles.

Reads ``craneassist eval`` ``summary.json`` files (``docs/eval_NAME_freshK_summary.json``) and
draws, per fresh set, each policy's success with its 95 % interval, against the issue's 97 %
(overall) and 94 % (5 logs). A policy without a summary on a set is left out there.

Usage (docs/img/fresh_sets.png, docs/training.md session 18):
``python tools/plot_fresh_sets.py --sets 8 9 10 11 12 13 14 --policy scripted:scripted
ppo,ppo_s14:"session 14's agent" ensemble5:ensemble a21,a22,a23,a24:candidate --out
docs/img/fresh_sets.png`` (the README gives the labels it was drawn with)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read(path: Path) -> tuple[float, tuple[float, float], float, tuple[float, float]]:
    """(overall, its interval, 5-log success, its interval) of one summary.json."""
    s = json.loads(path.read_text())
    five = s["by_pile_size"]["5"]
    return s["success_rate"], tuple(s["ci95"]), five["success_rate"], tuple(five["ci95"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, nargs="+", required=True, help="fresh set numbers")
    ap.add_argument("--policy", nargs="+", required=True,
                    help="NAME[,NAME...]:label (the first NAME with a summary on a set is drawn)")
    ap.add_argument("--docs", type=Path, default=Path("docs"))
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=False)
    width = 0.8 / len(a.policy)
    for j, item in enumerate(a.policy):
        names, _, label = item.partition(":")
        xs, pts = [], []
        for i, k in enumerate(a.sets):
            found = [p for n in names.split(",") if (p := a.docs / f"eval_{n}_fresh{k}_summary.json").is_file()]
            if found:
                xs.append(i + (j - (len(a.policy) - 1) / 2) * width)
                pts.append(read(found[0]))
        if not pts:
            raise SystemExit(f"no summary for {names} on sets {a.sets} in {a.docs}")
        for ax, (v, ci) in zip(axes, ((0, 1), (2, 3))):
            val = np.array([p[v] for p in pts]) * 100
            lo = np.array([p[ci][0] for p in pts]) * 100
            hi = np.array([p[ci][1] for p in pts]) * 100
            ax.errorbar(xs, val, yerr=[val - lo, hi - val], fmt="o", capsize=3, label=label)
    for ax, title, goal in zip(axes, ("overall", "5-log piles"), (97, 94)):
        ax.axhline(goal, color="k", lw=0.8, ls="--")
        ax.text(-0.45, goal, f"issue: {goal} %", va="bottom", ha="left", fontsize=8)
        ax.set_xticks(range(len(a.sets)), [f"set {k}" for k in a.sets])
        ax.set_ylabel("success on 1000 fresh piles [%]" if title == "overall" else "success on 250 5-log piles [%]")
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()  # below both panels, clear of the bars
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=2)
    fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 1) // 2), 1, 1))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
