"""craneassist.bridge: shared control. Pure in-process filters (Arbiter, GeoFence), the wire
schema, and Zenoh nodes (``craneassist bridge sim|agent|operator|mixer|all``).

Importing this package does not import Zenoh; only :mod:`craneassist.bridge.nodes` does.
"""

from __future__ import annotations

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
    "Arbiter",
    "ArbiterConfig",
    "Arbitration",
    "Box",
    "Cylinder",
    "FenceAt",
    "FenceConfig",
    "FenceResult",
    "GeoFence",
    "Mixer",
    "MixerOutput",
    "SourceConfig",
    "TransportConfig",
    "WireLimits",
]
