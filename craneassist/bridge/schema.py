"""The bridge's wire format (docs/bridge.md): encode and strictly decode every message.

Decoders raise :class:`~craneassist.errors.InvalidInput` saying what was wrong; a node wraps
them in a :class:`DropCounter`, which drops a malformed message, counts it by key and
reason, and keeps running. Unknown extra fields are ignored (forward compatibility); known
ones are validated: finite numbers, the right sizes, no huge values.
"""

from __future__ import annotations

import json
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from craneassist.bridge.config import MODES, SOURCE_NAMES, WireLimits
from craneassist.bridge.sequence import SeqTracker, check_seq
from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand

DEFAULT_LIMITS = WireLimits()


# -- JSON helpers ---------------------------------------------------------------------------
def _reject_constant(name: str) -> Any:
    raise InvalidInput(f"non-finite number {name} in message")


# one decoder for every message: json.loads(..., parse_constant=...) builds a new one per call
_DECODER = json.JSONDecoder(parse_constant=_reject_constant)


def _loads(payload: bytes, limits: WireLimits) -> Any:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise InvalidInput(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > limits.max_json_bytes:
        raise InvalidInput(f"message of {len(payload)} bytes exceeds {limits.max_json_bytes}")
    try:
        return _DECODER.decode(bytes(payload).decode("utf-8"))
    except InvalidInput:
        raise
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise InvalidInput(f"bad JSON: {exc}") from exc


# one encoder too: json.dumps with any non-default option builds a JSONEncoder per call
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def _dumps(obj: Any) -> bytes:
    return _ENCODER.encode(obj).encode()


def _show(v: Any) -> str:
    """A short text of a value for an error message (a huge integer by its size alone)."""
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 256:
        return f"an integer of {v.bit_length()} bits"
    return f"{v!r:.80}"


def _number(d: dict, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if key not in d:
        raise InvalidInput(f"missing field {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InvalidInput(f"field {key!r} must be a number, got {_show(v)}")
    # an int is compared before it becomes a float: float() of one beyond 1.8e308 overflows
    if type(v) is float and not math.isfinite(v):
        raise InvalidInput(f"field {key!r} must be finite, got {v!r}")
    if v < lo or v > hi:
        raise InvalidInput(f"field {key!r} = {_show(v)} outside [{lo}, {hi}]")
    return float(v)


def _vector(d: dict, key: str, n: int | None, bound: float) -> np.ndarray:
    if key not in d:
        raise InvalidInput(f"missing field {key!r}")
    v = d[key]
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise InvalidInput(f"field {key!r} must be a list of {n} numbers, got {_show(v)}")
    if n is None and len(v) > 64:
        raise InvalidInput(f"field {key!r} has {len(v)} entries, at most 64 accepted")
    # plain-Python checks: a command's 3 numbers are checked in ~1 us, numpy's ufuncs on so
    # short a list cost ten times that (decoding is on every command's round trip)
    # (abs() of an int of any size works; float() of a huge one would overflow)
    for c in v:
        if type(c) is float:
            if not math.isfinite(c):
                raise InvalidInput(f"field {key!r} must be finite, got {_show(c)}")
        elif isinstance(c, bool) or not isinstance(c, int):
            raise InvalidInput(f"field {key!r} must hold numbers only, got {_show(c)}")
        if abs(c) > bound:
            raise InvalidInput(f"field {key!r} has entries beyond +-{bound}: {_show(c)}")
    return np.array(v, dtype=float)


def _bool(d: dict, key: str, default: bool | None = None) -> bool | None:
    if key not in d:
        return default
    v = d[key]
    if not isinstance(v, bool):
        raise InvalidInput(f"field {key!r} must be true or false, got {_show(v)}")
    return v


def _seq(d: dict) -> int | None:
    """The optional message number ``seq``, None where absent."""
    return None if d.get("seq") is None else check_seq(d["seq"])


def _object(payload: bytes, limits: WireLimits) -> dict:
    d = _loads(payload, limits)
    if not isinstance(d, dict):
        raise InvalidInput(f"message must be a JSON object, got {type(d).__name__}")
    return d


# -- commands -------------------------------------------------------------------------------
@dataclass(frozen=True)
class CommandMsg:
    """A decoded ``cmd/operator``, ``cmd/agent`` or ``cmd/out`` message.

    Attributes:
        cmd: the TipCommand (v_tip [m/s], rotate, grip in [-1, 1]).
        stamp: the sender's clock [s].
        deadman: operator messages: whether the deadman key is held (None where absent).
        source: ``cmd/out`` only: "operator", "agent", "blend" or "none".
        limited: ``cmd/out`` only: whether a filter changed the command.
        ref: ``cmd/out`` only: stamp of the source command that produced it, or None.
        seq: the publisher's message number (0, 1, 2, ...), or None where absent.
    """

    cmd: TipCommand
    stamp: float
    deadman: bool | None = None
    source: str | None = None
    limited: bool | None = None
    ref: float | None = None
    seq: int | None = None


def encode_command(
    cmd: TipCommand,
    stamp: float,
    *,
    deadman: bool | None = None,
    source: str | None = None,
    limited: bool | None = None,
    ref: float | None = None,
    seq: int | None = None,
) -> bytes:
    """JSON bytes ``{"v_tip": [x, y, z], "rotate": r, "grip": g, "stamp": t, ...}``;
    ``seq`` is the publisher's message number (added where given)."""
    if not isinstance(cmd, TipCommand):
        raise InvalidInput(f"cmd must be a TipCommand, got {type(cmd).__name__}")
    if not math.isfinite(stamp):
        raise InvalidInput(f"stamp must be finite, got {stamp!r}")
    d: dict[str, Any] = cmd.to_dict()
    d["stamp"] = float(stamp)
    if deadman is not None:
        d["deadman"] = bool(deadman)
    if source is not None:
        if source not in SOURCE_NAMES:
            raise InvalidInput(f"source must be one of {SOURCE_NAMES}, got {source!r}")
        d["source"] = source
    if limited is not None:
        d["limited"] = bool(limited)
    if ref is not None:
        d["ref"] = float(ref)
    if seq is not None:
        d["seq"] = check_seq(seq)
    return _dumps(d)


def decode_command(payload: bytes, limits: WireLimits = DEFAULT_LIMITS) -> CommandMsg:
    """Strictly decode a command message; :class:`InvalidInput` says what was wrong."""
    d = _object(payload, limits)
    v = _vector(d, "v_tip", 3, limits.max_speed)
    rotate = _number(d, "rotate", -1.0, 1.0)
    grip = _number(d, "grip", -1.0, 1.0)
    stamp = _number(d, "stamp", -limits.max_stamp, limits.max_stamp)
    source = d.get("source")
    if source is not None and source not in SOURCE_NAMES:
        raise InvalidInput(f"field 'source' must be one of {SOURCE_NAMES}, got {_show(source)}")
    ref = None
    if d.get("ref") is not None:
        ref = _number(d, "ref", -limits.max_stamp, limits.max_stamp)
    return CommandMsg(
        cmd=TipCommand(v_tip=v, rotate=rotate, grip=grip),
        stamp=stamp,
        deadman=_bool(d, "deadman"),
        source=source,
        limited=_bool(d, "limited"),
        ref=ref,
        seq=_seq(d),
    )


# -- state ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class StateMsg:
    """A decoded ``state`` message (units: s, rad or m, rad/s or m/s, m, rad, -, kg).

    ``grapple`` (the point between the jaws [m], world frame) and ``grapple_vel`` (its
    velocity [m/s]) are optional: with them a whole-crane fence bounds the grapple's swing
    from the measured swing, without them by the pendulum's length alone.

    Two optional fields extend the minimum a crane must send:

    - ``obs``: the policy's state vector, so an agent node on another machine sees what the
      in-process agent sees;
    - ``info``: the simulator's privileged episode info (see :data:`INFO_FIELDS`: target
      pose, grasp point, grapple yaw, jaw opening, head contact, logs held, grapple
      velocity, tip, episode and step counters), which a privileged policy (the scripted
      expert) reads as ``policy.act(obs, info)``; learned policies ignore it. A real crane
      sends none.

    ``seq`` is the publisher's message number (0, 1, 2, ...), None where absent.
    """

    stamp: float
    q: np.ndarray
    qdot: np.ndarray
    tip: np.ndarray
    grapple_yaw: float = 0.0
    grip_opening: float = 0.0
    load: float = 0.0
    mode: str = "auto"
    estop: bool = False
    obs: np.ndarray | None = None
    info: dict | None = None
    extra: dict = field(default_factory=dict)
    grapple: np.ndarray | None = None
    grapple_vel: np.ndarray | None = None
    seq: int | None = None

    def to_json(self) -> bytes:
        d: dict[str, Any] = {
            "stamp": float(self.stamp),
            "q": [float(x) for x in self.q],
            "qdot": [float(x) for x in self.qdot],
            "tip": [float(x) for x in self.tip],
            "grapple_yaw": float(self.grapple_yaw),
            "grip_opening": float(self.grip_opening),
            "load": float(self.load),
            "mode": self.mode,
            "estop": bool(self.estop),
        }
        if self.grapple is not None:
            d["grapple"] = [float(x) for x in self.grapple]
        if self.grapple_vel is not None:
            d["grapple_vel"] = [float(x) for x in self.grapple_vel]
        if self.obs is not None:
            d["obs"] = [float(x) for x in self.obs]
        if self.info is not None:
            d["info"] = encode_info(self.info)
        if self.seq is not None:
            d["seq"] = check_seq(self.seq)
        d.update(self.extra)
        return _dumps(d)


def decode_state(payload: bytes, limits: WireLimits = DEFAULT_LIMITS) -> StateMsg:
    """Strictly decode a ``state`` message."""
    d = _object(payload, limits)
    big = limits.max_joint_value
    mode = d.get("mode", "auto")
    if mode not in MODES:
        raise InvalidInput(f"field 'mode' must be one of {MODES}, got {_show(mode)}")
    obs = _vector(d, "obs", None, 1e6) if "obs" in d else None
    return StateMsg(
        stamp=_number(d, "stamp", -limits.max_stamp, limits.max_stamp),
        q=_vector(d, "q", None, big),
        qdot=_vector(d, "qdot", None, big),
        tip=_vector(d, "tip", 3, big),
        grapple_yaw=_number(d, "grapple_yaw", -big, big) if "grapple_yaw" in d else 0.0,
        grip_opening=_number(d, "grip_opening", -big, big) if "grip_opening" in d else 0.0,
        load=_number(d, "load", -1e6, 1e6) if "load" in d else 0.0,
        mode=mode,
        estop=bool(_bool(d, "estop", False)),
        obs=obs,
        info=decode_info(d["info"], limits) if d.get("info") is not None else None,
        grapple=_vector(d, "grapple", 3, big) if d.get("grapple") is not None else None,
        grapple_vel=(
            _vector(d, "grapple_vel", 3, big) if d.get("grapple_vel") is not None else None
        ),
        seq=_seq(d),
    )


#: The privileged info fields on the wire: name -> vector length (0: a number, "bool": a flag).
INFO_FIELDS: dict[str, int | str] = {
    "target": 4,  # target grasp pose x, y, z [m], yaw [rad]
    "grasp_point": 3,  # centre of the closed jaws' hull [m]
    "grapple_pos": 3,  # point between the jaws at hinge height [m]
    "grapple_vel": 3,  # its velocity [m/s]
    "tip": 3,  # crane tip [m]
    "tip_vel": 3,  # crane tip velocity [m/s]
    "grapple_yaw": 0,  # [rad]
    "jaw_opening": 0,  # [rad]
    "jaw_open_fraction": 0,  # 0 closed .. 1 open
    "head_contact": "bool",
    "n_grasped": 0,  # logs held
    "n_logs": 0,  # logs in the pile
    "episode": 0,  # episode counter of the sim node
    "steps": 0,  # steps into the episode
}


def encode_info(info: dict) -> dict:
    """The JSON-ready subset of an env ``info`` dict: the :data:`INFO_FIELDS` it holds."""
    out: dict[str, Any] = {}
    for k, kind in INFO_FIELDS.items():
        if k not in info or info[k] is None:
            continue
        v = info[k]
        if kind == "bool":
            out[k] = bool(v)
        elif kind == 0:
            out[k] = float(v) if not isinstance(v, (int, np.integer)) else int(v)
        else:
            out[k] = [float(x) for x in np.asarray(v, dtype=float).reshape(-1)]
    return out


def decode_info(d: Any, limits: WireLimits = DEFAULT_LIMITS) -> dict:
    """Strictly decode the ``info`` field: known fields validated (vectors as arrays), unknown
    ones ignored."""
    if not isinstance(d, dict):
        raise InvalidInput(f"field 'info' must be a JSON object, got {type(d).__name__}")
    big = limits.max_joint_value
    out: dict[str, Any] = {}
    for k, kind in INFO_FIELDS.items():
        if k not in d:
            continue
        try:
            if kind == "bool":
                out[k] = bool(_bool(d, k))
            elif kind == 0:
                out[k] = (
                    _number(d, k, -big, big)
                    if k not in ("n_grasped", "n_logs", "episode", "steps")
                    else int(_number(d, k, 0, 1e9))
                )
            else:
                out[k] = _vector(d, k, int(kind), big)
        except InvalidInput as exc:
            raise InvalidInput(f"info: {exc}") from None
    return out


# -- terrain ----------------------------------------------------------------------------------
def encode_terrain(terrain, stamp: float) -> bytes:
    """The ``terrain`` message of a :class:`~craneassist.bridge.heightmap.HeightMap`."""
    if not math.isfinite(stamp):
        raise InvalidInput(f"stamp must be finite, got {stamp!r}")
    return _dumps({"stamp": float(stamp), **terrain.to_dict()})


def decode_terrain(payload: bytes, limits: WireLimits = DEFAULT_LIMITS):
    """(stamp [s], :class:`~craneassist.bridge.heightmap.HeightMap`) of a ``terrain``
    message; :class:`InvalidInput` says what was wrong."""
    from craneassist.bridge.heightmap import HeightMap

    d = _object(payload, limits)
    stamp = _number(d, "stamp", -limits.max_stamp, limits.max_stamp)
    return stamp, HeightMap.from_dict(d)


# -- camera, mode, estop --------------------------------------------------------------------
def encode_camera(image: np.ndarray, limits: WireLimits = DEFAULT_LIMITS) -> bytes:
    """Raw 2 x 64 x 64 float32 little-endian bytes (depth, grey)."""
    arr = np.asarray(image, dtype="<f4")
    if arr.shape != limits.camera_shape:
        raise InvalidInput(f"camera image must have shape {limits.camera_shape}, got {arr.shape}")
    return arr.tobytes()


def decode_camera(payload: bytes, limits: WireLimits = DEFAULT_LIMITS) -> np.ndarray:
    """The (2, 64, 64) float32 image, or :class:`InvalidInput` for a wrong size or NaN."""
    n = int(np.prod(limits.camera_shape)) * 4
    if len(payload) != n:
        raise InvalidInput(f"camera message must be {n} bytes, got {len(payload)}")
    arr = np.frombuffer(bytes(payload), dtype="<f4").reshape(limits.camera_shape)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput("camera image holds non-finite values")
    return arr.astype(np.float32)


def encode_mode(mode: str) -> bytes:
    if mode not in MODES:
        raise InvalidInput(f"mode must be one of {MODES}, got {mode!r}")
    return _dumps(mode)


def decode_mode(payload: bytes, limits: WireLimits = DEFAULT_LIMITS) -> str:
    """A JSON string among ``manual``, ``auto``, ``shared``."""
    m = _loads(payload, limits)
    if m not in MODES:
        raise InvalidInput(f"mode must be one of {MODES} as a JSON string, got {_show(m)}")
    return m


def encode_estop(latch: bool) -> bytes:
    """``true`` latches the e-stop, ``{"reset": true}`` releases it."""
    return _dumps(True) if latch else _dumps({"reset": True})


def decode_estop(payload: bytes, limits: WireLimits = DEFAULT_LIMITS) -> bool:
    """True for a latch, False for a reset; anything else is malformed."""
    m = _loads(payload, limits)
    if m is True:
        return True
    if isinstance(m, dict) and m.get("reset") is True:
        return False
    raise InvalidInput(f'estop must be true or {{"reset": true}}, got {_show(m)}')


# -- drop counting --------------------------------------------------------------------------
#: the reason a decoder's refusal is counted under
MALFORMED = "malformed"


class DropCounter:
    """A node's counters: messages accepted and dropped per key, drops per key and reason,
    and other events by name; thread-safe.

    ``counts`` maps a key expression to the number of dropped messages, ``reasons`` maps
    (key, reason) to its share of them (:data:`MALFORMED` for a decoder's refusal, a node's
    own reasons such as ``"stale"`` for a well-formed message it refused), ``last_reason``
    keeps the newest reason text per key for logs, ``events`` counts what else a node
    reports (commands published, fence interventions). A decoded message with a ``seq``
    goes to a :class:`~craneassist.bridge.sequence.SeqTracker`: ``lost`` {key: n} counts the
    message numbers skipped (lost in transport), ``restarts`` {key: n} the numberings that went
    backwards (a restarted publisher; also the event ``"restarts"``).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.reasons: Counter[tuple[str, str]] = Counter()
        self.last_reason: dict[str, str] = {}
        self.accepted: Counter[str] = Counter()
        self.events: Counter[str] = Counter()
        self.seqs = SeqTracker()

    def decode(self, key: str, decoder: Callable[[bytes], Any], payload: bytes) -> Any | None:
        """``decoder(payload)``, or None (counted) when the message is malformed."""
        try:
            msg = decoder(payload)
        except InvalidInput as exc:
            self.drop(key, MALFORMED, str(exc))
            return None
        seq = getattr(msg, "seq", None)
        with self._lock:
            self.accepted[key] += 1
            if seq is not None:
                restarts = self.seqs.restarts[key]
                self.seqs.see(key, seq)
                if self.seqs.restarts[key] != restarts:
                    self.events["restarts"] += 1
        return msg

    def drop(self, key: str, reason: str, detail: str = "") -> None:
        """Count a message on ``key`` dropped for ``reason`` (a short label; ``detail`` the
        text kept as the key's last reason)."""
        with self._lock:
            self.counts[key] += 1
            self.reasons[(key, reason)] += 1
            self.last_reason[key] = (
                f"{reason}: {detail}" if detail and reason != MALFORMED else (detail or reason)
            )

    def count(self, event: str, n: int = 1) -> None:
        """Count ``n`` occurrences of ``event``."""
        with self._lock:
            self.events[event] += n

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, Any]:
        """The counters as JSON-ready dicts: ``dropped`` {key: n}, ``reasons`` {key: {reason:
        n}}, ``accepted`` {key: n}, ``lost`` {key: n}, ``restarts`` {key: n}, ``events``
        {name: n}, ``last_reason`` {key: text}."""
        with self._lock:
            reasons: dict[str, dict[str, int]] = {}
            for (key, why), n in self.reasons.items():
                reasons.setdefault(key, {})[why] = n
            return {
                "dropped": dict(self.counts),
                "reasons": reasons,
                "accepted": dict(self.accepted),
                "lost": dict(self.seqs.lost),
                "restarts": dict(self.seqs.restarts),
                "events": dict(self.events),
                "last_reason": dict(self.last_reason),
            }
