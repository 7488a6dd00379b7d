"""Shared by the tests of craneassist.learning: tiny settings and an untrained model."""

from __future__ import annotations

from craneassist.learning.config import TrainConfig, env_config
from craneassist.learning.ppo import build_model
from craneassist.sim.env import make_env

TINY = [
    "bc_epochs=3",
    "eval_episodes=1",
    "dagger_episodes=1",
    "ppo.n_envs=2",
    "ppo.n_steps=250",
    "ppo.batch_size=250",
    "curriculum.eval_every=500",
    "curriculum.eval_episodes=1",
    "difficulty=0.0",
    "ppo_evals=1",
    "workers=1",
    "pile_library=eval",
]


def cli_args(*args, skip: tuple[str, ...] = ()) -> list[str]:
    """``craneassist train`` arguments: ``args``, then each TINY setting not starting with
    ``skip``."""
    return [*args, *[x for kv in TINY if not kv.startswith(skip) for x in ("--set", kv)]]


def new_model(cfg=None):
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = cfg or TrainConfig(pile_library="eval")
    return build_model(cfg, DummyVecEnv([lambda: make_env(env_config(cfg))])), cfg
