"""Policy plugins: everything that decides where the crane tip should go.

``load("scripted")``, ``load("ppo")``, ``load("path/to/checkpoint.zip")``; every policy
emits :class:`~craneassist.TipCommand`.
"""

from __future__ import annotations

from craneassist.policies.base import Policy, ZeroPolicy
from craneassist.policies.registry import available, load, register

__all__ = ["Policy", "ZeroPolicy", "available", "load", "register"]
