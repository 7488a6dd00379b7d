"""craneassist.bridge: shared control. Pure in-process filters (Arbiter, GeoFence), the
actuator side's guard (ActuatorGuard), the wire schema, and Zenoh nodes
(``craneassist bridge sim|agent|operator|mixer|all|keys``); see docs/bridge.md.

Importing this package does not import Zenoh; the nodes import it when they run.
"""

from __future__ import annotations

from craneassist.bridge.actuator import ActuatorGuard, Applied, GuardConfig
from craneassist.bridge.arbiter import Arbiter, Arbitration
from craneassist.bridge.config import (
    ArbiterConfig,
    FenceConfig,
    SourceConfig,
    TransportConfig,
    WireLimits,
)
from craneassist.bridge.geofence import Box, Cylinder, FenceAt, FenceResult, GeoFence
from craneassist.bridge.mixer import Mixer, MixerOutput

__all__ = [
    "ActuatorGuard",
    "Applied",
    "Arbiter",
    "ArbiterConfig",
    "Arbitration",
    "Box",
    "Cylinder",
    "FenceAt",
    "FenceConfig",
    "FenceResult",
    "GeoFence",
    "GuardConfig",
    "Mixer",
    "MixerOutput",
    "SourceConfig",
    "TransportConfig",
    "WireLimits",
]
