"""The stable core: crane model (Pinocchio) and the Cartesian velocity resolver.

Imports nothing from the rest of craneassist; needs numpy, pin, qpsolvers and osqp only.
The hydraulic limits (:mod:`.hydraulics`) read TOML with the standard library's tomllib.
"""

from __future__ import annotations

import importlib

from craneassist.kinematics.types import TipCommand  # noqa: F401  (re-exported)

_LAZY = {
    "CraneModel": "craneassist.kinematics.crane_model",
    "JointRoles": "craneassist.kinematics.crane_model",
    "bundled_urdf": "craneassist.kinematics.crane_model",
    "CartesianResolver": "craneassist.kinematics.resolver",
    "Resolution": "craneassist.kinematics.resolver",
    "ResolverConfig": "craneassist.kinematics.resolver",
    "ResolverQP": "craneassist.kinematics.qp",
    "build_qp": "craneassist.kinematics.resolver",
    "Limit": "craneassist.kinematics.limits",
    "BoxLimit": "craneassist.kinematics.limits",
    "Constraint": "craneassist.kinematics.limits",
    "ConfigurationLimit": "craneassist.kinematics.limits",
    "VelocityLimit": "craneassist.kinematics.limits",
    "HydraulicModel": "craneassist.kinematics.hydraulics",
    "Cylinder": "craneassist.kinematics.hydraulics",
    "Linkage": "craneassist.kinematics.hydraulics",
    "SlewMotor": "craneassist.kinematics.hydraulics",
    "CylinderSpeedLimit": "craneassist.kinematics.hydraulics",
    "PumpFlowLimit": "craneassist.kinematics.hydraulics",
}

__all__ = sorted([*_LAZY, "TipCommand"])


def __getattr__(name: str) -> object:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'craneassist.kinematics' has no attribute {name!r}")
