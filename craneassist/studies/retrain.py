"""``craneassist study retrain``: retrain with observation variants; lessons passed per variant.

The paper (sec. 3, table "obs_ablation"): PPO from scratch with the curriculum, 20 M steps,
5 seeds per variant (+target angle, +joint angles, -depth, -greyscale, -cameras +target
angle); the score is the number of lessons passed, repeated passes of the final lesson
included.

Each (variant, seed) is one ``craneassist train`` run (PPO only, curriculum from d = 0) in
``OUT/VARIANT/seed_S/``; a finished run is recorded in ``runs.jsonl`` and skipped by
``--resume`` (an unfinished one starts again). Lessons passed are counted from the run's
``curriculum.json`` (:func:`lessons_passed`). Writes ``retrain.json``, ``retrain.md`` (the
table) and ``retrain.png``.

Budgets: the default (``--steps 10000``, 2 envs, an evaluation of 4 episodes every 2,000
steps, window 2) is a smoke budget for a 2-core machine; ``--paper`` is the paper's
(20 M steps, 8 envs, 20 episodes every 50,000 steps, window 10, threshold 21).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.studies.runner import ResultLog, check_settings, map_tasks

VARIANTS: tuple[str, ...] = (
    "",
    "+target_angle",
    "+joint_angles",
    "-depth",
    "-grey",
    "-cameras+target_angle",
)
#: the paper's table: lessons passed in 20 M steps, mean (std) over 5 seeds
PAPER: dict[str, tuple[float, float]] = {
    "": (91.2, 39.7),
    "+target_angle": (18.6, 10.2),
    "+joint_angles": (10.4, 2.0),
    "-depth": (10.4, 6.0),
    "-grey": (47.0, 30.9),
    "-cameras+target_angle": (1.8, 3.6),
}
#: the small default budget (fits a 2-core machine); see the module docstring
SMALL = [
    "ppo.n_envs=2",
    "ppo.batch_size=400",
    "curriculum.eval_every=2000",
    "curriculum.eval_episodes=4",
    "curriculum.window=2",
    "eval_episodes=4",
]
PAPER_BUDGET = 20_000_000


def label(variant: str) -> str:
    return variant or "baseline"


def folder_name(variant: str) -> str:
    return label(variant).replace("+", "plus_").replace("-", "minus_")


def lessons_passed(log: list[dict], threshold: float, window: int, full_window: bool = True) -> int:
    """Lessons passed in a curriculum log (``CurriculumCallback.log``): replays the advance
    test on the evaluation rewards, counting every pass of the final lesson too (the
    callback stays at d = 1; here its window restarts after each counted pass)."""
    passed, hist, d_prev = 0, [], None
    for e in log:
        if d_prev is not None and e["difficulty"] != d_prev:
            hist = []
        d_prev = e["difficulty"]
        hist.append(float(e["reward"]))
        w = hist[-window:]
        if (len(w) >= window or not full_window) and float(np.mean(w)) > threshold:
            passed += 1
            hist = []
    return passed


class _TrainRun:
    """Task function: one training run. task = (key, variant, seed)."""

    def __init__(self, out: str, steps: int, overrides: list[str], workers: int):
        self.out, self.steps, self.overrides, self.workers = out, steps, overrides, workers

    def __call__(self, env, policy, task) -> dict:
        from craneassist.policies.train import TrainConfig, apply_overrides, train

        key, variant, seed = task
        cfg = apply_overrides(TrainConfig(), self.overrides)
        cfg = replace(
            cfg,
            obs_variant=variant,
            seed=int(seed),
            ppo_steps=self.steps,
            bc_demos=0,
            workers=self.workers,
        )
        run_dir = Path(self.out) / folder_name(variant) / f"seed_{seed}"
        t0 = time.perf_counter()
        train(cfg, run_dir)
        cur = cfg.curriculum
        log = (
            json.loads((run_dir / "curriculum.json").read_text())
            if (run_dir / "curriculum.json").exists()
            else []
        )
        evals = [json.loads(x) for x in (run_dir / "evals.jsonl").read_text().splitlines()]
        return {
            "key": key,
            "variant": variant,
            "seed": int(seed),
            "steps": self.steps,
            "lessons": lessons_passed(log, cur.threshold, cur.window, cur.full_window),
            "evaluations": len(log),
            "final_difficulty": log[-1]["difficulty"] if log else cur.start,
            "final_success": evals[-1]["success"] if evals else None,
            "wall_s": round(time.perf_counter() - t0, 1),
            "dir": str(run_dir),
        }


def table(runs: list[dict], variants: list[str]) -> list[dict]:
    rows = []
    for v in variants:
        ls = [r["lessons"] for r in runs if r["variant"] == v]
        rows.append(
            {
                "variant": label(v),
                "seeds": len(ls),
                "mean": float(np.mean(ls)),
                "std": float(np.std(ls)),
                "paper_mean": PAPER[v][0],
                "paper_std": PAPER[v][1],
            }
        )
    return rows


def markdown(rows: list[dict], steps: int) -> str:
    lines = [
        f"| # | case | lessons passed in {steps:,} steps, mean (std) | seeds | paper, 20 M steps |",
        "|---|---|---|---|---|",
    ]
    for i, r in enumerate(rows):
        lines.append(
            f"| {i} | {r['variant']} | {r['mean']:.1f} ({r['std']:.1f}) | {r['seeds']} | "
            f"{r['paper_mean']} ({r['paper_std']}) |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path, steps: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.bar(
        x - 0.2,
        [r["mean"] for r in rows],
        0.4,
        yerr=[r["std"] for r in rows],
        capsize=3,
        label=f"ours, {steps:,} steps",
    )
    ax.bar(
        x + 0.2,
        [r["paper_mean"] for r in rows],
        0.4,
        yerr=[r["paper_std"] for r in rows],
        capsize=3,
        alpha=0.5,
        label="paper, 20 M steps",
    )
    ax.set_xticks(x)
    ax.set_xticklabels([r["variant"] for r in rows], rotation=20, fontsize=8)
    ax.set_ylabel("lessons passed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(
    out: Path,
    variants: list[str] | None = None,
    seeds: int = 1,
    steps: int = 10_000,
    paper: bool = False,
    overrides: list[str] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train every (variant, seed) not yet finished; returns the summary in ``retrain.json``.

    Locally the runs go one after another, each using ``workers`` processes for its
    evaluations (and ``ppo.n_envs`` env processes); with ``ray_address`` each run is a Ray
    actor task, ``workers`` runs at a time (0: one per cluster CPU).
    """
    from craneassist.policies.train import TrainConfig, apply_overrides
    from craneassist.sim.config import ObservationConfig

    variants = list(VARIANTS if variants is None else variants)
    for v in variants:
        ObservationConfig.variant(v)
    if seeds < 1 or steps < 1:
        raise InvalidInput(f"--seeds and --steps must be >= 1, got {seeds}, {steps}")
    if paper:
        steps = PAPER_BUDGET
    pairs = ([] if paper else list(SMALL)) + list(overrides or [])
    apply_overrides(TrainConfig(), pairs)  # fail now on a bad --set, not after an hour
    out = Path(out)
    settings = {"study": "retrain", "variants": variants, "steps": steps, "overrides": pairs}
    check_settings(out, settings, resume)
    log = ResultLog(out / "runs.jsonl")
    done = log.start(resume)
    tasks = [(f"{label(v)}/{s}", v, s) for v in variants for s in range(seeds)]
    todo = [t for t in tasks if t[0] not in done]
    fn = _TrainRun(str(out), steps, pairs, 1 if ray_address else workers)
    if progress:
        print(
            f"retrain: {len(todo)} of {len(tasks)} runs to train, {steps:,} steps each", flush=True
        )
    for rec in map_tasks(fn, todo, None, None, workers if ray_address else 1, ray_address):
        log.append(rec)
        done[rec["key"]] = rec
        if progress:
            print(
                f"retrain: {rec['key']}: {rec['lessons']} lessons in {rec['wall_s']} s "
                f"({len(done)}/{len(tasks)})",
                flush=True,
            )
    runs = [done[t[0]] for t in tasks]
    rows = table(runs, variants)
    summary = {"rows": rows, "runs": runs, "settings": {**settings, "seeds": seeds}}
    (out / "retrain.json").write_text(json.dumps(summary, indent=1))
    (out / "retrain.md").write_text(markdown(rows, steps))
    plot(rows, out / "retrain.png", steps)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="craneassist study retrain", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--out", type=Path, default=Path("runs/retrain"))
    ap.add_argument(
        "--variants",
        default=None,
        help="comma-separated, 'baseline' for the paper's (default: all six)",
    )
    ap.add_argument("--seeds", type=int, default=1, help="seeds per variant (paper 5)")
    ap.add_argument("--steps", type=int, default=10_000, help="PPO steps per run (default 10,000)")
    ap.add_argument(
        "--paper", action="store_true", help="the paper's budget: 20 M steps, its curriculum"
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a training setting (as in craneassist train), repeatable",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="evaluation processes per run (Ray: runs at a time, 0 = all CPUs)",
    )
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--ray", default=None, metavar="ADDRESS")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    variants = None
    if a.variants:
        variants = ["" if v in ("baseline", "paper") else v for v in a.variants.split(",")]
    s = run(
        a.out,
        variants,
        a.seeds,
        a.steps,
        a.paper,
        a.set,
        a.workers,
        a.ray,
        a.resume,
        not a.no_progress,
    )
    print(markdown(s["rows"], s["settings"]["steps"]))
    print(f"wrote {a.out}/runs.jsonl, retrain.json, retrain.md, retrain.png")
    return 0
