"""craneassist.bridge: shared control. Pure in-process filters (Arbiter; GeoFence for the tip,
CraneFence for the whole crane), the actuator side's guard (ActuatorGuard), the wire schema,
and Zenoh nodes (``craneassist bridge sim|agent|operator|mixer|all|view|keys``); see
docs/bridge.md.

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
from craneassist.bridge.crane_fence import CraneFence
from craneassist.bridge.geofence import Box, Cylinder, FenceAt, FenceResult, GeoFence
from craneassist.bridge.heightmap import HeightMap
from craneassist.bridge.mixer import Mixer, MixerOutput

__all__ = [
    "ActuatorGuard",
    "Applied",
    "Arbiter",
    "ArbiterConfig",
    "Arbitration",
    "Box",
    "CraneFence",
    "Cylinder",
    "FenceAt",
    "FenceConfig",
    "FenceResult",
    "GeoFence",
    "GuardConfig",
    "HeightMap",
    "Mixer",
    "MixerOutput",
    "SourceConfig",
    "TransportConfig",
    "WireLimits",
]
