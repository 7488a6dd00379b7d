"""The PyBullet world: terrain, piles, crane, grapple, load cell; the gymnasium env.

Importing this package registers ``craneassist/MultiLogGrasp-v0`` with gymnasium.
"""

from __future__ import annotations

from craneassist.sim.config import EnvConfig, ObservationConfig, RewardConfig, SimConfig

try:
    from craneassist.sim.env import ENV_ID
    from craneassist.sim.env import register as _register
except ImportError as exc:  # gymnasium missing: the sim extra is not installed
    from craneassist.errors import MissingExtra

    raise MissingExtra("gymnasium", "sim") from exc

_register()

__all__ = ["ENV_ID", "EnvConfig", "ObservationConfig", "RewardConfig", "SimConfig"]
