"""A flood of valid commands: every message the mixer does not see is counted lost from the
gaps in the publisher's ``seq`` numbers. A real mixer process over Zenoh on 127.0.0.1
(multicast scouting off)."""

from __future__ import annotations

import time

import pytest
from bridge_helpers import Diag, free_port, session_conf, spawn, stop

from craneassist.bridge import schema
from craneassist.kinematics.types import TipCommand

zenoh = pytest.importorskip("zenoh")

PREFIX = "craneassist/crane1/"

FLOOD = 50_000  # commands sent as fast as the publisher can put them (Zenoh drops some)
TAIL = 10  # then paced ones, at most this many, until the last one sent is seen


def test_flood_losses_are_counted(capsys):
    port = free_port()
    mixer = spawn("mixer", "--listen", f"tcp/127.0.0.1:{port}")
    try:
        with zenoh.open(session_conf(port)) as session:
            diag = Diag(session)
            diag.wait_for("mixer", lambda r: True)
            op = session.declare_publisher(PREFIX + "cmd/operator")
            time.sleep(0.5)  # the publisher has met the mixer's subscriber
            cmd = TipCommand(v_tip=(0.1, 0.0, 0.0))
            t0 = time.monotonic()
            for seq in range(FLOOD):
                op.put(schema.encode_command(cmd, time.time(), deadman=True, seq=seq))
            rate = FLOOD / (time.monotonic() - t0)

            def seen(r) -> int:
                return r["accepted"].get("cmd/operator", 0) + r["lost"].get("cmd/operator", 0)

            # paced messages until the mixer has accounted for every one sent: a loss at the
            # very end shows only as a gap before a later message that arrives
            n = FLOOD
            for _ in range(TAIL):
                time.sleep(0.1)
                op.put(schema.encode_command(cmd, time.time(), deadman=True, seq=n))
                n += 1
                try:
                    rep = diag.wait_for("mixer", lambda r, n=n: seen(r) >= n, timeout=3)
                    break
                except AssertionError:
                    rep = diag.latest["mixer"]
            accepted = rep["accepted"].get("cmd/operator", 0)
            lost = rep["lost"].get("cmd/operator", 0)
            with capsys.disabled():
                print(
                    f"\nflood: N={n} ({FLOOD} at {rate:.0f}/s, {n - FLOOD} paced): "
                    f"accepted={accepted} lost={lost} dropped={rep['dropped']}"
                )
            # every message either reached the mixer or is counted lost, none twice
            assert accepted + lost == n, rep
            assert (
                rep["restarts"] == {}
                and rep["reasons"].get("cmd/operator", {}).get("malformed", 0) == 0
            )
            del diag
    finally:
        stop(mixer)
