"""One training run, stage after stage, from one seed: :func:`train`.

1. **Behaviour cloning** from ``bc_demos`` teacher episodes (or the stored ``bc_data``): the
   network regresses the teacher's actions and its value head the demonstrations' discounted
   returns (so PPO does not start with a random critic that washes the cloned behaviour out).
2. **DAgger** (``dagger`` rounds): the learner drives, the teacher labels the states it
   visits, the data grow and the network is refitted; this fixes plain cloning's drift.
3. **PPO** (``ppo_steps``) with the paper's hyperparameters and curriculum, from the cloned
   network with a small action noise, or from a checkpoint (``--resume``).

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

    def __init__(self, out: Path, cfg: TrainConfig):
        self.out = Path(out)
        self.cfg = cfg
        self.t0 = time.perf_counter()
        self.env_steps = 0
        self.evals_path = self.out / "evals.jsonl"
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=1))

    def log(self, msg: str) -> None:
        """Log ``msg`` and append it to ``train.log`` with the run's wall-clock [s]."""
        line = f"[{time.perf_counter() - self.t0:8.1f} s] {msg}"
        log.info("%s", line)
        with (self.out / "train.log").open("a") as f:
            f.write(line + "\n")

    def record_eval(self, stage: str, summary: dict, checkpoint: Path) -> None:
        """Append a stage evaluation (its summary) to ``evals.jsonl``."""
        rec = {
            "stage": stage,
            "env_steps": self.env_steps,
            "wall_s": round(time.perf_counter() - self.t0, 1),
            "success": summary["success_rate"],
            "mean_return": summary["mean_return"],
            "by_size": {k: v["success_rate"] for k, v in summary["by_pile_size"].items()},
            "checkpoint": checkpoint.name,
        }
        with self.evals_path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        self.log(f"eval {stage}: success {rec['success']:.1%} at {self.env_steps} env steps")


def check_run(cfg: TrainConfig, out: Path, resume: Path | None) -> dict:
    """Refuse what the settings allow alone but not with this ``out`` and ``resume``, before
    any work: returns the record of the teacher (built here, so a bad one fails now)."""
    from craneassist.learning.demonstrations import teacher_name

    if resume is not None and not Path(resume).is_file():
        raise InvalidInput(f"--resume checkpoint not found: {resume}")
    if resume is None:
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


def train(cfg: TrainConfig, out: Path, resume: Path | None = None) -> Path:
    """Run the stages ``cfg`` asks for into folder ``out`` (PPO from checkpoint ``resume`` if
    given); returns the path of the best checkpoint (``out/best.zip``, the best stage
    evaluation's)."""
    import torch

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(1)
    from craneassist.learning.callbacks import evaluate_success
    from craneassist.learning.checkpoint import grip_gain, init_weights, keep_best, save_checkpoint
    from craneassist.learning.ppo import build_model, learn, resume_model, training_envs
    from craneassist.learning.report import plot_training

    out = Path(out)
    taught = check_run(cfg, out, resume)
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
        if cfg.clones and resume is None:
            _clone_and_dagger(model, cfg, out, run, workers, taught, consider)
        if cfg.ppo_steps > 0:
            learn(model, cfg, out, run, consider, run.log, resumed=resume is not None)
    finally:
        if owns_processes:
            env.close()
    last = save_checkpoint(model, out / "last.zip", cfg)
    if cfg.ppo_steps > 0 or not best["path"].exists():
        consider("final", last)
    plot_training(out)
    run.log(f"best checkpoint {best['path']} (success {best['success']:.1%})")
    return best["path"]


def _clone_and_dagger(
    model, cfg: TrainConfig, out: Path, run: Run, workers: int, taught: dict, consider
) -> None:
    """Stages 1 and 2: cloning and DAgger (``demonstrations.npz`` keeps the data so far after
    every round)."""
    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.demonstrations import (
        ensemble_labels,
        load_demonstrations,
        relabel,
        rollouts,
        save_demonstrations,
        stack,
    )
    from craneassist.learning.imitation import clone_with

    ecfg = env_config(cfg)
    own = out / "demonstrations.npz"
    rng = np.random.default_rng(cfg.seed)
    seeds = [int(s) for s in rng.integers(0, 2**31 - 1, cfg.bc_demos)]
    if cfg.bc_data:
        data, steps = load_demonstrations(Path(cfg.bc_data))
        run.env_steps += steps
        run.log(f"{len(data['action'])} demonstrated states from {cfg.bc_data} ({steps} env steps)")
        if Path(cfg.bc_data).resolve() != own.resolve():
            save_demonstrations(own, data, run.env_steps)
    else:
        eps = rollouts(
            ecfg,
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
        data = stack([e for e in eps if e["success"]] or eps)
        save_demonstrations(own, data, run.env_steps)

    def label(d: dict) -> None:
        # the servo's phases stay (bc_balance); the labels are the ensemble's where it teaches
        relabel(d, cfg.expert, ecfg.tip_speed, cfg.expert_config)
        if cfg.teacher_ensemble:
            d["action"] = ensemble_labels(cfg.teacher_ensemble, d)

    label(data)
    if cfg.teacher_ensemble:
        run.log(
            f"{len(data['action'])} states labelled by the ensemble of {len(cfg.teacher_ensemble)}"
        )
    clone_with(model, data, cfg, cfg.seed, cfg.bc_epochs, run.log)
    where = f"{out.parent.name}/{out.name}"
    path = save_checkpoint(model, out / "bc.zip", cfg, {**taught, "stage": f"bc ({where})"})
    consider("bc", path)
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
        new = rollouts(
            ecfg,
            seeds,
            cfg.difficulty,
            cfg.ppo.gamma,
            workers,
            str(path),
            desc=f"dagger {k + 1}",
            expert_drives=drives,
            expert=cfg.expert,
            expert_config=cfg.expert_config,
            driver="+".join(cfg.teacher_ensemble) if cfg.ensemble_drives > 0 else "",
        )
        run.env_steps += sum(e["steps"] for e in new)
        fresh = stack(new)
        label(fresh)  # labelled by this teacher already: this adds the phases
        data = stack([data, fresh])
        save_demonstrations(own, data, run.env_steps)
        clone_with(model, data, cfg, cfg.seed + k + 1, cfg.dagger_epochs or cfg.bc_epochs, run.log)
        path = save_checkpoint(
            model,
            out / f"dagger_{k + 1}.zip",
            cfg,
            {**taught, "stage": f"dagger {k + 1} ({where})"},
        )
        consider(f"dagger {k + 1}", path)
