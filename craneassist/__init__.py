"""craneassist: a Cartesian grasp-assist controller for forestry cranes.

``import craneassist`` is light: the crane model and resolver load Pinocchio and the QP
solvers when first used; the simulator, learning and bridge packages are imported
explicitly (``craneassist.sim``, ``craneassist.policies``, ``craneassist.bridge``).
"""

from __future__ import annotations

import importlib

from craneassist.errors import (
    CraneAssistError,
    InvalidInput,
    MissingExtra,
    NotWithinConfigurationLimits,
    UnknownName,
)
from craneassist.kinematics.types import TipCommand

__version__ = "0.1.0"

_LAZY = {
    "CraneModel": "craneassist.kinematics.crane_model",
    "JointRoles": "craneassist.kinematics.crane_model",
    "CartesianResolver": "craneassist.kinematics.resolver",
    "Resolution": "craneassist.kinematics.resolver",
    "ResolverConfig": "craneassist.kinematics.resolver",
}
_SUBPACKAGES = ("kinematics", "vcam", "sim", "policies", "bridge")

__all__ = [
    "CartesianResolver",
    "CraneAssistError",
    "CraneModel",
    "InvalidInput",
    "JointRoles",
    "MissingExtra",
    "NotWithinConfigurationLimits",
    "Resolution",
    "ResolverConfig",
    "TipCommand",
    "UnknownName",
]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _SUBPACKAGES:
        return importlib.import_module(f"craneassist.{name}")
    raise AttributeError(f"module 'craneassist' has no attribute {name!r}")
