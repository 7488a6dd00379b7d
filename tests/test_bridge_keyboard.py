"""The keyboard operator (``craneassist bridge operator`` without ``--profile``) driven through a
pseudo-terminal, with a real Zenoh session on 127.0.0.1 (multicast scouting off).

The node runs as a subprocess whose stdin/stdout/stderr are the slave side of a pty, and that
pty is its controlling terminal, so writing ``\\x03`` to the master is a real Ctrl-C (SIGINT from
the line discipline). The test's session listens on a free port and the node connects to it; we
assert on what arrives on ``cmd/operator``, ``mode`` and ``estop``. No fixed sleeps: every step
waits for a message (or for the pty's input queue to drain) with a generous deadline.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import signal
import struct
import subprocess
import sys
import termios
import threading
import time

import numpy as np
import pytest
from bridge_helpers import free_port

from craneassist.bridge import schema

zenoh = pytest.importorskip("zenoh")
pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="pty + TIOCSCTTY: Linux"
)

SPEED = 0.4  # --speed [m/s]
HOLD = 0.3  # --hold: how long one key press holds the deadman [s]
WAIT = 15.0  # deadline for anything to arrive on a loaded machine [s]

# Make fd 0 (the pty slave) the controlling terminal of the new session, then become the node.
_CTTY = (
    "import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
    "os.execv(sys.executable, [sys.executable, '-m', 'craneassist.bridge.nodes'] + sys.argv[1:])"
)


def _listen_conf(port: int):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("connect/endpoints", "[]")
    return c


class Keyboard:
    """An operator node on a pty, and a recorder of what it publishes."""

    def __init__(self, session, port: int, crane_id: str):
        self.lock = threading.Lock()
        self.log: dict[str, list] = {"cmd/operator": [], "mode": [], "estop": []}
        dec = {
            "cmd/operator": schema.decode_command,
            "mode": schema.decode_mode,
            "estop": schema.decode_estop,
        }
        self.subs = [
            session.declare_subscriber(f"craneassist/{crane_id}/{k}", self._cb(k, dec[k]))
            for k in self.log
        ]
        self.master, self.slave = os.openpty()
        self.tty_before = termios.tcgetattr(self.slave)
        self.out = bytearray()
        self._done = threading.Event()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _CTTY,
                "operator",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--crane-id",
                crane_id,
                "--speed",
                str(SPEED),
                "--hold",
                str(HOLD),
            ],
            stdin=self.slave,
            stdout=self.slave,
            stderr=self.slave,
            start_new_session=True,
            close_fds=True,
        )
        self._reader = threading.Thread(
            target=self._drain, daemon=True
        )  # a full pty would block the node
        self._reader.start()

    def _cb(self, key, dec):
        def cb(sample):
            msg = dec(sample.payload.to_bytes())
            with self.lock:
                self.log[key].append(msg)

        return cb

    def _drain(self) -> None:
        while not self._done.is_set():
            if select.select([self.master], [], [], 0.05)[0]:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    return
                with self.lock:
                    self.out += data

    # -- what arrived
    def msgs(self, key: str = "cmd/operator", start: int = 0) -> list:
        with self.lock:
            return self.log[key][start:]

    def mark(self, key: str = "cmd/operator") -> int:
        with self.lock:
            return len(self.log[key])

    def output(self) -> str:
        with self.lock:
            return self.out.decode(errors="replace")

    def wait(
        self, pred, key: str = "cmd/operator", start: int = 0, what: str = "a matching message"
    ):
        """Index and message of the first message on ``key`` from index ``start`` that ``pred`` accepts."""
        end = time.monotonic() + WAIT
        while time.monotonic() < end:
            for i, m in enumerate(self.msgs(key, start)):
                if pred(m):
                    return start + i, m
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"operator exited ({self.proc.returncode}) before {what}:\n{self.output()}"
                )
            time.sleep(0.01)
        raise AssertionError(f"no {what} on {key} within {WAIT} s; node output:\n{self.output()}")

    def wait_consumed(self) -> None:
        """Until the node has read every byte written to the pty, then two more loop turns."""
        end = time.monotonic() + WAIT
        while struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]:
            assert time.monotonic() < end, "the node does not read the terminal"
            time.sleep(0.01)
        n = self.mark()
        self.wait(lambda m: True, start=n + 2, what="two more commands")

    # -- driving it
    def type(self, keys: str) -> int:
        """Write ``keys`` in one write (as a terminal does for a fast typist); the mark before."""
        n = self.mark()
        os.write(self.master, keys.encode())
        return n

    def idle(self) -> None:
        """Until the node publishes a released (deadman off, zero) command."""
        self.wait(released, start=self.mark(), what="a released command")

    def ctrl_c(self) -> int:
        os.write(self.master, b"\x03")
        return self.proc.wait(timeout=WAIT)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5)
        self._done.set()
        self._reader.join(timeout=2)
        os.close(self.master)
        os.close(self.slave)


def released(m) -> bool:
    return (
        m.deadman is False and not np.any(m.cmd.v_tip) and m.cmd.rotate == 0.0 and m.cmd.grip == 0.0
    )


def axes(m) -> np.ndarray:
    return np.array([*m.cmd.v_tip, m.cmd.rotate, m.cmd.grip])


# the help text's layout, written out here rather than read from the node: (x, y, z, rotate, grip)
# per key, tip axes in units of --speed, rotate and grip at full scale
LAYOUT = {
    "w": (1, 0, 0, 0, 0),
    "s": (-1, 0, 0, 0, 0),
    "a": (0, 1, 0, 0, 0),
    "d": (0, -1, 0, 0, 0),
    "r": (0, 0, 1, 0, 0),
    "f": (0, 0, -1, 0, 0),
    "q": (0, 0, 0, 1, 0),
    "e": (0, 0, 0, -1, 0),
    "g": (0, 0, 0, 0, 1),
    "h": (0, 0, 0, 0, -1),
}


def expected(key: str, speed: float = SPEED) -> np.ndarray:
    return np.array(LAYOUT[key], dtype=float) * [speed, speed, speed, 1.0, 1.0]


@pytest.fixture(scope="module")
def session():
    port = free_port()
    with zenoh.open(_listen_conf(port)) as s:
        yield s, port


def _start(session, crane_id: str) -> Keyboard:
    s, port = session
    kb = Keyboard(s, port, crane_id)  # its own key prefix: nodes running side by side stay apart
    try:
        kb.wait(released, what="the first (released) command")  # the link is up, the loop runs
    except BaseException:
        kb.close()
        raise
    return kb


@pytest.fixture(scope="module")
def kb(session):
    kb = _start(session, "kb1")
    yield kb
    kb.close()


@pytest.fixture
def idle_kb(kb):
    kb.idle()
    yield kb


def test_the_terminal_is_in_cbreak_mode_while_it_runs_and_the_help_is_shown(idle_kb):
    lflag = termios.tcgetattr(idle_kb.slave)[3]
    assert (
        not lflag & termios.ICANON and not lflag & termios.ECHO
    )  # keys arrive one by one, unechoed
    assert lflag & termios.ISIG  # Ctrl-C still raises SIGINT
    assert "deadman" in idle_kb.output() and "Ctrl-C quits" in idle_kb.output()


def test_each_movement_key_drives_its_axis_with_its_sign_and_the_set_speed(idle_kb):
    before = np.zeros(5)
    for key in "wsadrfqegh":  # each pressed while the previous one still holds the deadman
        n = idle_kb.type(key)
        _, m = idle_kb.wait(
            lambda m, b=before: m.deadman and not np.allclose(axes(m), b),
            start=n,
            what=f"a new deadman command after {key!r}",
        )
        # the first new command is the new key's alone: a new key replaces the previous one
        np.testing.assert_allclose(axes(m), expected(key), err_msg=f"key {key!r}")
        before = axes(m)
    idle_kb.idle()


def test_a_press_holds_the_deadman_for_hold_seconds_then_releases_to_zero(idle_kb):
    t_press = time.time()  # the node reads the key no earlier, and stamps with time.time()
    n = idle_kb.type("r")
    i, first = idle_kb.wait(lambda m: m.deadman, start=n, what="a deadman command")
    j, rel = idle_kb.wait(lambda m: not m.deadman, start=i, what="the release")
    held = idle_kb.msgs(start=i)[: j - i]
    assert held and all(np.allclose(axes(m), expected("r")) for m in held)
    assert released(rel)
    assert rel.stamp >= t_press + HOLD - 0.02, "released before the hold time"
    assert rel.stamp - first.stamp <= HOLD + 1.0, "not released within the hold time (+ load)"
    idle_kb.wait(lambda m: True, start=j + 3, what="commands after the release")
    assert all(released(m) for m in idle_kb.msgs(start=j)), "it stays released without a key"


def test_key_repeat_keeps_the_deadman_held(idle_kb):
    for _ in range(3):  # a retry only where this process stalled longer than a hold between repeats
        idle_kb.idle()
        n, writes = idle_kb.mark(), []
        while not writes or writes[-1] - writes[0] < 2 * HOLD:  # auto-repeat, well inside the hold
            writes.append(time.time())
            idle_kb.type("a")
            time.sleep(0.04)
        if max(np.diff(writes)) < HOLD - 0.05:
            break
    i, first = idle_kb.wait(lambda m: m.deadman, start=n, what="a deadman command")
    j, rel = idle_kb.wait(lambda m: not m.deadman, start=i, what="the release")
    held = idle_kb.msgs(start=i)[: j - i]
    assert all(np.allclose(axes(m), expected("a")) for m in held)
    # no release between the first repeat and one hold time after the last
    assert rel.stamp >= writes[-1] + HOLD - 0.02, (rel.stamp - writes[-1], rel.stamp - first.stamp)


def test_keys_that_arrive_together_are_all_handled_at_once(idle_kb):
    # a loaded machine or a fast typist delivers several bytes in one read; none may wait
    # in a buffer for the next key press
    n_mode, n_estop = idle_kb.mark("mode"), idle_kb.mark("estop")
    n = idle_kb.type("wd")
    _, m = idle_kb.wait(
        lambda m: m.deadman and m.cmd.v_tip[1] < 0, start=n, what="the second key's command"
    )
    np.testing.assert_allclose(axes(m), expected("d"))
    idle_kb.type("m ")
    idle_kb.wait(lambda m: True, key="mode", start=n_mode, what="a mode change")
    idle_kb.wait(lambda m: True, key="estop", start=n_estop, what="an e-stop")
    idle_kb.type("b")
    idle_kb.wait(lambda m: m is False, key="estop", start=n_estop, what="an e-stop reset")
    idle_kb.idle()


def test_mode_key_cycles_and_estop_keys_latch_and_reset(idle_kb):
    n_mode, n_estop = idle_kb.mark("mode"), idle_kb.mark("estop")
    for k in "mmm":
        idle_kb.type(k)
        idle_kb.wait_consumed()
    modes = [
        idle_kb.wait(lambda m: True, key="mode", start=n_mode + i, what="a mode")[1]
        for i in range(3)
    ]
    assert sorted(modes) == ["auto", "manual", "shared"]  # one full cycle, each mode once
    idle_kb.type(" ")
    _, latch = idle_kb.wait(lambda m: True, key="estop", start=n_estop, what="an e-stop")
    idle_kb.type("b")
    _, reset = idle_kb.wait(lambda m: True, key="estop", start=n_estop + 1, what="an e-stop reset")
    assert latch is True and reset is False
    assert "E-STOP latched" in idle_kb.output()


def test_speed_keys_scale_the_tip_speed(idle_kb):
    n = idle_kb.type("c")
    idle_kb.wait_consumed()
    n = idle_kb.type("w")
    _, m = idle_kb.wait(lambda m: m.deadman, start=n, what="a faster command")
    np.testing.assert_allclose(axes(m), expected("w", SPEED * 1.25))
    idle_kb.type("z")
    idle_kb.wait_consumed()
    n = idle_kb.type("s")
    _, m = idle_kb.wait(
        lambda m: m.deadman and m.cmd.v_tip[0] < 0, start=n, what="a command at the old speed"
    )
    np.testing.assert_allclose(axes(m), expected("s", SPEED * 1.25 * 0.8))
    assert "speed 0.50 m/s" in idle_kb.output()
    idle_kb.idle()


def test_unknown_keys_do_nothing(idle_kb):
    n, n_mode, n_estop = idle_kb.mark(), idle_kb.mark("mode"), idle_kb.mark("estop")
    for keys in ("xW1\t\x04é", "\x1b[A"):  # ..., Ctrl-D, a non-ASCII letter; an arrow key
        idle_kb.type(keys)
        idle_kb.wait_consumed()
    assert all(released(m) for m in idle_kb.msgs(start=n))
    assert idle_kb.msgs("mode", n_mode) == [] and idle_kb.msgs("estop", n_estop) == []
    assert idle_kb.proc.poll() is None
    n = idle_kb.type("g")  # and the node still answers
    _, m = idle_kb.wait(lambda m: m.deadman, start=n, what="a command after the unknown keys")
    np.testing.assert_allclose(axes(m), expected("g"))
    idle_kb.idle()


def test_ctrl_c_quits_cleanly_and_restores_the_terminal(session):
    kb = _start(session, "kb2")
    try:
        assert termios.tcgetattr(kb.slave) != kb.tty_before  # cbreak while it runs
        n = kb.type("w")
        kb.wait(lambda m: m.deadman, start=n, what="a deadman command")
        assert kb.ctrl_c() == 0, kb.output()  # Ctrl-C while a key holds the deadman
        assert termios.tcgetattr(kb.slave) == kb.tty_before
        assert "Traceback" not in kb.output(), kb.output()
    finally:
        kb.close()


def test_without_a_terminal_it_says_so_and_exits():
    p = subprocess.run(
        [sys.executable, "-m", "craneassist.bridge.nodes", "operator"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2, p.stderr
    assert "terminal" in p.stderr and "--profile" in p.stderr and "Traceback" not in p.stderr, (
        p.stderr
    )
