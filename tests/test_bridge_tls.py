"""Authenticated nodes over real Zenoh on 127.0.0.1: ``craneassist bridge keys`` makes a CA and
one certificate per role; with ``--tls DIR`` every link is mutual TLS and zenoh's access
control, by certificate common name and default deny, decides who may publish what. A client
without a certificate, or with one from another CA, receives no state and moves nothing; a
client holding the agent's certificate cannot publish cmd/out, mode or the e-stop reset."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from bridge_helpers import free_port, spawn, stop

from craneassist.bridge import schema
from craneassist.bridge.tls import ROLES, tls_settings
from craneassist.kinematics.types import TipCommand

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

PREFIX = "craneassist/crane1/"
MOVE = TipCommand(v_tip=(0.3, 0.0, 0.0))


def keys(out, *extra) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "craneassist.cli", "bridge", "keys", "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_keys_writes_a_ca_and_one_certificate_per_role(tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    out = tmp_path / "keys"
    proc = keys(out)
    assert proc.returncode == 0, proc.stderr
    names = {"ca.pem"} | {
        f"{r}{e}" for r in ("sim", "mixer", "agent", "operator") for e in (".pem", ".key")
    }
    assert {p.name for p in out.iterdir()} == names
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in ROLES:
        cert = x509.load_pem_x509_certificate((out / f"{role}.pem").read_bytes())
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert cn == role and cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises unless the CA signed it
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
        assert stat.S_IMODE(os.stat(out / f"{role}.key").st_mode) == 0o600  # the owner's only
    again = keys(out)  # never overwrites silently
    assert again.returncode == 2 and "--force" in again.stderr
    before = (out / "ca.pem").read_bytes()
    assert keys(out, "--force").returncode == 0
    assert (out / "ca.pem").read_bytes() != before  # a new CA


def test_nodes_refuse_plain_endpoints_and_missing_certificates_under_tls(tmp_path):
    assert keys(tmp_path / "k").returncode == 0
    (tmp_path / "k" / "sim.key").unlink()
    for args, want in [
        (["mixer", "--tls", str(tmp_path / "k"), "--listen", "tcp/127.0.0.1:7447"], "--listen"),
        (["sim", "--tls", str(tmp_path / "k")], "sim.key"),
        (["mixer", "--acl", str(tmp_path / "k" / "ca.pem")], "--acl"),
        (["all", "--tls", str(tmp_path / "k")], "sim.key"),
        (["agent", "--tls", str(tmp_path / "nowhere")], "--tls"),
    ]:
        proc = subprocess.run(
            [sys.executable, "-m", "craneassist.cli", "bridge", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2 and want in proc.stderr, (args, proc.stderr)
        assert "Traceback" not in proc.stderr


def test_without_tls_a_node_says_it_is_unauthenticated():
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "1")
    _, err = mixer.communicate(timeout=30)
    assert mixer.returncode == 0 and "UNAUTHENTICATED" in err and "--tls" in err, err


# -- a crane with authenticated nodes ---------------------------------------------------------
def client_conf(hub: str, tls: dict | str | None, mode: str = "peer"):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0"] if mode == "peer" else []))
    c.insert_json5("connect/endpoints", json.dumps([hub]))
    if tls is not None:
        c.insert_json5("transport/link/tls", tls if isinstance(tls, str) else json.dumps(tls))
    return c


class Watch:
    """States (estop flag, mode, applied source, tip) seen by a session."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.rows: list[tuple[float, schema.StateMsg, dict]] = []
        self.sub = session.declare_subscriber(PREFIX + "state", self._cb)

    def _cb(self, sample) -> None:
        raw = sample.payload.to_bytes()
        with self.lock:
            self.rows.append(
                (time.monotonic(), schema.decode_state(raw), json.loads(raw)["applied"])
            )

    def since(self, t: float) -> list:
        with self.lock:
            return [r for r in self.rows if r[0] > t]

    def wait_for(self, pred, timeout: float = 10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                last = self.rows[-1] if self.rows else None
            if last is not None and pred(last):
                return last
            time.sleep(0.02)
        raise AssertionError(f"no state matching within {timeout} s; last: {last}")


def spray(session, key: str, payload, seconds: float) -> None:
    """Publish ``payload()`` on ``key`` at 20 Hz for ``seconds``."""
    pub = session.declare_publisher(PREFIX + key)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.put(payload())
        time.sleep(0.05)


def moving_out() -> bytes:
    now = time.time()
    return schema.encode_command(MOVE, now, source="operator", limited=False, ref=now)


def still(rows) -> bool:
    return float(np.ptp(np.array([m.tip for _, m, _ in rows]), axis=0).max()) < 0.01


@pytest.fixture(scope="module")
def crane(tmp_path_factory):
    pytest.importorskip("pybullet")
    d = tmp_path_factory.mktemp("tls")
    assert keys(d / "keys").returncode == 0 and keys(d / "other").returncode == 0
    port = free_port()
    hub = f"tls/127.0.0.1:{port}"
    tls = ["--tls", str(d / "keys")]
    mixer = spawn("mixer", "--listen", hub, *tls)
    time.sleep(0.3)
    sim = spawn("sim", "--connect", hub, "--pile", "0", "--on-done", "hold", *tls)
    try:
        with zenoh.open(client_conf(hub, tls_settings(d / "keys", "operator"))) as op:
            watch = Watch(op)
            watch.wait_for(lambda r: True, timeout=60)
            yield {"hub": hub, "keys": d / "keys", "other": d / "other", "op": op, "watch": watch}
            del watch
    finally:
        stop(sim)
        stop(mixer)


@pytest.mark.parametrize("who", ["no certificate", "another CA"])
def test_a_client_without_a_valid_certificate_receives_no_state_and_moves_nothing(crane, who):
    watch = crane["watch"]
    if who == "no certificate":  # it trusts the CA but has no certificate of its own
        conf = client_conf(
            crane["hub"], {"root_ca_certificate": str(crane["keys"] / "ca.pem")}, "client"
        )
    else:  # a certificate with the mixer's common name, from another CA
        conf = client_conf(crane["hub"], tls_settings(crane["other"], "mixer"))
    got: list[bytes] = []
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        return  # refused outright: it cannot even open a session to the crane
    with session:
        for key in ("state", "camera", "diag/*"):  # what the crane's nodes publish
            session.declare_subscriber(PREFIX + key, lambda s: got.append(s.payload.to_bytes()))
        t0 = time.monotonic()
        spray(session, "cmd/out", moving_out, 1.5)
        spray(
            session,
            "cmd/operator",
            lambda: schema.encode_command(MOVE, time.time(), deadman=True),
            0.5,
        )
        time.sleep(0.3)
    assert got == [], f"{who}: received {len(got)} messages"
    rows = watch.since(t0)
    assert len(rows) > 20 and still(rows)  # the authenticated watcher sees the crane still
    assert all(a["source"] in ("none", "stale") for _, _, a in rows)


def test_the_agent_certificate_cannot_publish_cmd_out_mode_or_the_reset(crane):
    watch, op = crane["watch"], crane["op"]
    with zenoh.open(client_conf(crane["hub"], tls_settings(crane["keys"], "agent"))) as agent:
        seen = Watch(agent)  # the agent may subscribe: it receives the state
        seen.wait_for(lambda r: True, timeout=10)
        # positive control: on its own key the agent drives the crane through the mixer
        spray(agent, "cmd/agent", lambda: schema.encode_command(MOVE, time.time()), 1.0)
        assert any(a["source"] == "agent" for _, _, a in watch.since(time.monotonic() - 1.0))
        time.sleep(0.5)  # the mixer's timeout: the crane stops
        # cmd/out straight to the crane: nothing moves
        t0 = time.monotonic()
        spray(agent, "cmd/out", moving_out, 1.5)
        rows = watch.since(t0 + 0.2)
        assert rows and still(rows) and all(a["source"] == "none" for _, _, a in rows)
        # mode: unchanged
        spray(agent, "mode", lambda: schema.encode_mode("manual"), 0.5)
        time.sleep(0.3)
        assert all(m.mode == "auto" for _, m, _ in watch.since(t0))
        # the agent may latch the e-stop ...
        agent.put(PREFIX + "estop", schema.encode_estop(True))
        watch.wait_for(lambda r: r[1].estop, timeout=5)
        # ... but not reset it, on estop/reset or on estop
        t1 = time.monotonic()
        for key in ("estop/reset", "estop"):
            agent.put(PREFIX + key, schema.encode_estop(False))
        time.sleep(1.0)
        rows = watch.since(t1)
        assert rows and all(m.estop for _, m, _ in rows), "the agent released the e-stop"
        del seen
    # the operator can reset it, on estop/reset
    op.put(PREFIX + "estop/reset", schema.encode_estop(False))
    watch.wait_for(lambda r: not r[1].estop, timeout=5)
