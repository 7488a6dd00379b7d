"""Fuzzed payloads for every key of the wire, and a run that sends them to live nodes: every
node must stay alive and count, as ``malformed``, exactly the payloads its decoder refuses.

:class:`Fuzzer` draws a payload for a key from a seeded generator: random bytes (now and then
past the 16 KB limit), random JSON, a good message of the key with a field replaced by random
JSON, by a huge or non-finite number literal or by a wrongly sized list, with a field removed
or extra fields added, cut short, padded past the limit, or unchanged; a camera image of the
right size with NaN or infinity in it, or of the wrong size. Which of them the decoder
refuses is decided by the decoder itself (:data:`DECODERS`), in this process, for the count
each node must report.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.bridge import schema
from craneassist.errors import InvalidInput

#: Every key a node subscribes to, and its decoder.
DECODERS: dict[str, Callable[[bytes], Any]] = {
    "cmd/operator": schema.decode_command,
    "cmd/agent": schema.decode_command,
    "cmd/out": schema.decode_command,
    "state": schema.decode_state,
    "terrain": schema.decode_terrain,
    "camera": schema.decode_camera,
    "mode": schema.decode_mode,
    "estop": schema.decode_estop,
    "estop/reset": schema.decode_estop,
}
#: The keys each node decodes, every message as it arrives.
SUBSCRIBED: dict[str, tuple[str, ...]] = {
    "mixer": ("cmd/operator", "cmd/agent", "state", "terrain", "mode", "estop", "estop/reset"),
    "sim": ("cmd/out", "mode", "estop", "estop/reset"),
    "agent": ("state", "camera"),
}

_GOOD: dict[str, Any] = {
    "command": {
        "v_tip": [0.1, -0.2, 0.05],
        "rotate": 0.0,
        "grip": -1.0,
        "stamp": 1.0,
        "deadman": True,
        "source": "operator",
        "limited": False,
        "ref": 0.9,
    },
    "state": {
        "stamp": 1.0,
        "q": [0.0, 0.5, -1.0, 0.8],
        "qdot": [0.0, 0.0, 0.0, 0.0],
        "tip": [6.0, 0.0, 3.0],
        "grapple": [6.0, 0.0, 2.3],
        "grapple_vel": [0.0, 0.0, 0.0],
        "grapple_yaw": 0.1,
        "grip_opening": 1.0,
        "load": 0.0,
        "mode": "auto",
        "estop": False,
        "obs": [0.0] * 16,
        "info": {"target": [4.0, 1.0, 0.2, 0.3], "episode": 0, "n_grasped": 0},
    },
    "terrain": {
        "stamp": 1.0,
        "origin": [5.0, 2.0, 0.3],
        "yaw": 0.4,
        "size": 5.0,
        "heights": [[0.0, 0.1, 0.0], [0.1, 0.3, 0.1], [0.0, 0.1, 0.0]],
    },
}
_KIND = {
    "cmd/operator": "command",
    "cmd/agent": "command",
    "cmd/out": "command",
    "state": "state",
    "terrain": "terrain",
}
_LITERALS = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e-400")


class Fuzzer:
    """Seeded fuzzed payloads (see the module docstring); :meth:`payload` gives one."""

    def __init__(self, seed: int = 0, limits=schema.DEFAULT_LIMITS):
        self.rng = random.Random(seed)
        self.limit = limits.max_json_bytes
        self.camera_bytes = int(np.prod(limits.camera_shape)) * 4

    # -- pieces -------------------------------------------------------------------------------
    def _bytes(self) -> bytes:
        r = self.rng
        n = self.limit + r.randint(1, 4000) if r.random() < 0.02 else int(r.expovariate(1 / 60))
        return r.randbytes(n)

    def _value(self, depth: int = 0) -> Any:
        r = self.rng
        k = r.randrange(10 if depth < 3 else 7)
        if k == 0:
            return None
        if k == 1:
            return r.random() < 0.5
        if k == 2:
            return r.choice([0, 1, -1, 7, 2**63, -(2**80), r.randint(-1000, 1000)])
        if k == 3:
            return r.choice([0.0, -0.0, 0.5, -3.25, 1e300, -1e-300, r.uniform(-10, 10)])
        if k in (4, 5, 6):
            return "".join(r.choice('aux é"\\{}[]:,0') for _ in range(r.randrange(12)))
        if k in (7, 8):
            return [self._value(depth + 1) for _ in range(r.randrange(6))]
        return {
            "".join(r.choice("abvqst_") for _ in range(r.randrange(1, 7))): self._value(depth + 1)
            for _ in range(r.randrange(5))
        }

    def _number_literal(self) -> str:
        r = self.rng
        if r.random() < 0.5:
            return r.choice(_LITERALS)
        digits = "9" * r.randint(300, 4400)
        return r.choice([digits, "-" + digits, digits + ".5", "0." + digits, "1e" + digits[:6]])

    def _mutate(self, good: dict) -> bytes:
        r = self.rng
        msg = json.loads(json.dumps(good))
        node, path = msg, []
        while True:  # descend to a random field
            key = r.choice(list(node))
            path.append(key)
            child = node[key]
            if isinstance(child, dict) and child and r.random() < 0.5:
                node = child
                continue
            break
        how = r.randrange(8)
        if how == 0:
            node[key] = self._value()
        elif how == 1:
            node[key] = "__LITERAL__"
            return json.dumps(msg).replace('"__LITERAL__"', self._number_literal()).encode()
        elif how == 2 and isinstance(node[key], list):
            items = node[key]
            node[key] = items + items[: r.randint(1, 3)] if r.random() < 0.5 else items[:-1]
        elif how == 3 and isinstance(node[key], list) and node[key]:
            i = r.randrange(len(node[key]))
            if isinstance(node[key][i], list):
                node[key][i] = self._value()
            else:
                node[key][i] = "__LITERAL__"
                return json.dumps(msg).replace('"__LITERAL__"', self._number_literal()).encode()
        elif how == 4:
            del node[key]
        elif how == 5:
            msg["extra_" + str(r.randrange(100))] = self._value()
        elif how == 6:
            text = json.dumps(msg).encode()
            return text[: r.randrange(len(text))]
        else:
            return json.dumps(msg).encode()  # unchanged: a good message
        return json.dumps(msg).encode()

    def _camera(self) -> bytes:
        r = self.rng
        k = r.randrange(6) - 2
        if k <= 0:
            return self._bytes()
        n = self.camera_bytes
        if k == 1:
            n += r.choice([-4, -1, 1, 4, 1000])
            return bytes(max(n, 0))
        img = np.full(n // 4, 0.5, dtype="<f4")
        if k == 2:
            img[r.randrange(len(img))] = r.choice([np.nan, np.inf, -np.inf])
        return img.tobytes()

    # -- a payload ------------------------------------------------------------------------------
    def payload(self, key: str) -> bytes:
        """One fuzzed payload for ``key`` (one of :data:`DECODERS`)."""
        r = self.rng
        if key not in DECODERS:
            raise InvalidInput(f"no decoder for key {key!r}; keys: {', '.join(DECODERS)}")
        if key == "camera":
            return self._camera()
        k = r.randrange(10)
        if k == 0:
            return self._bytes()
        if k == 1:
            return json.dumps(self._value()).encode()
        if key == "mode":
            return json.dumps(r.choice(["auto", "manual", "shared", "Auto", "", 1, None])).encode()
        if key in ("estop", "estop/reset"):
            return json.dumps(
                r.choice([True, False, {"reset": True}, {"reset": 1}, {"reset": False}, "true"])
            ).encode()
        good = _GOOD[_KIND[key]]
        if k == 2:  # padded past the size limit
            msg = dict(good, pad="x" * (self.limit + r.randint(0, 100)))
            return json.dumps(msg).encode()
        return self._mutate(good)


def refused(key: str, payload: bytes) -> bool:
    """Whether ``key``'s decoder refuses ``payload`` (raises InvalidInput); anything else it
    raises is a bug and propagates."""
    try:
        DECODERS[key](payload)
    except InvalidInput:
        return True
    return False


def malformed(report: dict, key: str) -> int:
    """The ``malformed`` drops of ``key`` in a node's ``diag`` report."""
    return int(report.get("reasons", {}).get(key, {}).get(schema.MALFORMED, 0))


@dataclass
class FuzzReport:
    """What a fuzz run found: per key the payloads sent and how many the decoder refuses, per
    node and key the ``malformed`` drops it counted, which nodes stayed alive and working."""

    sent: dict[str, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)
    counted: dict[str, dict[str, int]] = field(default_factory=dict)
    alive: dict[str, bool] = field(default_factory=dict)
    working: dict[str, bool] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def every_drop_counted(self) -> bool:
        return all(
            self.counted.get(node, {}).get(k) == self.refused[k]
            for node, keys in SUBSCRIBED.items()
            for k in keys
        )

    def table(self) -> list[str]:
        """Per key: sent, refused by the decoder, counted by each node that decodes it."""
        nodes = list(SUBSCRIBED)
        lines = [f"{'key':<14}{'sent':>9}{'refused':>9}" + "".join(f"{n:>9}" for n in nodes)]
        for k in DECODERS:
            cells = "".join(
                f"{self.counted.get(n, {}).get(k, 0):>9}" if k in SUBSCRIBED[n] else f"{'-':>9}"
                for n in nodes
            )
            lines.append(f"{k:<14}{self.sent.get(k, 0):>9}{self.refused.get(k, 0):>9}{cells}")
        return lines


#: The idle operator of a fuzz run: alive, publishing, never driving.
IDLE_OPERATOR = {"rate": 20.0, "segment": [{"duration": 3600.0, "deadman": False}]}


def run_fuzz(
    n: int, seed: int = 0, zones: str | Path | None = None, timeout: float = 120.0, progress=None
) -> FuzzReport:
    """Start a mixer (``zones``: its fence), a sim, an agent (the scripted expert) and an
    operator on loopback, send ``n`` fuzzed payloads spread over every key
    (:data:`DECODERS`) in turn, and read back each node's counters (``diag/<node>``) until every refused
    payload is counted or ``timeout`` [s] passes. ``progress(done)`` is called now and then."""
    import socket
    import subprocess
    import sys
    import tempfile
    import threading
    import time

    from craneassist.bridge.config import TransportConfig
    from craneassist.bridge.nodes.transport import open_session, session_config
    from craneassist.errors import require

    zenoh = require("zenoh", "bridge")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        hub = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    tmp = tempfile.TemporaryDirectory()
    profile = Path(tmp.name) / "idle.json"
    profile.write_text(json.dumps(IDLE_OPERATOR))
    base = [sys.executable, "-m", "craneassist.bridge.nodes"]
    cmds = {
        "mixer": ["mixer", "--listen", hub] + (["--zones", str(zones)] if zones else []),
        "sim": ["sim", "--connect", hub, "--pile", "0", "--on-done", "hold"],
        "agent": ["agent", "--connect", hub, "--policy", "scripted"],
        "operator": ["operator", "--connect", hub, "--profile", str(profile)],
    }
    procs: dict[str, subprocess.Popen] = {}
    rep = FuzzReport(sent={k: 0 for k in DECODERS}, refused={k: 0 for k in DECODERS})
    lock = threading.Lock()
    latest: dict[str, dict] = {}
    seen = {"state": 0, "cmd/out": 0}

    def on_diag(sample) -> None:
        with lock:
            latest[str(sample.key_expr).rsplit("/", 1)[1]] = json.loads(sample.payload.to_bytes())

    def count(key: str):
        def cb(sample) -> None:
            with lock:
                seen[key] += 1

        return cb

    t0 = time.monotonic()
    try:
        for name, args in cmds.items():
            procs[name] = subprocess.Popen(
                base + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            if name == "mixer":
                time.sleep(0.3)
        tc = TransportConfig(connect=(hub,))
        with open_session(session_config(tc)) as session:
            subs = [session.declare_subscriber(tc.key("diag/*"), on_diag)]
            subs += [session.declare_subscriber(tc.key(k), count(k)) for k in seen]
            pubs = {
                k: session.declare_publisher(
                    tc.key(k), congestion_control=zenoh.CongestionControl.BLOCK
                )
                for k in DECODERS
            }
            end = time.monotonic() + 90
            while time.monotonic() < end:
                with lock:
                    ready = set(latest) >= set(cmds) and seen["state"] > 0
                if ready:
                    break
                time.sleep(0.2)
            else:
                raise RuntimeError(f"the nodes did not come up: reports from {sorted(latest)}")
            time.sleep(1.0)
            with lock:
                before = {
                    node: {k: malformed(latest[node], k) for k in keys}
                    for node, keys in SUBSCRIBED.items()
                }
            fz = Fuzzer(seed)
            keys = list(pubs)
            for i in range(n):
                k = keys[i % len(keys)]
                p = fz.payload(k)
                rep.refused[k] += refused(k, p)
                rep.sent[k] += 1
                pubs[k].put(p)
                if i % 2000 == 1999:
                    time.sleep(0.02)  # let the nodes' callbacks run
                    if progress is not None and i % 20_000 == 19_999:
                        progress(i + 1)

            def counted() -> dict[str, dict[str, int]]:
                with lock:
                    return {
                        node: {k: malformed(latest[node], k) - before[node][k] for k in keys}
                        for node, keys in SUBSCRIBED.items()
                    }

            end = time.monotonic() + timeout
            while time.monotonic() < end:
                rep.counted = counted()
                if rep.every_drop_counted:
                    break
                time.sleep(0.5)
            time.sleep(1.0)  # two diag periods more: nothing else arrives late
            rep.counted = counted()
            with lock:
                seen.update({k: 0 for k in seen})
            time.sleep(1.0)
            with lock:
                rep.working = {"sim": seen["state"] > 0, "mixer": seen["cmd/out"] > 0}
            rep.alive = {name: p.poll() is None for name, p in procs.items()}
            for sub in subs:
                sub.undeclare()
    finally:
        import signal

        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        tmp.cleanup()
    rep.seconds = time.monotonic() - t0
    return rep


__all__ = [
    "DECODERS",
    "SUBSCRIBED",
    "FuzzReport",
    "Fuzzer",
    "malformed",
    "refused",
    "run_fuzz",
]
