"""Every number of the bridge in one place: wire limits, arbitration, geo-fence, transport.

Frozen dataclasses; defaults follow the paper's 20 Hz control tick and the bridge's wire
format (docs/bridge.md).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from craneassist.errors import InvalidInput

#: the paper's control rate [Hz]
CONTROL_HZ = 20.0

MODES = ("manual", "auto", "shared")
SOURCE_NAMES = ("operator", "agent", "blend", "none")


@dataclass(frozen=True)
class WireLimits:
    """What a message on the wire may contain; anything else is dropped and counted."""

    max_speed: float = 5.0  # largest accepted |v_tip| component [m/s]
    max_stamp: float = 1.0e11  # largest accepted |stamp| [s] (year 5138 in Unix time)
    max_json_bytes: int = 16_384  # largest accepted JSON payload [bytes]
    max_joint_value: float = 1.0e3  # largest accepted |q|, |qdot|, |tip| entry in a state message
    camera_shape: tuple[int, int, int] = (2, 64, 64)  # camera image (depth, grey), float32 LE


@dataclass(frozen=True)
class SourceConfig:
    """One command source of the arbiter (twist_mux's "topic")."""

    name: str
    priority: int  # higher wins
    timeout: float  # a command older than this (receiver clock) is stale [s]
    human: bool = False  # True: drives only while its deadman is held; allowed in manual mode

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise InvalidInput(f"source name must be a non-empty string, got {self.name!r}")
        if not (self.timeout > 0.0):
            raise InvalidInput(f"source {self.name!r}: timeout must be > 0 s, got {self.timeout!r}")


def _default_sources() -> tuple[SourceConfig, ...]:
    return (
        SourceConfig("operator", priority=100, timeout=0.3, human=True),
        SourceConfig("agent", priority=10, timeout=0.2),
    )


@dataclass(frozen=True)
class ArbiterConfig:
    """Arbitration of command sources.

    ``alpha`` is the operator's authority in ``shared`` mode at zero operator input; it grows
    linearly to 1 as the operator's tip speed reaches ``full_input`` (the operator dominates
    as its input grows).

    ``supervision`` [s], when set, makes autonomy supervised: in ``auto`` and ``shared`` mode a
    machine source (the agent) drives only while a human source has sent a message, deadman
    held or not, within the last ``supervision`` seconds; the operator node's messages are its
    heartbeat. When the operator is lost the crane stops. ``None``: the agent drives alone once
    the operator is stale (the fence and the crane's own checks still hold).
    """

    sources: tuple[SourceConfig, ...] = field(default_factory=_default_sources)
    mode: str = "auto"  # start mode: manual | auto | shared
    alpha: float = 0.5  # operator authority in shared mode at zero operator input, in [0, 1]
    full_input: float = 0.5  # operator tip speed at which it has full authority [m/s]
    tick: float = 1.0 / CONTROL_HZ  # control tick [s]
    supervision: float | None = None  # operator heartbeat the agent needs [s]; None: none

    def __post_init__(self) -> None:
        if self.supervision is not None and not (
            math.isfinite(self.supervision) and self.supervision > 0.0
        ):
            raise InvalidInput(
                f"supervision must be a positive number of seconds or None, got {self.supervision!r}"
            )
        if self.mode not in MODES:
            raise InvalidInput(f"mode must be one of {MODES}, got {self.mode!r}")
        if not (0.0 <= self.alpha <= 1.0):
            raise InvalidInput(f"alpha must be in [0, 1], got {self.alpha!r}")
        if not (self.full_input > 0.0):
            raise InvalidInput(f"full_input must be > 0 m/s, got {self.full_input!r}")
        names = [s.name for s in self.sources]
        if len(set(names)) != len(names):
            raise InvalidInput(f"source names must be unique, got {names}")
        if any(n in ("blend", "none") for n in names):
            raise InvalidInput("'blend' and 'none' are reserved output labels, not source names")


@dataclass(frozen=True)
class FenceConfig:
    """The geo-fence's control-barrier-function filter.

    Per constraint with barrier value h [m] (distance to the boundary, margin included):
    ``dh/dt >= -gamma * h``, so the approach speed towards a boundary is at most ``gamma * h``:
    the tip slows smoothly, linearly in its distance, and never crosses.
    """

    gamma: float = 2.0  # barrier decay rate [1/s]; gamma * tick must stay < 1
    margin: float = 0.15  # keep-out volumes are inflated by this [m]: lag and curvature buffer
    terrain_step: float = 0.05  # finite-difference step for the terrain slope [m]
    solver: str = "daqp"  # qpsolvers backend for the projection QP
    tolerance: float = 1e-9  # a command within this of every constraint [m/s] passes unchanged

    def __post_init__(self) -> None:
        if not (self.gamma > 0.0) or self.gamma / CONTROL_HZ >= 1.0:
            raise InvalidInput(f"gamma must be in (0, {CONTROL_HZ}) 1/s, got {self.gamma!r}")
        if not (self.margin >= 0.0):
            raise InvalidInput(f"margin must be >= 0 m, got {self.margin!r}")


@dataclass(frozen=True)
class CraneFenceConfig:
    """The whole-crane fence (:class:`~craneassist.bridge.crane_fence.CraneFence`): the
    timing its barrier must hold under and what it reckons of the crane's drives.

    The state a fence acts on is ``delay`` old when its command starts to act, and the
    command then holds for ``tick``: on the crane itself ``delay`` is 0 (it filters at its
    newest state, right before the resolver); at the mixer it is one tick (the sim's state
    period) plus ``transport``. docs/bridge.md derives the barrier's reserve from these.
    """

    tick: float = 1.0 / CONTROL_HZ  # command period [s]
    transport: float = 0.005  # a state's and a command's network latency together, at most [s]
    spacing: float = 0.25  # largest gap between the balls covering a boom [m]
    # how far a joint may run past where its commands integrate to [rad or m]: the band of
    # the drives' position reference (the simulated crane's is 0.05)
    tracking: float = 0.05
    max_joint_speed: float = 1.0  # the resolver's joint speed bound [rad/s or m/s]
    hanging_mass: float = 249.0  # mass below the swing hinges, the load cell's tare [kg]
    # the most the grapple lifts [kg] (5 logs of 112 kg): the load cell also reads contact
    # forces, so its reading counts as a load up to this
    rated_load: float = 600.0
    # near a zone, the largest change of each tip velocity component the fence passes on
    # [m/s^2]: it bounds how hard the crane can swing the grapple there
    acceleration: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "tick",
            "spacing",
            "max_joint_speed",
            "hanging_mass",
            "rated_load",
            "acceleration",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInput(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("transport", "tracking"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInput(f"{name} must be a finite number >= 0, got {v!r}")


#: zenoh link protocols an endpoint may name
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
#: those that authenticate both ends with certificates
SECURE_PROTOCOLS = ("tls", "quic")
#: the roles of bridge nodes; each has its own certificate under TLS
ROLES = ("sim", "mixer", "agent", "operator")
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_CRANE_ID = re.compile(r"[A-Za-z0-9_.-]+")
_HOST = re.compile(r"\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+")


def check_endpoint(text: str, option: str = "endpoint") -> str:
    """``text`` if it is a zenoh endpoint ``<protocol>/<address>[?<metadata>][#<config>]``
    with a known protocol and, for IP protocols, ``host:port`` (port 0..65535).

    Raises:
        InvalidInput: naming ``option`` and what is wrong.
    """
    if not isinstance(text, str) or "/" not in text:
        raise InvalidInput(
            f"{option} {text!r}: an endpoint is <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
        )
    proto, rest = text.split("/", 1)
    if proto not in PROTOCOLS:
        raise InvalidInput(
            f"{option} {text!r}: unknown protocol {proto!r}; known: {', '.join(PROTOCOLS)}"
        )
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if proto in _IP_PROTOCOLS:
        host, sep, port = addr.rpartition(":")
        if not sep or not _HOST.fullmatch(host):
            raise InvalidInput(
                f"{option} {text!r}: the address must be host:port, e.g. 127.0.0.1:7447"
            )
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise InvalidInput(
                f"{option} {text!r}: the port must be an integer in 0..65535, got {port!r}"
            )
    elif not addr:
        raise InvalidInput(f"{option} {text!r}: the address is empty")
    return text


def check_crane_id(text: str) -> str:
    """``text`` if it is a valid crane id (one key chunk: letters, digits, ``_``, ``-``, ``.``)."""
    if not isinstance(text, str) or not _CRANE_ID.fullmatch(text):
        raise InvalidInput(f"crane id must be letters, digits, '_', '-' or '.', got {text!r}")
    return text


@dataclass(frozen=True)
class TransportConfig:
    """Zenoh session settings: peer mode on loopback, multicast scouting off.

    With ``tls`` (a directory made by ``craneassist bridge keys``) the node is ``role``
    (``sim``, ``mixer``, ``agent`` or ``operator``): every link is mutual TLS with that role's
    certificate, every endpoint must be ``tls/`` (or ``quic/``), and zenoh's access control
    (``acl``: a file, None for the shipped ``acl.json5``) decides what each peer may publish.
    """

    crane_id: str = "crane1"
    mode: str = "peer"  # zenoh mode: peer | client
    listen: tuple[str, ...] = ()  # e.g. ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    tick_hz: float = CONTROL_HZ  # mixer and sim rate [Hz]
    # zenoh's low-latency unicast transport (QoS priorities off); a peer with the standard
    # transport still connects to one with it
    lowlatency: bool = False
    tls: str | None = None  # certificate directory
    role: str | None = None  # the role whose certificate the node presents
    acl: str | None = None  # access-control file (JSON5); None: the shipped one

    def __post_init__(self) -> None:
        check_crane_id(self.crane_id)
        if self.mode not in ("peer", "client"):
            raise InvalidInput(f"zenoh mode must be 'peer' or 'client', got {self.mode!r}")
        object.__setattr__(self, "listen", tuple(check_endpoint(e, "listen") for e in self.listen))
        object.__setattr__(
            self, "connect", tuple(check_endpoint(e, "connect") for e in self.connect)
        )
        hz = self.tick_hz
        if (
            isinstance(hz, bool)
            or not isinstance(hz, (int, float))
            or not (math.isfinite(hz) and 0 < hz <= 1000)
        ):
            raise InvalidInput(f"tick rate must lie in (0, 1000] Hz, got {hz!r}")
        if self.tls is not None:
            if self.role not in ROLES:
                raise InvalidInput(f"with tls, role must be one of {ROLES}, got {self.role!r}")
            for field_name in ("listen", "connect"):
                for e in getattr(self, field_name):
                    if e.split("/", 1)[0] not in SECURE_PROTOCOLS:
                        raise InvalidInput(
                            f"{field_name} {e!r}: with --tls every endpoint must be tls/ (or quic/)"
                        )
        elif self.acl is not None:
            raise InvalidInput(
                "an access-control file needs tls (certificates to tell peers apart)"
            )

    @property
    def secure(self) -> bool:
        """Whether the node authenticates its peers (mutual TLS and access control)."""
        return self.tls is not None

    def key(self, suffix: str) -> str:
        """The full key expression ``craneassist/<crane-id>/<suffix>``."""
        return f"craneassist/{self.crane_id}/{suffix}"
