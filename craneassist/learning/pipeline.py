"""One training run, stage after stage, from one seed: :func:`train`.

1. **Behaviour cloning** from ``bc_demos`` teacher episodes (or the stored ``bc_data``): the
   network regresses the teacher's actions and its value head the demonstrations' discounted
   returns (so PPO does not start with a random critic that washes the cloned behaviour out).
2. **DAgger** (``dagger`` rounds): the learner drives, the teacher labels the states it
   visits, the data grow and the network is refitted; this fixes plain cloning's drift.
3. **PPO** (``ppo_steps``) with the paper's hyperparameters and curriculum, from the cloned
   network with a small action noise, or from a checkpoint (``--resume``); with
   ``ppo_critic_steps`` / ``ppo_bc_weight`` its updates start critic-only and keep a decaying
   cloning term (:mod:`craneassist.learning.anchor`).

A ``staged`` run (the recipe) runs the same stages through
:mod:`craneassist.learning.recipe`, each in its own folder, and goes on after an
interruption; the pieces it shares with :func:`train` are here (:func:`warm_start_plan`,
:func:`teacher_demonstrations`, :func:`label_data`, :func:`dagger_round`).

Every stage writes a checkpoint (``bc.zip``, ``dagger_K.zip``, ``ppo_N.zip``,
``lesson_K.zip``, ``best.zip``, ``last.zip``) with the observation layout recorded inside,
an evaluation line in ``evals.jsonl`` (env steps, wall-clock, success) and the training
curve ``training.png``; ``train.log`` keeps the run's messages.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig, env_config, n_workers

log = logging.getLogger(__name__)


class Run:
    """Bookkeeping of one training run: the clock, env steps, evaluations, ``train.log``."""

    def __init__(self, out: Path, cfg: TrainConfig, env_steps: int = 0, wall_s: float = 0.0):
        self.out = Path(out)
        self.cfg = cfg
        self.t0 = time.perf_counter() - float(wall_s)  # a resumed run's clock goes on
        self.env_steps = int(env_steps)
        self.evals_path = self.out / "evals.jsonl"
        self.teacher_success: float | None = None  # of the last teacher episodes run
        # of the last DAgger round's (or value warm-up's) episodes
        self.round_success: float | None = None
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=1))

    @property
    def wall_s(self) -> float:
        """The run's wall-clock so far [s]."""
        return time.perf_counter() - self.t0

    def log(self, msg: str) -> None:
        """Log ``msg`` and append it to ``train.log`` with the run's wall-clock [s]."""
        line = f"[{self.wall_s:8.1f} s] {msg}"
        log.info("%s", line)
        with (self.out / "train.log").open("a") as f:
            f.write(line + "\n")

    def record_eval(self, stage: str, summary: dict, checkpoint: Path) -> None:
        """Append a stage evaluation (its summary) to ``evals.jsonl``."""
        rec = {
            "stage": stage,
            "env_steps": self.env_steps,
            "wall_s": round(self.wall_s, 1),
            "success": summary["success_rate"],
            "mean_return": summary["mean_return"],
            "by_size": {k: v["success_rate"] for k, v in summary["by_pile_size"].items()},
            "checkpoint": _relative(checkpoint, self.out),
        }
        with self.evals_path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        self.log(f"eval {stage}: success {rec['success']:.1%} at {self.env_steps} env steps")


def _relative(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` where it lies inside it, else its name."""
    try:
        return str(Path(path).resolve().relative_to(Path(root).resolve()))
    except ValueError:
        return Path(path).name


def check_run(cfg: TrainConfig, out: Path, resume: Path | None) -> dict:
    """Refuse what the settings allow alone but not with this ``out`` and ``resume``, before
    any work: returns the record of the teacher (built here, so a bad one fails now)."""
    from craneassist.learning.demonstrations import teacher_name

    if resume is not None and not Path(resume).is_file():
        raise InvalidInput(f"--resume checkpoint not found: {resume}")
    if resume is None and not cfg.staged:
        for name, cloning in (
            ("resume_log_std", "post_bc_log_std"),
            ("resume_learning_rate", "post_bc_learning_rate"),
        ):
            if getattr(cfg, name) is not None:
                raise InvalidInput(
                    f"{name} applies to --resume CHECKPOINT only (cloning sets {cloning})"
                )
        if cfg.resume_value_warmup > 0:
            raise InvalidInput("resume_value_warmup applies to --resume CHECKPOINT only")
    for name in ("train_piles", "final_eval_episodes"):
        if getattr(cfg, name) > 0 and not cfg.staged:
            raise InvalidInput(f"{name} is a stage of a staged run: it needs staged=true")
    if cfg.staged and resume is not None:
        raise InvalidInput(
            "a staged run goes on by itself: run the same command on the same --out again "
            "(no --resume)"
        )
    if cfg.ppo_bc_weight > 0 and not cfg.clones:
        raise InvalidInput(
            "ppo_bc_weight adds the cloning loss on the run's demonstrations: "
            "it needs bc_demos or bc_data"
        )
    taught = {"teacher": teacher_name(cfg.expert, cfg.expert_config)}
    if cfg.teacher_ensemble:
        from craneassist.policies.ppo import PPOPolicy
        from craneassist.sim.env import observation_layout

        if resume is not None or not cfg.clones:
            raise InvalidInput(
                "teacher_ensemble labels the cloning and DAgger states: it needs "
                "bc_data or bc_demos, and no --resume"
            )
        for p in cfg.teacher_ensemble:  # a missing file or another layout is refused here
            PPOPolicy.from_checkpoint(p, expect_layout=observation_layout(env_config(cfg).obs))
        taught["teacher"] = f"ensemble of {len(cfg.teacher_ensemble)}: " + ", ".join(
            Path(p).name for p in cfg.teacher_ensemble
        )  # the files' names, not this machine's paths
    own = (Path(out) / "demonstrations.npz").resolve()
    if cfg.bc_data and cfg.dagger > 0 and Path(cfg.bc_data).resolve() == own:
        raise InvalidInput(
            f"bc_data {cfg.bc_data} is this run's own demonstrations.npz, which DAgger rewrites "
            "with the aggregate: copy it elsewhere or pick another --out"
        )
    return taught


def train(cfg: TrainConfig, out: Path, resume: Path | None = None, command: str = "") -> Path:
    """Run the stages ``cfg`` asks for into folder ``out`` (PPO from checkpoint ``resume`` if
    given); returns the path of the best checkpoint (``out/best.zip``, the best stage
    evaluation's). A ``staged`` run is :func:`craneassist.learning.recipe.run_staged`'s
    (``command``, the command line, is recorded in its final checkpoint) and returns its final
    checkpoint."""
    import torch

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(1)
    from craneassist.learning.callbacks import evaluate_success
    from craneassist.learning.checkpoint import grip_gain, init_weights, keep_best, save_checkpoint
    from craneassist.learning.ppo import build_model, learn, resume_model, training_envs
    from craneassist.learning.report import plot_training

    out = Path(out)
    taught = check_run(cfg, out, resume)
    if cfg.staged:
        from craneassist.learning.recipe import run_staged

        return run_staged(cfg, out, taught, command)
    run = Run(out, cfg)
    workers = n_workers(cfg)
    best = {"success": -1.0, "path": out / "best.zip"}

    def consider(stage: str, path: Path) -> None:
        s = evaluate_success(path, cfg, workers)
        run.record_eval(stage, s, path)
        if s["success_rate"] > best["success"]:
            best["success"] = s["success_rate"]
            keep_best(path, best["path"], stage, s["success_rate"])

    env, owns_processes = training_envs(cfg)
    try:
        if resume is not None:
            model = resume_model(resume, env, cfg, run, workers, run.log)
        else:
            model = build_model(cfg, env)
            if cfg.init_from:
                gain = grip_gain(init_weights(model, Path(cfg.init_from), cfg))
                run.log(f"weights from {cfg.init_from}")
                if gain != 1.0:  # the fits keep it only with bc_saturation (docs/training.md)
                    taught["init_grip_gain"] = gain
                    run.log(
                        f"the init's grip gain is {gain:g}"
                        + (
                            ""
                            if cfg.bc_saturation
                            else "; without bc_saturation the fits pull its grip back toward +-1"
                        )
                    )
        demos = None
        if cfg.clones and resume is None:
            demos = _clone_and_dagger(model, cfg, out, run, workers, taught, consider)
        elif cfg.ppo_bc_weight > 0:  # --resume: the cloning term draws from bc_data
            from craneassist.learning.demonstrations import load_demonstrations

            demos = load_demonstrations(Path(cfg.bc_data))[0]
            label_data(demos, cfg, env_config(cfg).tip_speed)
        if cfg.ppo_steps > 0:
            learn(model, cfg, out, run, consider, run.log, resumed=resume is not None, demos=demos)
    finally:
        if owns_processes:
            env.close()
    last = save_checkpoint(model, out / "last.zip", cfg)
    if cfg.ppo_steps > 0 or not best["path"].exists():
        consider("final", last)
    plot_training(out)
    run.log(f"best checkpoint {best['path']} (success {best['success']:.1%})")
    return best["path"]


def warm_start_plan(cfg: TrainConfig) -> tuple[list[int], list[tuple[list[int], list[bool]]]]:
    """The reset seeds of the ``bc_demos`` teacher episodes, and of each DAgger round's
    episodes with whether the teacher (or the ensemble) drives each: all drawn from ``seed``,
    in this order, so a run resumed at round k gets the rounds an uninterrupted one does."""
    rng = np.random.default_rng(cfg.seed)
    demo_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, cfg.bc_demos)]
    rounds = []
    for k in range(cfg.dagger):
        seeds = [int(s) for s in rng.integers(0, 2**31 - 1, cfg.dagger_episodes)]
        drives = [bool(x) for x in rng.random(cfg.dagger_episodes) < cfg.dagger_beta ** (k + 1)]
        if cfg.teacher_ensemble:  # the ensemble drives a share, the learner the rest
            n = round(cfg.ensemble_drives * cfg.dagger_episodes)
            drives = (
                [bool(i < n) for i in rng.permutation(cfg.dagger_episodes)]
                if n
                else [False] * len(seeds)
            )
        rounds.append((seeds, drives))
    return demo_seeds, rounds


def label_data(data: dict, cfg: TrainConfig, tip_speed: float) -> None:
    """Label the stored states with the run's teacher (:func:`~.demonstrations.relabel`, which
    also records the servo's phases for ``bc_balance``), or with ``teacher_ensemble``."""
    from craneassist.learning.demonstrations import ensemble_labels, relabel

    relabel(data, cfg.expert, tip_speed, cfg.expert_config)
    if cfg.teacher_ensemble:
        data["action"] = ensemble_labels(cfg.teacher_ensemble, data)


def teacher_demonstrations(
    cfg: TrainConfig, seeds: list[int], own: Path, run: Run, workers: int
) -> dict:
    """The cloning data: ``bc_data`` (copied to ``own``) or the teacher's episodes on
    ``seeds`` (the successful ones, written to ``own``); their env steps are added to
    ``run.env_steps``. Returns the arrays (as stored; :func:`label_data` labels them)."""
    from craneassist.learning.demonstrations import (
        load_demonstrations,
        rollouts,
        save_demonstrations,
        stack,
    )

    if cfg.bc_data:
        data, steps = load_demonstrations(Path(cfg.bc_data))
        run.env_steps += steps
        run.log(f"{len(data['action'])} demonstrated states from {cfg.bc_data} ({steps} env steps)")
        if Path(cfg.bc_data).resolve() != own.resolve():
            save_demonstrations(own, data, run.env_steps)
        return data
    eps = rollouts(
        env_config(cfg),
        seeds,
        cfg.difficulty,
        cfg.ppo.gamma,
        workers,
        desc="expert demos",
        expert=cfg.expert,
        expert_config=cfg.expert_config,
    )
    run.env_steps += sum(e["steps"] for e in eps)
    ok = sum(e["success"] for e in eps)
    run.log(f"{len(eps)} expert demos, {ok} successful, {run.env_steps} steps")
    run.teacher_success = ok / max(len(eps), 1)
    data = stack([e for e in eps if e["success"]] or eps)
    save_demonstrations(own, data, run.env_steps)
    return data


def dagger_round(
    model,
    cfg: TrainConfig,
    k: int,
    plan: tuple[list[int], list[bool]],
    learner: Path,
    data: dict,
    own: Path,
    run: Run,
    workers: int,
) -> dict:
    """DAgger round ``k`` (0-based): checkpoint ``learner`` drives the ``plan``'s episodes
    (the teacher or the ensemble those marked), the teacher labels them, they join ``data``
    (written to ``own``) and ``model`` is refitted; returns the aggregate."""
    from craneassist.learning.demonstrations import rollouts, save_demonstrations, stack
    from craneassist.learning.imitation import clone_with

    seeds, drives = plan
    ecfg = env_config(cfg)
    new = rollouts(
        ecfg,
        seeds,
        cfg.difficulty,
        cfg.ppo.gamma,
        workers,
        str(learner),
        desc=f"dagger {k + 1}",
        expert_drives=drives,
        expert=cfg.expert,
        expert_config=cfg.expert_config,
        driver="+".join(cfg.teacher_ensemble) if cfg.ensemble_drives > 0 else "",
    )
    run.env_steps += sum(e["steps"] for e in new)
    run.round_success = sum(e["success"] for e in new) / max(len(new), 1)
    fresh = stack(new)
    label_data(fresh, cfg, ecfg.tip_speed)  # labelled by this teacher already: adds the phases
    data = stack([data, fresh])
    save_demonstrations(own, data, run.env_steps)
    clone_with(model, data, cfg, cfg.seed + k + 1, cfg.dagger_epochs or cfg.bc_epochs, run.log)
    return data


def _clone_and_dagger(
    model, cfg: TrainConfig, out: Path, run: Run, workers: int, taught: dict, consider
) -> dict:
    """Stages 1 and 2: cloning and DAgger (``demonstrations.npz`` keeps the data so far after
    every round); returns the data."""
    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.imitation import clone_with

    ecfg = env_config(cfg)
    own = out / "demonstrations.npz"
    demo_seeds, rounds = warm_start_plan(cfg)
    data = teacher_demonstrations(cfg, demo_seeds, own, run, workers)
    label_data(data, cfg, ecfg.tip_speed)
    if cfg.teacher_ensemble:
        run.log(
            f"{len(data['action'])} states labelled by the ensemble of {len(cfg.teacher_ensemble)}"
        )
    clone_with(model, data, cfg, cfg.seed, cfg.bc_epochs, run.log)
    where = f"{out.parent.name}/{out.name}"
    path = save_checkpoint(model, out / "bc.zip", cfg, {**taught, "stage": f"bc ({where})"})
    consider("bc", path)
    for k, plan in enumerate(rounds):
        data = dagger_round(model, cfg, k, plan, path, data, own, run, workers)
        path = save_checkpoint(
            model,
            out / f"dagger_{k + 1}.zip",
            cfg,
            {**taught, "stage": f"dagger {k + 1} ({where})"},
        )
        consider(f"dagger {k + 1}", path)
    return data
