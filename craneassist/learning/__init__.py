"""Training the grasping agent: settings, demonstrations, imitation, PPO, checkpoints, reports.

The modules, each one part of a run (:func:`craneassist.learning.pipeline.train` runs them in
order):

- :mod:`.config`: the run's settings (:class:`~.config.TrainConfig`), checked when made;
- :mod:`.demonstrations`: teacher-labelled episodes, stored and loaded;
- :mod:`.imitation`: behaviour cloning (and DAgger's refits), value fitting, the losses;
- :mod:`.ppo`: the PPO stage and resuming from a checkpoint;
- :mod:`.anchor`: PPO's updates after cloning (a critic-only start, a decaying cloning term);
- :mod:`.callbacks`: the curriculum and the stage evaluations;
- :mod:`.checkpoint`: saving with the observation layout, loading, averaging, grip scaling;
- :mod:`.report`: the evaluation records, the learning-efficiency table, the training curve;
- :mod:`.pipeline`: one run, stage after stage;
- :mod:`.recipe`: a staged run (``configs/recipe.json``): a folder per stage, a stages record
  (:mod:`.stages`), going on after an interruption;
- :mod:`.cli`: the ``craneassist train`` command.

Nothing heavy is imported here: the names below are loaded on first use.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "TrainConfig": "craneassist.learning.config",
    "PPOConfig": "craneassist.learning.config",
    "CurriculumConfig": "craneassist.learning.config",
    "apply_overrides": "craneassist.learning.config",
    "train": "craneassist.learning.pipeline",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'craneassist.learning' has no attribute {name!r}")
