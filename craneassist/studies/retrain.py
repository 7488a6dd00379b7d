"""Retrain the agent with each observation variant and count the curriculum lessons it
passes, as in the paper's ablation table.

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

``--method clone`` asks the same question of this project's own learner: each run clones the
servo expert (``--demos`` demonstrations, then ``--dagger`` DAgger rounds, see
``docs/training.md``) with the variant's observations, and the score is the success rate at
d = 1 of its last stage on held-out piles (the best stage is recorded too, but it is selected
on those same episodes). The teacher is the same for every variant, so the
table says which observations the learner needs to copy it, not how hard exploration is.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from craneassist.argtypes import nonnegative_int, positive_int
from craneassist.errors import InvalidInput
from craneassist.studies.runner import ResultLog, check_settings, map_tasks

log = logging.getLogger(__name__)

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
METHODS: tuple[str, ...] = ("ppo", "clone")
#: the default budget of ``--method clone`` (about 6 min per run on 2 cores)
CLONE_SMALL = [
    "bc_epochs=15",
    "dagger_episodes=60",
    "dagger_beta=0.3",
    "dagger_epochs=8",
    "eval_episodes=40",
]


def label(variant: str) -> str:
    """A variant's name in the table ("baseline" for the paper's observations)."""
    return variant or "baseline"


def folder_name(variant: str) -> str:
    """A variant's folder name (no + or -)."""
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

    def __init__(
        self,
        out: str,
        steps: int,
        overrides: list[str],
        workers: int,
        method: str = "ppo",
        demos: int = 0,
        dagger: int = 0,
    ):
        self.out, self.steps, self.overrides, self.workers = out, steps, overrides, workers
        self.method, self.demos, self.dagger = method, demos, dagger

    def __call__(self, env, policy, task) -> dict:
        from craneassist.learning.config import TrainConfig, apply_overrides
        from craneassist.learning.pipeline import train
        from craneassist.learning.report import read_evals

        key, variant, seed = task
        cfg = apply_overrides(TrainConfig(), self.overrides)
        clone = self.method == "clone"
        cfg = replace(cfg, obs_variant=variant, seed=int(seed), workers=self.workers)
        if clone:
            cfg = replace(cfg, ppo_steps=0, bc_demos=self.demos, bc_data="", dagger=self.dagger)
        else:
            cfg = replace(cfg, ppo_steps=self.steps, bc_demos=0)
        run_dir = Path(self.out) / folder_name(variant) / f"seed_{seed}"
        # an unfinished run starts again from nothing (its evals.jsonl would mix two attempts)
        shutil.rmtree(run_dir, ignore_errors=True)
        t0 = time.perf_counter()
        train(cfg, run_dir)
        cur = cfg.curriculum
        log = (
            json.loads((run_dir / "curriculum.json").read_text())
            if (run_dir / "curriculum.json").exists()
            else []
        )
        evals = read_evals(run_dir)
        best = max(evals, key=lambda e: e["success"]) if evals else None
        return {
            "key": key,
            "variant": variant,
            "seed": int(seed),
            "method": self.method,
            "steps": evals[-1]["env_steps"] if clone and evals else self.steps,
            "lessons": lessons_passed(log, cur.threshold, cur.window, cur.full_window),
            "evaluations": len(log),
            "final_difficulty": log[-1]["difficulty"] if log else cur.start,
            "final_success": evals[-1]["success"] if evals else None,
            "best_success": best["success"] if best else None,
            "best_stage": best["stage"] if best else None,
            "wall_s": round(time.perf_counter() - t0, 1),
            "dir": str(run_dir),
        }


def table(runs: list[dict], variants: list[str]) -> list[dict]:
    """One row per variant: lessons passed and the final stage's success rate (not the best
    stage's, which is selected on the same episodes), mean and std over seeds."""
    rows = []
    for v in variants:
        mine = [r for r in runs if r["variant"] == v]
        ls = [r["lessons"] for r in mine]
        ok = [100.0 * r["final_success"] for r in mine if r.get("final_success") is not None]
        rows.append(
            {
                "variant": label(v),
                "seeds": len(ls),
                "mean": float(np.mean(ls)),
                "std": float(np.std(ls)),
                "success_mean": float(np.mean(ok)) if ok else None,
                "success_std": float(np.std(ok)) if ok else None,
                "paper_mean": PAPER[v][0],
                "paper_std": PAPER[v][1],
            }
        )
    return rows


def markdown(rows: list[dict], steps: int, method: str = "ppo", difficulty: float = 1.0) -> str:
    if method == "clone":
        head = (
            f"| # | case | success at d = {difficulty:g} after cloning (last stage), % mean (std) "
            "| seeds | paper: lessons in 20 M steps |"
        )
    else:
        head = f"| # | case | lessons passed in {steps:,} steps, mean (std) | seeds | paper, 20 M steps |"
    lines = [head, "|---|---|---|---|---|"]
    for i, r in enumerate(rows):
        ours = (
            f"{r['success_mean']:.1f} ({r['success_std']:.1f})"
            if method == "clone"
            else f"{r['mean']:.1f} ({r['std']:.1f})"
        )
        lines.append(
            f"| {i} | {r['variant']} | {ours} | {r['seeds']} | {r['paper_mean']} ({r['paper_std']}) |"
        )
    return "\n".join(lines) + "\n"


def plot(
    rows: list[dict], path: Path, steps: int, method: str = "ppo", difficulty: float = 1.0
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 4))
    if method == "clone":
        ax.bar(
            x - 0.2,
            [r["success_mean"] or 0.0 for r in rows],
            0.4,
            yerr=[r["success_std"] or 0.0 for r in rows],
            capsize=3,
            color="tab:green",
            label=f"ours: success at d = {difficulty:g} after cloning [%]",
        )
        ax.set_ylim(0, 100)
        ax2 = ax.twinx()
        ax2.set_ylabel("paper: lessons passed")
        target = ax2
    else:
        ax.bar(
            x - 0.2,
            [r["mean"] for r in rows],
            0.4,
            yerr=[r["std"] for r in rows],
            capsize=3,
            label=f"ours, {steps:,} steps",
        )
        target = ax
    target.bar(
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
    ax.set_ylabel("success [%]" if method == "clone" else "lessons passed")
    if method == "clone":
        target.set_ylim(bottom=0)  # both axes start at 0 (the error bars would go below)
        ax.legend(
            *[
                sum(x, [])
                for x in zip(ax.get_legend_handles_labels(), target.get_legend_handles_labels())
            ],
            loc="upper center",
            fontsize=8,
        )
    else:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_study(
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
    method: str = "ppo",
    demos: int = 150,
    dagger: int = 2,
) -> dict:
    """Train every (variant, seed) not yet finished; returns the summary in ``retrain.json``.

    ``method`` "ppo" is the paper's study (PPO from scratch, lessons passed); "clone" clones
    the servo expert from ``demos`` demonstrations and ``dagger`` DAgger rounds per run
    (success rate at d = 1; ``steps`` is then unused).

    Locally the runs go one after another, each using ``workers`` processes for its
    evaluations (and ``ppo.n_envs`` env processes); with ``ray_address`` each run is a Ray
    actor task, ``workers`` runs at a time (0: one per cluster CPU).
    """
    from craneassist.learning.config import TrainConfig, apply_overrides
    from craneassist.sim.config import ObservationConfig

    variants = list(VARIANTS if variants is None else variants)
    for v in variants:
        ObservationConfig.variant(v)
    if method not in METHODS:
        raise InvalidInput(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if seeds < 1 or steps < 1:
        raise InvalidInput(f"--seeds and --steps must be >= 1, got {seeds}, {steps}")
    clone = method == "clone"
    if clone and (demos < 1 or dagger < 0):
        raise InvalidInput(f"--demos must be >= 1 and --dagger >= 0, got {demos}, {dagger}")
    if clone and paper:
        raise InvalidInput("--paper is the paper's PPO budget; it does not go with --method clone")
    if workers < 1 and not ray_address:
        raise InvalidInput(f"--workers must be >= 1 without --ray, got {workers}")
    if paper:
        steps = PAPER_BUDGET
    small = CLONE_SMALL if clone else SMALL
    pairs = ([] if paper else list(small)) + list(overrides or [])
    apply_overrides(TrainConfig(), pairs)  # fail now on a bad --set, not after an hour
    out = Path(out)
    settings = {"study": "retrain", "variants": variants, "steps": steps, "overrides": pairs}
    if clone:  # (a PPO run's settings stay as they were, so --resume of old runs still works)
        settings.update(method=method, demos=demos, dagger=dagger)
    check_settings(out, settings, resume)
    results = ResultLog(out / "runs.jsonl")
    done = results.start(resume)
    tasks = [(f"{label(v)}/{s}", v, s) for v in variants for s in range(seeds)]
    todo = [t for t in tasks if t[0] not in done]
    fn = _TrainRun(str(out), steps, pairs, 1 if ray_address else workers, method, demos, dagger)
    budget = f"{demos} demos + {dagger} DAgger rounds" if clone else f"{steps:,} steps"
    if progress:
        log.info("retrain: %d of %d runs to train, %s each", len(todo), len(tasks), budget)
    for rec in map_tasks(fn, todo, None, None, workers if ray_address else 1, ray_address):
        results.append(rec)
        done[rec["key"]] = rec
        if progress:
            score = (
                f"best success {rec['best_success']:.1%} ({rec['best_stage']})"
                if clone
                else f"{rec['lessons']} lessons"
            )
            log.info(
                "retrain: %s: %s in %s s (%d/%d)",
                rec["key"],
                score,
                rec["wall_s"],
                len(done),
                len(tasks),
            )
    runs = [done[t[0]] for t in tasks]
    rows = table(runs, variants)
    d = apply_overrides(TrainConfig(), pairs).difficulty
    summary = {
        "rows": rows,
        "runs": runs,
        "settings": {**settings, "seeds": seeds},
        "difficulty": d,
    }
    (out / "retrain.json").write_text(json.dumps(summary, indent=1))
    (out / "retrain.md").write_text(markdown(rows, steps, method, d))
    plot(rows, out / "retrain.png", steps, method, d)
    return summary


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist study retrain``."""
    parser.add_argument("--out", type=Path, default=Path("runs/retrain"), help="output folder")
    parser.add_argument(
        "--variants",
        default=None,
        help="comma-separated, 'baseline' for the paper's (default: all six)",
    )
    parser.add_argument("--seeds", type=positive_int, default=1, help="seeds per variant (paper 5)")
    parser.add_argument("--steps", type=positive_int, default=10_000, help="PPO steps per run")
    parser.add_argument(
        "--paper", action="store_true", help="the paper's budget: 20 M steps, its curriculum"
    )
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="ppo",
        help="ppo: the paper's (from scratch, lessons passed); clone: BC + DAgger from the "
        "servo expert (success at the training difficulty, d = 1 unless --set)",
    )
    parser.add_argument(
        "--demos", type=positive_int, default=150, help="clone: expert demonstrations"
    )
    parser.add_argument("--dagger", type=nonnegative_int, default=2, help="clone: DAgger rounds")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a training setting (as in craneassist train), repeatable",
    )
    parser.add_argument(
        "--workers",
        type=nonnegative_int,
        default=1,
        help="evaluation processes per run (Ray: runs at a time, 0 = all CPUs)",
    )
    parser.add_argument("--resume", action="store_true", help="skip the runs finished in --out")
    parser.add_argument(
        "--ray", default=None, metavar="ADDRESS", help="train the runs on a Ray cluster"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    """Train the runs and print the table."""
    variants = None
    if args.variants:
        variants = ["" if v in ("baseline", "paper") else v for v in args.variants.split(",")]
    s = run_study(
        args.out,
        variants,
        args.seeds,
        args.steps,
        args.paper,
        args.set,
        args.workers,
        args.ray,
        args.resume,
        not args.no_progress,
        args.method,
        args.demos,
        args.dagger,
    )
    print(markdown(s["rows"], s["settings"]["steps"], args.method, s["difficulty"]))
    print(f"wrote {args.out}/runs.jsonl, retrain.json, retrain.md, retrain.png")
    return 0
