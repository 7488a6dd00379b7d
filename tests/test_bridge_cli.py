"""``craneassist bridge ...``: bad input exits 2 naming the option before any work starts."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from craneassist.bridge.config import TransportConfig, check_endpoint
from craneassist.errors import InvalidInput


def bridge(*args: str, timeout: float = 60) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "craneassist.cli", "bridge", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    return proc, time.monotonic() - t0


@pytest.mark.parametrize(
    "args, option, why",
    [
        (["mixer", "--rate", "-20"], "--rate", "(0, 1000]"),
        (["mixer", "--rate", "1e9"], "--rate", "(0, 1000]"),
        (["sim", "--rate", "nan"], "--rate", "(0, 1000]"),
        (["sim", "--pile", "99999"], "--pile", "0..39"),
        (["sim", "--pile", "-1"], "--pile", ">= 0"),
        (["mixer", "--listen", "bogus"], "--listen", "<protocol>/<address>"),
        (["mixer", "--listen", "tcp/127.0.0.1:99999"], "--listen", "0..65535"),
        (["agent", "--connect", "carrier-pigeon/1.2.3.4:5"], "--connect", "unknown protocol"),
        (["operator", "--connect", "tcp/127.0.0.1"], "--connect", "host:port"),
        (["mixer", "--crane-id", "crane/*"], "--crane-id", "crane id"),
        (["mixer", "--alpha", "2"], "--alpha", "[0, 1]"),
        (["operator", "--speed", "0"], "--speed", "> 0"),
        (["sim", "--difficulty", "-0.5"], "--difficulty", "[0, 1]"),
        (["all", "--hub", "tcp/:7447"], "--hub", "host:port"),
        (["all", "--profile", "no/such/file.toml"], "--profile", "no such file"),
    ],
)
def test_bad_input_exits_2_naming_the_option_before_any_work(args, option, why):
    proc, took = bridge(*args)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert option in proc.stderr and why in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""  # nothing ran: a mixer would print its counts, a sim its steps
    assert took < 30


def test_help_lists_every_node_quickly():
    proc, took = bridge("--help")
    assert proc.returncode == 0
    for node in ("mixer", "operator", "agent", "sim", "all"):
        assert node in proc.stdout
    proc, _ = bridge("sim", "--help")
    assert proc.returncode == 0 and "--pile" in proc.stdout and "--crane-id" in proc.stdout


@pytest.mark.parametrize(
    "good",
    [
        "tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:0",
        "tls/crane-7.local:7447",
        "udp/[::1]:7447",
        "tcp/192.168.1.5:7447#iface=eth0",
        "unixsock-stream//tmp/crane.sock",
    ],
)
def test_endpoints_zenoh_understands_pass(good):
    assert check_endpoint(good) == good
    assert TransportConfig(connect=(good,)).connect == (good,)


@pytest.mark.parametrize(
    "bad", ["", "tcp", "tcp/", "tcp/host", "tcp/host:", "tcp/host:-1", "tcp/a b:1", "xyz/a:1", 7447]
)
def test_endpoints_zenoh_cannot_parse_raise_invalid_input_naming_the_field(bad):
    with pytest.raises(InvalidInput, match="connect"):
        TransportConfig(connect=(bad,))
    with pytest.raises(InvalidInput, match="listen"):
        TransportConfig(listen=(bad,))


def test_transport_rejects_a_busy_rate_and_a_wildcard_crane_id():
    with pytest.raises(InvalidInput, match="tick rate"):
        TransportConfig(tick_hz=-20.0)
    with pytest.raises(InvalidInput, match="crane id"):
        TransportConfig(crane_id="**")
