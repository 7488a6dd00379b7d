"""What a finished run reports: its evaluation records, the learning-efficiency table and the
training-curve figure.

Every stage evaluation of a run is a line of ``RUN/evals.jsonl`` (stage, env steps,
wall-clock [s], success at the run's difficulty, ...). :func:`efficiency_table` is
``craneassist train --report``: for each run, the env steps and minutes to the first
evaluation at 50, 80, 90 and 95 % success; :func:`plot_curves` (``--curve``) draws success
against env steps and against wall-clock.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput

#: the success levels of the learning-efficiency table
LEVELS = (0.5, 0.8, 0.9, 0.95)


def read_evals(run_dir: Path) -> list[dict]:
    """The evaluation records of a run's ``evals.jsonl``."""
    path = Path(run_dir) / "evals.jsonl"
    if not path.exists():
        raise InvalidInput(f"no evals.jsonl in {run_dir}")
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def first_reaching(evals: list[dict], levels=LEVELS) -> dict:
    """Env steps and wall-clock of the first evaluation at or above each success level
    (``None``: not reached), from the records of ``evals.jsonl``: the learning-efficiency table."""
    out = {}
    ordered = sorted(evals, key=lambda e: e["env_steps"])
    for level in levels:
        hit = next((e for e in ordered if e["success"] >= level), None)
        out[level] = (
            None
            if hit is None
            else {"env_steps": hit["env_steps"], "wall_s": hit["wall_s"], "stage": hit["stage"]}
        )
    return out


def chained_evals(run_dirs: list[Path]) -> list[dict]:
    """The records of runs each resumed from the one before (``--report A+B``): a later run's
    env steps and wall-clock counted on from the end of the runs before it."""
    out: list[dict] = []
    steps0 = wall0 = 0.0
    for run_dir in run_dirs:
        evals = read_evals(run_dir)
        if not evals:
            raise InvalidInput(f"no evaluation records in {run_dir}/evals.jsonl")
        out += [
            {**e, "env_steps": int(steps0 + e["env_steps"]), "wall_s": wall0 + e["wall_s"]}
            for e in evals
        ]
        steps0, wall0 = out[-1]["env_steps"], max(e["wall_s"] for e in out)
    return out


def efficiency_table(runs: list[str]) -> list[str]:
    """The learning-efficiency table of finished runs as Markdown lines; ``"A+B"`` is run B
    resumed from run A, counted on from A's end."""
    lines = [
        "| run | max success | " + " | ".join(f"to {int(100 * lv)} %" for lv in LEVELS) + " |",
        "|---|---|" + "---|" * len(LEVELS),
    ]
    for run_dir in runs:
        evals = chained_evals([Path(x) for x in run_dir.split("+")])
        cells = []
        for hit in first_reaching(evals).values():
            cells.append(
                "not reached"
                if hit is None
                else f"{hit['env_steps']:,} steps, {hit['wall_s'] / 60:.0f} min ({hit['stage']})"
            )
        best = max(e["success"] for e in evals)
        lines.append(f"| {run_dir} | {best:.1%} | " + " | ".join(cells) + " |")
    return lines


def plot_curves(runs: list[str], path: Path) -> Path:
    """``path`` (PNG): each run's evaluation success against env steps and against
    wall-clock [min], the levels of the learning-efficiency table dotted; ``"A+B"`` as in
    :func:`efficiency_table`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for run_dir in runs:
        evals = sorted(
            chained_evals([Path(x) for x in run_dir.split("+")]), key=lambda e: e["env_steps"]
        )
        label = Path(run_dir.split("+")[-1]).name
        ys = [100 * e["success"] for e in evals]
        axes[0].plot([e["env_steps"] for e in evals], ys, "o-", ms=3, label=label)
        axes[1].plot([e["wall_s"] / 60 for e in evals], ys, "o-", ms=3, label=label)
    for ax, xlabel in zip(axes, ("env steps", "wall-clock [min]")):
        for lv in LEVELS:
            ax.axhline(100 * lv, color="grey", lw=0.6, ls=":")
        ax.set_xlabel(xlabel)
        ax.set_ylim(0, 100)
    axes[0].set_ylabel("success at the run's difficulty [%]")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_reports(out: Path, progress: list[Path] | None = None) -> list[Path]:
    """A run's ``training.png`` (:func:`plot_training`, PPO logs ``progress``), ``curve.png``
    (:func:`plot_curves`) and ``efficiency.md`` (:func:`efficiency_table`)."""
    out = Path(out)
    table = out / "efficiency.md"
    table.write_text("\n".join(efficiency_table([str(out)])) + "\n")
    return [plot_training(out, progress), plot_curves([str(out)], out / "curve.png"), table]


def _progress_rows(files: list[Path]) -> list[dict]:
    import csv

    rows: list[dict] = []
    for path in files:
        with Path(path).open() as f:
            rows += list(csv.DictReader(f))
    return sorted(rows, key=lambda r: float(r.get("time/total_timesteps") or 0))


def plot_training(out: Path, progress: list[Path] | None = None) -> Path:
    """``out/training.png``: evaluation success vs env steps, and the PPO reward and lesson
    from the SB3 logs ``progress`` (default ``out/logs/progress.csv`` where it exists)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    evals = (
        [json.loads(x) for x in (out / "evals.jsonl").read_text().splitlines()]
        if (out / "evals.jsonl").exists()
        else []
    )
    if progress is None:
        progress = [p for p in [out / "logs" / "progress.csv"] if p.exists()]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    if evals:
        axes[0].plot([e["env_steps"] for e in evals], [100 * e["success"] for e in evals], "o-")
        for e in evals:
            axes[0].annotate(e["stage"], (e["env_steps"], 100 * e["success"]), fontsize=7)
    axes[0].set_xlabel("env steps")
    axes[0].set_ylabel("success at d=1 [%]")
    axes[0].set_ylim(0, 100)
    axes[0].set_title("evaluation")
    if progress:
        rows = _progress_rows(progress)
        xs = [float(r["time/total_timesteps"]) for r in rows if r.get("rollout/ep_rew_mean")]
        ys = [float(r["rollout/ep_rew_mean"]) for r in rows if r.get("rollout/ep_rew_mean")]
        if ys:
            axes[1].plot(xs, ys, alpha=0.4, label="reward")
            k = max(1, len(ys) // 20)
            sm = np.convolve(ys, np.ones(k) / k, mode="valid")
            axes[1].plot(xs[k - 1 :], sm, label="smoothed")
        ls = [
            (float(r["time/total_timesteps"]), float(r["curriculum/lesson"]))
            for r in rows
            if r.get("curriculum/lesson")
        ]
        if ls:
            ax2 = axes[1].twinx()
            ax2.step(*zip(*ls), "k--", where="post", label="lesson")
            ax2.set_ylabel("lesson")
        axes[1].legend(loc="lower right")
    axes[1].set_xlabel("PPO steps")
    axes[1].set_ylabel("episode reward")
    axes[1].set_title("PPO")
    fig.tight_layout()
    path = out / "training.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
