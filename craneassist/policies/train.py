"""The old import path of the training code, which is :mod:`craneassist.learning` now.

Only re-exports; new code imports from ``craneassist.learning.*``.
"""

from __future__ import annotations

import importlib

_MOVED = {
    "TrainConfig": "config",
    "PPOConfig": "config",
    "apply_overrides": "config",
    "env_config": "config",
    "make_expert": "demonstrations",
    "teacher_name": "demonstrations",
    "rollouts": "demonstrations",
    "stack": "demonstrations",
    "behaviour_clone": "imitation",
    "mean_actions": "imitation",
    "build_model": "ppo",
    "save_checkpoint": "checkpoint",
    "read_evals": "report",
    "chained_evals": "report",
    "train": "pipeline",
    "main": "cli",
}

__all__ = sorted(_MOVED)


def __getattr__(name: str):
    if name in _MOVED:
        return getattr(importlib.import_module(f"craneassist.learning.{_MOVED[name]}"), name)
    raise AttributeError(f"module 'craneassist.policies.train' has no attribute {name!r}")
