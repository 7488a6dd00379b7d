"""The PyBullet world: terrain, piles, crane, grapple, load cell; the gymnasium env.

``craneassist/MultiLogGrasp-v0`` is registered with gymnasium by ``import craneassist``
(:mod:`craneassist.sim.registration`). The names below load on first use: the configs need
nothing beyond numpy, the env needs gymnasium and PyBullet (the ``sim`` extra).
"""

from __future__ import annotations

import importlib

from craneassist.sim.registration import ENV_ID

_LAZY = {
    "EnvConfig": "craneassist.sim.config",
    "ObservationConfig": "craneassist.sim.config",
    "RewardConfig": "craneassist.sim.config",
    "SimConfig": "craneassist.sim.config",
    "CraneConfig": "craneassist.sim.config",
    "ObservationLayout": "craneassist.sim.observation",
    "MultiLogGraspEnv": "craneassist.sim.env",
    "make_env": "craneassist.sim.env",
    "World": "craneassist.sim.world",
    "WorldState": "craneassist.sim.state",
}

__all__ = ["ENV_ID", *sorted(_LAZY)]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'craneassist.sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(__all__) | set(globals()))
