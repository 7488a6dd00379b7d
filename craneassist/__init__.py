"""craneassist: a Cartesian grasp-assist controller for forestry cranes.

``import craneassist`` is light: the crane model and resolver load Pinocchio and the QP
solvers when first used, and the subpackages (``craneassist.sim``, ``craneassist.policies``,
``craneassist.bridge``, ...) load when first named. Where gymnasium is installed,
``gym.make("craneassist/MultiLogGrasp-v0")`` works after ``import craneassist`` (the env is
registered once gymnasium is imported; :mod:`craneassist.sim.registration`).
"""

from __future__ import annotations

import importlib
from functools import cache

from craneassist.errors import (
    CraneAssistError,
    InvalidInput,
    MissingExtra,
    NotWithinConfigurationLimits,
    UnknownName,
)
from craneassist.kinematics.types import TipCommand
from craneassist.sim.registration import register_with_gymnasium

__version__ = "0.1.0"

_LAZY = {
    "CraneModel": "craneassist.kinematics.crane_model",
    "JointRoles": "craneassist.kinematics.crane_model",
    "CartesianResolver": "craneassist.kinematics.resolver",
    "HydraulicModel": "craneassist.kinematics.hydraulics",
    "Resolution": "craneassist.kinematics.resolver",
    "ResolverConfig": "craneassist.kinematics.resolver",
}

__all__ = [
    "CartesianResolver",
    "CraneAssistError",
    "CraneModel",
    "HydraulicModel",
    "InvalidInput",
    "JointRoles",
    "MissingExtra",
    "NotWithinConfigurationLimits",
    "Resolution",
    "ResolverConfig",
    "TipCommand",
    "UnknownName",
]


@cache
def _subpackages() -> tuple[str, ...]:
    """The public subpackages (``kinematics``, ``sim``, ``policies``, ...)."""
    import pkgutil

    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if m.ispkg))


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if not name.startswith("_") and name in _subpackages():
        return importlib.import_module(f"craneassist.{name}")
    raise AttributeError(f"module 'craneassist' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*__all__, *_subpackages(), "__version__"})


register_with_gymnasium()
