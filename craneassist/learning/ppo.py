"""The PPO stage: the paper's network and hyperparameters, its curriculum, and resuming.

:func:`build_model` makes the SB3 ``PPO`` model of a run's settings (``ppo``, ``net``);
:func:`resume_model` goes on from a checkpoint with the run's rollout and update sizes;
:func:`learn` runs ``ppo_steps`` PPO steps with the curriculum and the stage evaluations
(:mod:`craneassist.learning.callbacks`).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig, env_config

log = logging.getLogger(__name__)

#: the curriculum's state at the last stage checkpoint (``last.zip``), in a PPO stage's folder
CURRICULUM_STATE = "curriculum_state.json"


def ppo_env(env_cfg, asymmetric: bool = False, monitor: bool = False):
    """One env of the run's settings as PPO's model sees it: with the critic's privileged
    inputs (:class:`~craneassist.sim.env.CriticObservation`) where the run has
    ``asymmetric_critic``; ``monitor``: its episodes recorded by SB3's ``Monitor``."""
    from craneassist.sim.env import CriticObservation, make_env

    env = make_env(env_cfg)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, info_keywords=("is_success",))
    return CriticObservation(env) if asymmetric else env


def _make_env_fn(env_cfg, rank: int, seed: int, asymmetric: bool = False):
    def _init():
        import torch

        torch.set_num_threads(1)
        env = ppo_env(env_cfg, asymmetric, monitor=True)
        env.reset(seed=seed + rank)
        return env

    return _init


def training_envs(cfg: TrainConfig):
    """The vectorised envs PPO collects its rollouts in: ``ppo.n_envs`` processes (one env in
    this process if 1) when the run has PPO steps, else one env for the model's spaces.
    Returns (vec env, whether it holds processes to close)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    ecfg = env_config(cfg)
    asym = cfg.asymmetric_critic
    if cfg.ppo_steps > 0:
        n = cfg.ppo.n_envs
        fns = [_make_env_fn(ecfg, i, cfg.seed * 1000, asym) for i in range(n)]
        return (SubprocVecEnv(fns, start_method="forkserver") if n > 1 else DummyVecEnv(fns)), True
    return DummyVecEnv([lambda: ppo_env(ecfg, asym)]), False


def build_model(
    cfg: TrainConfig, env, log_std: float | None = None, learning_rate: float | None = None
):
    """A new SB3 ``PPO`` model on ``env``: the paper's network (``net``; an asymmetric critic
    where ``env`` gives the privileged inputs, see :func:`ppo_env`), the ``ppo`` settings and
    seed; ``log_std`` replaces ``ppo.log_std_init``, ``learning_rate`` ``ppo.learning_rate``."""
    from stable_baselines3 import PPO

    from craneassist.policies.network import AsymmetricActorCriticPolicy, policy_kwargs
    from craneassist.sim.observation import PRIVILEGED_KEY

    p = cfg.ppo
    kw = policy_kwargs(cfg.net)
    kw["log_std_init"] = p.log_std_init if log_std is None else log_std
    batch = min(p.batch_size, p.n_steps * env.num_envs)  # one env when only cloning
    asymmetric = PRIVILEGED_KEY in getattr(env.observation_space, "spaces", {})
    return PPO(
        AsymmetricActorCriticPolicy if asymmetric else "MultiInputPolicy",
        env,
        n_steps=p.n_steps,
        batch_size=batch,
        learning_rate=p.learning_rate if learning_rate is None else learning_rate,
        gamma=p.gamma,
        n_epochs=p.n_epochs,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        target_kl=p.target_kl,
        policy_kwargs=kw,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )


def load_policy_weights(policy, weights: dict, source: str) -> None:
    """Load an SB3 actor-critic's ``weights`` (a state dict) into ``policy``. A plain network's
    weights go into an asymmetric critic's (:class:`~craneassist.policies.network.
    AsymmetricActorCriticPolicy`) with zero weights on the privileged inputs, so its actions and
    values are the plain network's; any other difference is refused (InvalidInput)."""
    import torch

    own = policy.state_dict()
    first = "mlp_extractor.value_net.0.weight"
    if set(own) != set(weights):
        raise InvalidInput(f"{source} has another network than this run's net settings")
    new = {}
    for key, w in weights.items():
        if own[key].shape == w.shape:
            new[key] = w
        elif key == first and own[key].shape[0] == w.shape[0] and own[key].shape[1] > w.shape[1]:
            wide = torch.zeros_like(own[key])
            wide[:, : w.shape[1]] = w
            new[key] = wide
        else:
            raise InvalidInput(
                f"{source} has another network than this run's net settings: {key} is "
                f"{tuple(w.shape)}, the run's {tuple(own[key].shape)}"
            )
    policy.load_state_dict(new)


def resume_model(
    path: Path, env, cfg: TrainConfig, counter, workers: int, note: Callable[[str], None]
):
    """Checkpoint ``path`` on ``env``, going on with the run's rollout and update sizes and
    discount (a checkpoint's own are only its history), ``resume_learning_rate`` and
    ``resume_log_std`` where set; with ``resume_value_warmup`` episodes its value head is
    refitted first (:func:`~craneassist.learning.imitation.fit_value`). The warm-up episodes'
    env steps are added to ``counter.env_steps``, their success rate is
    ``counter.round_success``."""
    import torch
    from stable_baselines3 import PPO

    from craneassist.learning.demonstrations import rollouts, stack
    from craneassist.learning.imitation import fit_value

    p = cfg.ppo
    custom = {
        "n_steps": p.n_steps,
        "batch_size": min(p.batch_size, p.n_steps * env.num_envs),
        "n_epochs": p.n_epochs,
        "gamma": p.gamma,
        "gae_lambda": p.gae_lambda,
        "target_kl": p.target_kl,
    }
    if cfg.resume_learning_rate is not None:
        custom["learning_rate"] = float(cfg.resume_learning_rate)
    from craneassist.policies.network import reads_privileged

    src = PPO.load(path, device="cpu", custom_objects=custom)
    if reads_privileged(src.policy) and not cfg.asymmetric_critic:
        raise InvalidInput(
            f"{path} has an asymmetric critic: go on from it with asymmetric_critic=true"
        )
    if cfg.asymmetric_critic and not reads_privileged(src.policy):
        model = build_model(cfg, env, learning_rate=src.learning_rate)
        load_policy_weights(model.policy, src.policy.state_dict(), str(path))
        model.num_timesteps = src.num_timesteps
        note(f"{path}: its value head also reads the privileged yaw inputs, with zero weights")
    else:
        model = PPO.load(path, env=env, device="cpu", custom_objects=custom)
    note(
        f"resumed from {path} at {model.num_timesteps} PPO steps (n_steps {model.n_steps}, "
        f"batch {model.batch_size}, epochs {model.n_epochs}, "
        f"learning rate {model.learning_rate:g}, "
        f"gamma {model.gamma:g}, lambda {model.gae_lambda:g})"
    )
    if cfg.resume_log_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(float(cfg.resume_log_std))
        note(f"action log std set to {cfg.resume_log_std} (std {math.exp(cfg.resume_log_std):.3f})")
    if cfg.resume_value_warmup > 0:
        wrng = np.random.default_rng(cfg.seed + 7919)
        seeds = [int(x) for x in wrng.integers(0, 2**31 - 1, cfg.resume_value_warmup)]
        eps = rollouts(
            env_config(cfg),
            seeds,
            cfg.difficulty,
            cfg.ppo.gamma,
            workers,
            str(path),
            desc="value warm-up",
        )
        counter.env_steps += sum(e["steps"] for e in eps)
        counter.round_success = sum(e["success"] for e in eps) / len(eps)
        k = max(1, len(eps) // 5)  # a fifth of the episodes judges the fit
        fit_value(
            model,
            stack(eps[k:] or eps),
            stack(eps[:k]),
            cfg.resume_value_epochs,
            cfg.bc_batch,
            1e-3,
            cfg.seed,
            note,
        )
    return model


def learn(
    model,
    cfg: TrainConfig,
    out: Path,
    counter,
    consider: Callable[[str, Path], None],
    note: Callable[[str], None],
    resumed: bool,
    *,
    demos: dict | None = None,
    steps: int | None = None,
    start: int | None = None,
    curriculum_state: dict | None = None,
    logs: str = "logs",
    eval_every: int | None = None,
) -> None:
    """``steps`` (default ``cfg.ppo_steps``) PPO steps with the curriculum (from
    ``cfg.difficulty`` after cloning): a checkpoint at every lesson (``lesson_K.zip``) and
    ``ppo_evals`` stage checkpoints (``ppo_N.zip``, copied to ``last.zip``), each judged by
    ``consider(stage, path)``. Writes ``curriculum.json``, the curriculum's state at the last
    stage checkpoint (:data:`CURRICULUM_STATE`) and the SB3 logs (folder ``logs``).

    With ``ppo_critic_steps`` or ``ppo_bc_weight`` the updates are changed as
    :mod:`craneassist.learning.anchor` says, the cloning term drawing from ``demos``; ``start``
    is the model's PPO step count when the stage began (default: now), which their schedule
    counts from. ``curriculum_state`` (the :data:`CURRICULUM_STATE` of an interrupted stage)
    puts the curriculum back where it was. ``eval_every``: the stage checkpoints at every
    multiple of this many PPO steps of the model (default: ``ppo_evals`` spread over
    ``steps``, counted from now)."""
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure

    from craneassist.learning.callbacks import CurriculumCallback, StageEval
    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.sim.env import make_env

    fmt = ["csv"]
    try:
        import tensorboard  # noqa: F401

        fmt.append("tensorboard")
    except ImportError:
        pass
    model.set_logger(configure(str(out / logs), fmt))
    cur_cfg = cfg.curriculum
    if cfg.clones:
        cur_cfg = replace(cur_cfg, start=cfg.difficulty)
    eval_env = make_env(env_config(cfg, library=None))
    steps0 = counter.env_steps
    total = cfg.ppo_steps if steps is None else int(steps)

    def on_lesson(cb) -> None:
        p = save_checkpoint(
            model, out / f"lesson_{cb.lesson}.zip", cfg, {"difficulty": cb.difficulty}
        )
        note(
            f"lesson {cb.lesson} (d={cb.difficulty:.1f}) at {model.num_timesteps} PPO steps: "
            f"{p.name}"
        )

    def stage() -> None:
        # every stage keeps its own checkpoint (60-episode evaluations are too noisy to pick
        # by: the candidates get judged on more piles), and last.zip resumes
        path = save_checkpoint(model, out / f"ppo_{model.num_timesteps}.zip", cfg)
        shutil.copyfile(path, out / "last.zip")
        (out / CURRICULUM_STATE).write_text(json.dumps(cur.state()))
        consider(f"ppo {model.num_timesteps}", path)

    cur = CurriculumCallback(eval_env, cur_cfg, on_lesson=on_lesson)
    if curriculum_state:
        cur.restore(curriculum_state)
    every = eval_every or max(total // max(cfg.ppo_evals, 1), 1)
    stage_cb = StageEval(
        stage, every=every, counter=counter, steps0=steps0, aligned=eval_every is not None
    )
    callbacks = [cur, stage_cb]
    if cfg.ppo_critic_steps > 0 or cfg.ppo_bc_weight > 0:
        from craneassist.learning.anchor import UpdateHooks

        if cfg.ppo_bc_weight > 0 and demos is None:
            raise InvalidInput(
                "ppo_bc_weight adds the cloning loss on the run's demonstrations: "
                "the run needs bc_demos or bc_data"
            )
        callbacks.append(UpdateHooks(cfg, demos, model.num_timesteps if start is None else start))
    try:
        model.learn(
            total,
            callback=CallbackList(callbacks),
            progress_bar=True,
            reset_num_timesteps=not resumed,
        )
        (out / "curriculum.json").write_text(json.dumps(cur.log, indent=1))
    finally:
        eval_env.close()
