"""A staged training run: every stage in its own folder, a stages record, and going on after an
interruption (``staged=true``; the recipe is ``configs/recipe.json``).

``craneassist train --config configs/recipe.json --out RUN`` runs, in order, the stages its
settings ask for:

=========  ===========  ===============================================================
stage      folder       what it does, what it leaves
=========  ===========  ===============================================================
piles      ``piles/``   ``train_piles`` training piles (``train.npz``), trained on after
demos      ``demos/``   ``bc_demos`` teacher episodes (``demonstrations.npz``)
bc         ``bc/``      behaviour cloning (``bc.zip``)
dagger K   ``dagger/``  DAgger round K (``dagger_K.zip``; the aggregate ``demonstrations.npz``)
critic     ``critic/``  PPO's start: the clone's own episodes refit its value head
                        (``resume_value_warmup``), action noise and learning rate for PPO
                        (``critic.zip``)
ppo        ``ppo/``     PPO with the paper's reward and curriculum (``ppo_N.zip``,
                        ``last.zip``, ``logs*/``), the updates changed as
                        :mod:`craneassist.learning.anchor` says
eval       ``eval/``    ``final_eval_episodes`` episodes of the final checkpoint
                        (``episodes.jsonl``, ``summary.json``, figures)
=========  ===========  ===============================================================

Every checkpoint is evaluated (``eval_episodes`` on ``eval_library`` at ``difficulty``; its
episodes and figures in the stage folder's ``eval*/``) and its line added to ``RUN/evals.jsonl``
(env steps and wall-clock since the run began). The final checkpoint is ``RUN/ppo.zip`` (the
last PPO checkpoint; ``RUN/clone.zip`` without PPO); it records the stages, the settings and
the command line. ``RUN/stages.json`` lists each finished stage: its env steps, wall-clock
[s], throughput, success at its end (its evaluation's, or for ``demos`` and ``critic`` that of
the episodes it ran) and checkpoint. ``RUN/training.png``, ``RUN/curve.png`` and
``RUN/efficiency.md`` are the run's curves and learning-efficiency table.

Running the same command again goes on after the last finished stage; PPO goes on from its last
stage checkpoint (``ppo/last.zip``, with the curriculum where it was), the steps after it are
run again. The settings must be the run's (``RUN/config.json``) except ``ppo_steps`` (a larger
budget goes on with PPO, then evaluates again) and ``workers``. Env steps count the episodes
training learns from (demonstrations, DAgger, the value warm-up, PPO), not the evaluations;
wall-clock counts every stage, the lost part of an interrupted one not.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig, env_config, n_workers
from craneassist.learning.pipeline import (
    Run,
    dagger_round,
    label_data,
    teacher_demonstrations,
    warm_start_plan,
)
from craneassist.learning.stages import (
    Stages,
    check_same_run,
    finish,
    jsonable,
    make_training_piles,
    mark,
    read_evals,
    write_evals,
)

log = logging.getLogger(__name__)

#: a PPO stage's record of its last stage checkpoint (steps and clock when it was written)
PPO_PROGRESS = "progress.json"


@dataclass
class Warm:
    """The warm start's result: its last checkpoint and, where PPO's cloning term needs them,
    the labelled data it ended with."""

    path: Path
    data: dict | None


def warm_start(
    cfg: TrainConfig, out: Path, run: Run, stages: Stages, taught: dict, workers: int, evaluate
) -> Warm:
    """Stages demos, bc and dagger 1..K (each skipped if finished); returns the warm start's
    last checkpoint and, where PPO will need it for its cloning term, the labelled data."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.demonstrations import load_demonstrations
    from craneassist.learning.imitation import clone_with
    from craneassist.learning.ppo import build_model
    from craneassist.sim.env import make_env

    ecfg = env_config(cfg)
    demo_seeds, rounds = warm_start_plan(cfg)
    demos = out / "demos" / "demonstrations.npz"
    aggregate = out / "dagger" / "demonstrations.npz"
    where = out.name
    names = ["bc", *(f"dagger {k + 1}" for k in range(len(rounds)))]
    files = [
        out / "bc" / "bc.zip",
        *(out / "dagger" / f"dagger_{k + 1}.zip" for k in range(len(rounds))),
    ]
    done = [i for i, name in enumerate(names) if stages.get(name) and files[i].exists()]
    first = (max(done) + 1) if done else 0  # the first fit still to do
    env = DummyVecEnv([lambda: make_env(ecfg)])

    def load_data(i: int) -> dict:
        """The labelled data fit ``i`` ended with (the demonstrations for bc, -1)."""
        if i < 0:
            data = load_demonstrations(demos)[0]
        else:
            data = load_demonstrations(aggregate if i > 0 else demos)[0]
            row = stages.get(names[i]) or {}
            n = int(row.get("states", len(data["action"])))
            data = {k: v[:n] for k, v in data.items()}  # a later round's states are dropped
        label_data(data, cfg, ecfg.tip_speed)
        return data

    if not (stages.get("demos") and demos.exists()):
        start = mark(run)
        demos.parent.mkdir(parents=True, exist_ok=True)
        got = teacher_demonstrations(cfg, demo_seeds, demos, run, workers)
        finish(
            stages,
            run,
            "demos",
            start,
            success=run.teacher_success,
            states=len(got["action"]),
            file="demos/demonstrations.npz",
        )
    if first == len(names):  # the warm start is done: PPO's cloning term may need its data
        data = load_data(first - 1) if cfg.ppo_bc_weight > 0 else None
        env.close()
        return Warm(files[-1], data)
    data = load_data(first - 1)
    path = files[first - 1] if first > 0 else files[0]
    model = PPO.load(path, env=env, device="cpu") if first > 0 else build_model(cfg, env)
    for i in range(first, len(names)):
        start = mark(run)
        if i == 0:
            clone_with(model, data, cfg, cfg.seed, cfg.bc_epochs, run.log)
        else:
            aggregate.parent.mkdir(parents=True, exist_ok=True)
            data = dagger_round(
                model, cfg, i - 1, rounds[i - 1], path, data, aggregate, run, workers
            )
        files[i].parent.mkdir(parents=True, exist_ok=True)
        path = save_checkpoint(model, files[i], cfg, {**taught, "stage": f"{names[i]} ({where})"})
        folder = files[i].parent / ("eval" if i == 0 else f"eval_{i}")
        summary, eval_s = evaluate(names[i], path, folder)
        extra = {} if i == 0 else {"episodes_success": run.round_success}
        finish(
            stages,
            run,
            names[i],
            start,
            success=summary["success_rate"],
            eval_s=eval_s,
            states=len(data["action"]),
            checkpoint=str(path.relative_to(out)),
            **extra,
        )
    env.close()
    return Warm(path, data if cfg.ppo_bc_weight > 0 else None)


def critic_stage(
    cfg: TrainConfig, out: Path, run: Run, stages: Stages, warm: Path, taught: dict, workers: int
) -> Path:
    """Stage critic: PPO's start from the warm start's checkpoint ``warm`` (the run's rollout
    sizes, ``resume_log_std``, ``resume_learning_rate``) with the value head refitted to the
    returns of ``resume_value_warmup`` of its own episodes; ``critic/critic.zip``."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.ppo import ppo_env, resume_model

    path = out / "critic" / "critic.zip"
    if stages.get("critic") and path.exists():
        return path
    start = mark(run)
    ecfg = env_config(cfg)
    env = DummyVecEnv([lambda: ppo_env(ecfg, cfg.asymmetric_critic)])
    try:
        model = resume_model(warm, env, cfg, run, workers, run.log)
    finally:
        env.close()
    save_checkpoint(model, path, cfg, {**taught, "stage": f"critic ({out.name})"})
    finish(
        stages,
        run,
        "critic",
        start,
        success=run.round_success,
        checkpoint=str(path.relative_to(out)),
    )
    return path


def _going_on(cfg: TrainConfig) -> TrainConfig:
    """Settings to load a PPO stage's own checkpoint with: its noise, rate and critic kept."""
    return replace(cfg, resume_log_std=None, resume_learning_rate=None, resume_value_warmup=0)


def ppo_stage(
    cfg: TrainConfig,
    out: Path,
    run: Run,
    stages: Stages,
    start_from: Path | None,
    data: dict | None,
    workers: int,
    evaluate,
) -> Path:
    """Stage ppo: PPO from ``start_from`` (a new network if None) or on from ``ppo/last.zip``
    until the model has ``ppo_steps`` PPO steps; returns the last stage checkpoint
    (``ppo/ppo_N.zip``)."""
    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.ppo import (
        CURRICULUM_STATE,
        build_model,
        learn,
        resume_model,
        training_envs,
    )

    folder = out / "ppo"
    last, progress = folder / "last.zip", folder / PPO_PROGRESS
    row = stages.get("ppo")
    if row and row["ppo_steps"] >= cfg.ppo_steps and (out / row["checkpoint"]).exists():
        return out / row["checkpoint"]
    folder.mkdir(parents=True, exist_ok=True)
    spent = {"eval_s": 0.0}  # in the stage evaluations [s]

    def timed(stage: str, path: Path, where: Path) -> None:
        spent["eval_s"] += evaluate(stage, path, where)[1]

    env, owns = training_envs(cfg)
    try:
        if last.exists() and progress.exists():
            prog = json.loads(progress.read_text())
            # what came after that checkpoint (a final evaluation, a cut-off PPO's later
            # stages) is of another network: the run goes on from the checkpoint
            keep = [
                e
                for e in read_evals(out)
                if e["env_steps"] <= prog["env_steps"] and e["stage"] != "final eval"
            ]
            write_evals(out, keep)
            run.env_steps = int(prog["env_steps"])
            run.t0 = time.perf_counter() - float(prog["wall_s"])
            model = resume_model(last, env, _going_on(cfg), run, workers, run.log)
            state_path = folder / CURRICULUM_STATE
            state = json.loads(state_path.read_text()) if state_path.exists() else None
            logs = f"logs_from_{model.num_timesteps}"
            stage_start = (int(prog["stage_env_steps0"]), float(prog["stage_wall0"]))
            spent["eval_s"] = float(prog.get("eval_s", 0.0))
            name, own = f"ppo {model.num_timesteps}", folder / f"ppo_{model.num_timesteps}.zip"
            if not any(e["stage"] == name for e in read_evals(out)):  # cut off in its evaluation
                timed(name, own if own.exists() else last, folder / "eval" / own.stem)
        else:
            stage_start, state, logs = mark(run), None, "logs"
            if start_from is None:
                model = build_model(cfg, env)
            else:
                critic = start_from.parent.name == "critic"
                model = resume_model(
                    start_from, env, _going_on(cfg) if critic else cfg, run, workers, run.log
                )

        def consider(stage: str, path: Path) -> None:
            prog = {
                "ppo_steps": int(model.num_timesteps),
                "env_steps": run.env_steps,
                "wall_s": run.wall_s,
                "stage_env_steps0": stage_start[0],
                "stage_wall0": stage_start[1],
                "eval_s": spent["eval_s"],
            }
            tmp = progress.with_name(progress.name + ".part")
            tmp.write_text(json.dumps(prog))
            os.replace(tmp, progress)
            timed(stage, path, folder / "eval" / path.stem)

        remaining = cfg.ppo_steps - int(model.num_timesteps)
        if remaining > 0:
            learn(
                model,
                cfg,
                folder,
                run,
                consider,
                run.log,
                resumed=True,
                demos=data,
                steps=remaining,
                start=0,
                curriculum_state=state,
                logs=logs,
                eval_every=max(cfg.ppo_steps // max(cfg.ppo_evals, 1), 1),
            )
        name, path = f"ppo {model.num_timesteps}", folder / f"ppo_{model.num_timesteps}.zip"
        if not (path.exists() and any(e["stage"] == name for e in read_evals(out))):
            save_checkpoint(model, path, cfg)  # the budget ended between two stage checkpoints
            shutil.copyfile(path, last)
            consider(name, path)
    finally:
        if owns:
            env.close()
    success = next(e["success"] for e in reversed(read_evals(out)) if e["stage"] == name)
    finish(
        stages,
        run,
        "ppo",
        stage_start,
        success=success,
        eval_s=round(spent["eval_s"], 1),
        ppo_steps=int(model.num_timesteps),
        checkpoint=str(path.relative_to(out)),
    )
    return path


def final_eval(
    cfg: TrainConfig, out: Path, run: Run, stages: Stages, policy: Path, copy_of: str, workers: int
) -> dict | None:
    """Stage eval: ``final_eval_episodes`` episodes of ``policy`` (the final checkpoint, a copy
    of the stage checkpoint ``copy_of``) at ``difficulty`` from ``final_eval_seed`` (on
    ``final_eval_library``'s piles, else fresh ones) into ``eval/``
    (:func:`craneassist.rollout.evaluate.evaluate`, which goes on where it stopped)."""
    from craneassist.rollout.evaluate import evaluate

    folder = out / "eval"
    if cfg.final_eval_episodes <= 0:
        return None
    row = stages.get("eval")
    if row and row.get("copy_of") == copy_of and (folder / "summary.json").exists():
        return row
    source = folder / "source.txt"  # which checkpoint the episodes there are of
    if folder.exists() and (not source.exists() or source.read_text() != copy_of):
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    source.write_text(copy_of)
    start = mark(run)
    summary = evaluate(
        str(policy),
        cfg.final_eval_episodes,
        cfg.final_eval_seed,
        folder,
        difficulty=cfg.difficulty,
        resume=True,
        workers=workers,
        env_kwargs={"config": env_config(cfg, library=None)},
        library=cfg.final_eval_library,
    )
    lines = (folder / "episodes.jsonl").read_text().splitlines()
    steps = sum(json.loads(x)["steps"] for x in lines if x.strip())
    row = finish(
        stages,
        run,
        "eval",
        start,
        success=summary["success_rate"],
        episodes=summary["episodes"],
        ci95=summary["ci95"],
        library=cfg.final_eval_library,
        seed=cfg.final_eval_seed,
        copy_of=copy_of,
        eval_env_steps=steps,
    )
    # the evaluation's own throughput (its steps are not training's)
    row["eval_env_steps_per_s"] = round(steps / row["wall_s"], 1) if row["wall_s"] > 0 else None
    stages.put(row)
    run.record_eval("final eval", summary, policy)
    return row


def run_staged(cfg: TrainConfig, out: Path, taught: dict, command: str = "") -> Path:
    """The staged run of ``cfg`` in ``out`` (see the module docstring), going on after its
    last finished stage; ``taught`` is the teacher's record
    (:func:`~craneassist.learning.pipeline.check_run`), ``command`` the command line, both
    recorded in the final checkpoint. Returns the final checkpoint."""
    from craneassist.learning.callbacks import evaluate_success
    from craneassist.learning.report import write_reports
    from craneassist.policies.ppo import replace_layout, require_layout

    out = Path(out)
    check_same_run(cfg, out)
    stages = Stages(out)
    steps0, wall0 = stages.totals()
    run = Run(out, cfg, env_steps=steps0, wall_s=wall0)
    if stages.rows:
        run.log(
            f"going on after stage {stages.rows[-1]['stage']} ({steps0} env steps, {wall0:.0f} s)"
        )
    workers = n_workers(cfg)
    work = cfg
    if cfg.train_piles > 0:
        lib = out / "piles" / "train.npz"
        if not (stages.get("piles") and lib.exists()):
            start = mark(run)
            make_training_piles(cfg.train_piles, cfg.train_piles_seed, lib, workers)
            finish(
                stages,
                run,
                "piles",
                start,
                success=None,
                piles=cfg.train_piles,
                file=str(lib.relative_to(out)),
            )
        work = replace(cfg, pile_library=str(lib))

    def evaluate(stage: str, path: Path, folder: Path) -> tuple[dict, float]:
        t = time.perf_counter()
        summary = evaluate_success(path, work, workers, folder)
        run.record_eval(stage, summary, path)
        return summary, round(time.perf_counter() - t, 1)

    warm = None
    if cfg.clones:
        warm = warm_start(work, out, run, stages, taught, workers, evaluate)
    final = out / ("clone.zip" if cfg.ppo_steps == 0 else "ppo.zip")
    if cfg.ppo_steps > 0:
        start_from = None if warm is None else warm.path
        if warm is not None and cfg.resume_value_warmup > 0:
            start_from = critic_stage(work, out, run, stages, warm.path, taught, workers)
        data = None if warm is None else warm.data
        source = ppo_stage(work, out, run, stages, start_from, data, workers, evaluate)
    elif warm is not None:
        source = warm.path
    else:
        raise InvalidInput(
            "nothing to train: a staged run needs bc_demos (or bc_data) or ppo_steps"
        )
    copy_of = str(source.relative_to(out))
    if not final.exists() or require_layout(final).get("copy_of") != copy_of:
        tmp = final.with_name(final.name + ".part")
        shutil.copyfile(source, tmp)
        replace_layout(tmp, {**require_layout(source), **taught, "copy_of": copy_of})
        os.replace(tmp, final)
    row = final_eval(cfg, out, run, stages, final, copy_of, workers)
    record = {
        **require_layout(final),
        **taught,
        "stage": f"{'ppo' if cfg.ppo_steps else 'clone'} ({out.name})",
        "stages": stages.rows,
        "config": jsonable(cfg),
        "command": command,
    }
    if row is not None:
        record["success"] = row["success"]
        record["final_eval"] = {k: row.get(k) for k in ("episodes", "seed", "library", "success")}
    else:
        ev = [e for e in read_evals(out) if e["checkpoint"] == copy_of]
        if ev:
            record["success"] = ev[-1]["success"]
    replace_layout(final, record)
    write_reports(out, sorted(out.glob("ppo/logs*/progress.csv")))
    run.log(
        f"final checkpoint {final}"
        + (f" (success {record['success']:.1%})" if "success" in record else "")
    )
    return final
