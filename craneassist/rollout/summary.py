"""What an evaluation's episode records add up to: success rates with 95 % intervals by
pile size, the logs-grasped histogram, the figures, and reading ``episodes.jsonl``."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.rollout.episode import EPISODE_KEYS


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # the interval holds the rate itself: at k = n (or 0) rounding can leave c + h just below
    # 1 (or c - h just above 0), which would give a figure's error bar a negative length
    return (min(p, max(0.0, c - h)), max(p, min(1.0, c + h)))


def summarize(records: list[dict]) -> dict:
    """Success overall and by pile size (with 95 % intervals), logs-grasped histogram, returns."""
    n = len(records)
    if n == 0:
        raise InvalidInput("no episodes to summarise")
    k = sum(r["success"] for r in records)
    by_size = {}
    for size in sorted({r["n_logs"] for r in records}):
        rs = [r for r in records if r["n_logs"] == size]
        ks = sum(r["success"] for r in rs)
        by_size[str(size)] = {
            "episodes": len(rs),
            "success_rate": ks / len(rs),
            "ci95": wilson_interval(ks, len(rs)),
            "mean_grasped": float(np.mean([r["n_grasped"] for r in rs if r["success"]] or [0])),
        }
    hist = Counter(r["n_grasped"] for r in records if r["success"])
    grasped = [r["n_grasped"] for r in records if r["success"]] or [0]
    return {
        "episodes": n,
        "success_rate": k / n,
        "ci95": wilson_interval(k, n),
        "by_pile_size": by_size,
        "logs_grasped_histogram": {str(i): hist.get(i, 0) for i in range(0, 6)},
        "mean_logs_grasped": float(np.mean(grasped)),
        "mean_return": float(np.mean([r["return"] for r in records])),
        "mean_steps": float(np.mean([r["steps"] for r in records])),
    }


def format_summary(summary: dict) -> str:
    """The summary as a few lines of text: overall success, then a table by pile size (and the
    action noise the episodes ran with, if any)."""
    lines = [
        f"success {summary['success_rate']:.1%} of {summary['episodes']} "
        f"(95 % CI {summary['ci95'][0]:.1%}-{summary['ci95'][1]:.1%}), "
        f"mean logs grasped {summary['mean_logs_grasped']:.2f}, "
        f"mean return {summary['mean_return']:.2f}",
        "logs in pile | episodes | success | mean grasped",
    ]
    for s, v in summary["by_pile_size"].items():
        lines.append(
            f"{s:>12} | {v['episodes']:>8} | {v['success_rate']:>7.1%} | {v['mean_grasped']:.2f}"
        )
    noise = summary.get("action_noise")
    if noise:
        lines.append(f"with action noise: std {noise['sigma']:g} of full scale on {noise['parts']}")
    return "\n".join(lines)


def plot_summary(records: list[dict], summary: dict, out: Path, title: str = "") -> list[Path]:
    """The paper's figures: success overall / by pile size / logs grasped (``success.png``);
    target map coloured by return (``targets.png``). Returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_size = summary["by_pile_size"]
    paths = []
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    sizes = list(by_size)
    rates = [by_size[s]["success_rate"] * 100 for s in sizes]
    lo = [r - by_size[s]["ci95"][0] * 100 for r, s in zip(rates, sizes)]
    hi = [by_size[s]["ci95"][1] * 100 - r for r, s in zip(rates, sizes)]
    ov = summary["success_rate"] * 100
    err = [[ov - summary["ci95"][0] * 100], [summary["ci95"][1] * 100 - ov]]
    axes[0].bar(["all"], [ov], yerr=err, color="tab:green", capsize=4)
    axes[0].set_ylim(0, 100)
    axes[0].set_ylabel("success [%]")
    axes[0].set_title(f"overall ({summary['episodes']} grasps)")
    axes[1].bar(sizes, rates, yerr=[lo, hi], color="tab:blue", capsize=4)
    axes[1].set_ylim(0, 100)
    axes[1].set_xlabel("logs in pile")
    axes[1].set_title("success by pile size")
    h = summary["logs_grasped_histogram"]
    axes[2].bar(list(h), list(h.values()), color="tab:orange")
    axes[2].set_xlabel("logs grasped (successful grasps)")
    axes[2].set_ylabel("grasps")
    axes[2].set_title("logs grasped")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    p = out / "success.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(6, 6))
    ok = [r for r in records if r["success"]]
    bad = [r for r in records if not r["success"]]
    if ok:
        xy = np.array([r["target_xy"] for r in ok])
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=[r["return"] for r in ok], cmap="viridis", s=14)
        fig.colorbar(sc, ax=ax, label="episode return")
    if bad:
        xy = np.array([r["target_xy"] for r in bad])
        ax.scatter(xy[:, 0], xy[:, 1], marker="x", c="red", s=28, label="failure")
        ax.legend(loc="upper right")
    ax.plot([0], [0], "k+", ms=12)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (forwarder forward)")
    ax.set_ylabel("y [m]")
    ax.set_title("target locations, coloured by return")
    fig.tight_layout()
    p = out / "targets.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def read_records(path: Path) -> list[dict]:
    """Episode records of a (possibly interrupted) ``episodes.jsonl``; a torn last line is
    skipped (that episode runs again on resume)."""
    records: list[dict] = []
    path = Path(path)
    if not path.exists():
        return records
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(rec, dict) or not set(EPISODE_KEYS) <= set(rec):
            raise InvalidInput(f"{path}:{n} is not a craneassist episode record")
        records.append(rec)
    return records
