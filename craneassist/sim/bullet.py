"""PyBullet, imported without its banner.

PyBullet's C code prints "pybullet build time: ..." when it is imported (this build writes it
to standard error, file descriptor 2; others print it to standard output). :func:`import_pybullet`
sends file descriptors 1 and 2 to the null device for the import alone, so the line reaches
neither a user's terminal nor a command's piped output or log. Import PyBullet through it
everywhere (``p = import_pybullet()``). While the import runs (once per process, ~0.1 s)
anything another thread writes to those descriptors is lost too.
"""

from __future__ import annotations

import importlib
import os
import sys

from craneassist.errors import MissingExtra


def _flush_c_stdout() -> None:
    """Flush C's stdio buffers (a piped stdout is block-buffered: the banner may sit there)."""
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to call (not seen on Linux/macOS)
        pass


def import_pybullet():
    """The ``pybullet`` module, imported with its build-time banner silenced.

    Raises:
        MissingExtra: pybullet is not installed (the ``sim`` extra).
    """
    mod = sys.modules.get("pybullet")
    if mod is not None:
        return mod
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError):  # no such stream, or a closed one
            pass
    saved: dict[int, int] = {}
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in (1, 2):
                try:
                    saved[fd] = os.dup(fd)
                except OSError:  # no such descriptor: nothing to silence there
                    continue
                os.dup2(null, fd)
        finally:
            os.close(null)
        try:
            return importlib.import_module("pybullet")
        except ImportError as exc:
            raise MissingExtra("pybullet", "sim") from exc
    finally:
        if saved:
            _flush_c_stdout()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
