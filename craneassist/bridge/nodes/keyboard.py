"""Terminal teleop for the operator node: single key presses, a deadman held per press."""

from __future__ import annotations

import logging
import os
import select
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from craneassist.errors import InvalidInput

if TYPE_CHECKING:
    from craneassist.bridge.config import TransportConfig

log = logging.getLogger(__name__)

#: teleop_twist_keyboard style: key -> (axis index, sign); axes x, y, z, rotate, grip
KEYS = {
    "w": (0, 1),
    "s": (0, -1),
    "a": (1, 1),
    "d": (1, -1),
    "r": (2, 1),
    "f": (2, -1),
    "q": (3, 1),
    "e": (3, -1),
    "g": (4, 1),
    "h": (4, -1),
}
HELP = """craneassist teleop: hold a key to move, the crane stops when you let go (deadman).
  w/s  +x/-x     a/d  +y/-y     r/f  up/down      q/e  rotate     g/h  close/open grip
  z/c  slower/faster   m  cycle mode (manual, auto, shared)   space  e-stop   b  reset e-stop
  Ctrl-C quits"""
MODES = ("manual", "auto", "shared")
#: the loop's poll period, and so its publish period while idle [s]
POLL = 0.05


def run_operator_keyboard(tc: TransportConfig, speed: float = 0.5, hold: float = 0.25) -> int:
    """Terminal teleop: a movement key holds the deadman for ``hold`` [s] (key repeat keeps
    it); ``speed`` is the tip speed of a movement key [m/s]. Prints the key help and each
    setting change to the terminal it reads. Returns 0 on Ctrl-C or end of input.

    Raises:
        InvalidInput: stdin is not a terminal (use a scripted profile there).
    """
    import termios
    import tty

    from craneassist.bridge import schema
    from craneassist.bridge.nodes.diag import DiagReporter
    from craneassist.bridge.nodes.transport import (
        StopSignal,
        announce,
        open_session,
        reset_key,
        session_config,
    )
    from craneassist.kinematics.types import TipCommand

    fd = sys.stdin.fileno()
    try:
        old = termios.tcgetattr(fd)
    except termios.error:
        raise InvalidInput(
            "keyboard teleop needs a terminal on stdin; give --profile FILE for a scripted operator"
        ) from None
    stop = StopSignal().event

    def say(text: str) -> None:
        print(f"\r{text}", end="", flush=True)

    print(HELP)
    try:
        tty.setcbreak(fd)
        with open_session(session_config(tc)) as session:
            pub = session.declare_publisher(tc.key("cmd/operator"), express=True)
            mode_pub = session.declare_publisher(tc.key("mode"))
            estop_pub = session.declare_publisher(tc.key("estop"))
            reset_pub = session.declare_publisher(tc.key(reset_key(tc)))
            announce(tc, "operator")
            counters = schema.DropCounter()
            diag = DiagReporter(session, tc.key("diag/operator"), "operator", counters)
            axes, held_until, mode_i = np.zeros(5), 0.0, 1
            seq = 0  # the number of the next cmd/operator message
            while not stop.is_set():
                diag.tick()
                r, _, _ = select.select([fd], [], [], POLL)
                now = time.monotonic()
                # os.read, not sys.stdin.read(1): the text layer buffers what else was pending
                # (a key burst under load, an escape sequence), and select cannot see that buffer
                data = os.read(fd, 1024) if r else b""
                if r and not data:  # end of input: the terminal went away
                    break
                for ch in data.decode("utf-8", "replace"):
                    if ch in KEYS:
                        i, sgn = KEYS[ch]
                        axes[:] = 0.0
                        axes[i] = sgn * (speed if i < 3 else 1.0)
                        held_until = now + hold
                    elif ch in ("z", "c"):
                        speed = float(np.clip(speed * (0.8 if ch == "z" else 1.25), 0.05, 1.5))
                        say(f"speed {speed:.2f} m/s   ")
                    elif ch == "m":
                        mode_i = (mode_i + 1) % 3
                        mode_pub.put(schema.encode_mode(MODES[mode_i]))
                        say(f"mode {MODES[mode_i]}      ")
                    elif ch == " ":
                        estop_pub.put(schema.encode_estop(True))
                        say("E-STOP latched   ")
                    elif ch == "b":
                        reset_pub.put(schema.encode_estop(False))
                        say("e-stop reset     ")
                deadman = now < held_until
                cmd = (
                    TipCommand(v_tip=axes[:3], rotate=axes[3], grip=axes[4])
                    if deadman
                    else TipCommand()
                )
                pub.put(schema.encode_command(cmd, time.time(), deadman=deadman, seq=seq))
                counters.count("published")
                seq += 1
            diag.close()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
    return 0
