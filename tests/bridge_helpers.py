"""Shared helpers for the bridge tests: a real policy plugin, Zenoh processes, a listener."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from craneassist.bridge import schema
from craneassist.kinematics.types import TipCommand
from craneassist.policies.base import Policy

TESTS = Path(__file__).resolve().parent


class ApproachPolicy(Policy):
    """Proportional approach: drive the grapple towards the target the observation locates
    (``state[:3]`` is the grapple position relative to the target [m]), close when there."""

    gain = 1.0  # [1/s]
    top = 0.5  # [m/s]

    def act(self, obs, info=None) -> TipCommand:
        rel = np.asarray(obs["state"][:3], dtype=float)
        v = np.clip(-self.gain * rel, -self.top, self.top)
        return TipCommand(v_tip=v, grip=1.0 if np.linalg.norm(rel) < 0.1 else -1.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(*args: str) -> subprocess.Popen:
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])
    )
    return subprocess.Popen(
        [sys.executable, "-m", "craneassist.bridge.nodes", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def session_conf(port: int):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return c


class Listener:
    """Records (receive time [s, monotonic], decoded message) per key, from zenoh callbacks."""

    def __init__(self, session, prefix: str = "craneassist/crane1/"):
        self.lock = threading.Lock()
        self.log: dict[str, list] = {
            "cmd/out": [],
            "cmd/operator": [],
            "cmd/agent": [],
            "diag/mixer": [],
        }
        decoders = {
            "cmd/out": schema.decode_command,
            "cmd/operator": schema.decode_command,
            "cmd/agent": schema.decode_command,
            "diag/mixer": json.loads,
        }
        self.subs = [
            session.declare_subscriber(prefix + k, self._cb(k, decoders[k])) for k in self.log
        ]

    def _cb(self, key, dec):
        def cb(sample):
            t = time.monotonic()
            msg = dec(sample.payload.to_bytes())
            with self.lock:
                self.log[key].append((t, msg))

        return cb

    def get(self, key: str) -> list:
        with self.lock:
            return list(self.log[key])

    def wait_for(self, key: str, pred, timeout: float = 10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in self.get(key):
                if pred(m):
                    return t, m
            time.sleep(0.02)
        raise AssertionError(f"no {key} message matching within {timeout} s")


class States:
    """Every ``state`` of a sim node with its receive time [s, monotonic] and its
    ``applied`` field (what the crane applied that tick)."""

    def __init__(self, session, prefix: str = "craneassist/crane1/"):
        self.lock = threading.Lock()
        self.rows: list[tuple[float, schema.StateMsg, dict]] = []
        self.sub = session.declare_subscriber(prefix + "state", self._cb)

    def _cb(self, sample) -> None:
        raw = sample.payload.to_bytes()
        msg = schema.decode_state(raw)
        with self.lock:
            self.rows.append((time.monotonic(), msg, json.loads(raw)["applied"]))

    def get(self, since: float = -1.0) -> list:
        with self.lock:
            return [r for r in self.rows if r[0] > since]

    def wait_for(self, pred, timeout: float):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rows = self.get()
            if rows and pred(rows[-1]):
                return rows[-1]
            time.sleep(0.02)
        raise AssertionError(f"no state matching within {timeout} s; last: {self.get()[-1:]}")


def listen_conf(port: int):
    """A peer session that listens on ``port`` (the hub of a test), multicast scouting off."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("connect/endpoints", "[]")
    return c


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=5)


class Diag:
    """The newest diag/<node> report per node."""

    def __init__(self, session, prefix: str = "craneassist/crane1/") -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, dict] = {}
        self.sub = session.declare_subscriber(prefix + "diag/*", self._cb)

    def _cb(self, sample) -> None:
        rep = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.latest[str(sample.key_expr).rsplit("/", 1)[1]] = rep

    def wait_for(self, node: str, pred, timeout: float = 20.0) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                rep = self.latest.get(node)
            if rep is not None and pred(rep):
                return rep
            time.sleep(0.05)
        raise AssertionError(f"no diag/{node} report matching within {timeout} s: {rep}")
