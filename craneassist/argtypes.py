"""Argument types for the ``craneassist`` command line.

Each is a callable for ``argparse``'s ``type=``: it converts the text or raises
``argparse.ArgumentTypeError``, which argparse reports with the option's name and exit
code 2 before any work starts. Imports nothing but the standard library, so building the
command tree stays fast.

Every command module of the CLI exposes two functions that ``craneassist.cli`` wires into
its single argparse tree::

    def configure(parser: argparse.ArgumentParser) -> None: ...   # add the options
    def run(args: argparse.Namespace) -> int: ...                  # do the work

and a module docstring whose first paragraph, in whole sentences, is the command's
description. A command module imports only the standard library at module level; heavy
packages (torch, pybullet, zenoh, pinocchio) are imported inside ``run``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except (TypeError, ValueError):
        name = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"must be {name}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: episodes, piles, workers)."""
    value = int(_number(text, int))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (a count that may be zero, a seed, an index)."""
    value = int(_number(text, int))
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (rates [Hz], durations [s], speeds)."""
    value = float(_number(text, float))
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value:g}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    value = float(_number(text, float))
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value:g}")
    return value


def unit_interval(text: str) -> float:
    """A finite number in [0, 1] (difficulty, shares, blend factors)."""
    value = float(_number(text, float))
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {value:g}")
    return value


def existing_file(text: str) -> Path:
    """A path to a file that exists."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text!r}")
    return path


#: the URL schemes of a running Rerun viewer or proxy (``--view rerun+http://...``)
VIEW_URL_SCHEMES = ("rerun+http://", "rerun+https://", "rerun://")


def view_target(text: str) -> str:
    """Where a ``--view`` goes: ``web`` (a viewer served on loopback), a ``rerun+http://``
    URL of a running viewer, or an ``.rrd`` recording path."""
    if text == "web" or text.startswith(VIEW_URL_SCHEMES) or Path(text).suffix == ".rrd":
        return text
    raise argparse.ArgumentTypeError(
        f"must be 'web', a rerun+http:// URL or a .rrd path, got {text!r}"
    )


def hydraulics_model(text: str) -> str:
    """A hydraulic model: ``default`` (the bundled crane's) or an existing TOML file."""
    if text == "default" or Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f"must be 'default' or a TOML file, got {text!r}")


def existing_dir(text: str) -> Path:
    """A path to a folder that exists."""
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"no such folder: {text!r}")
    return path


class HelpFormatter(argparse.HelpFormatter):
    """Shows an option's default after its help, unless the help already says it or there is
    none to show (``None``, ``False``, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or "default:" in text
            or default in (None, False, argparse.SUPPRESS)
            or default == []
            or action.nargs == 0
            or not action.option_strings
        ):
            return text
        return text + " (default: %(default)s)"


def description(doc: str | None) -> str:
    """The first paragraph of a module docstring, joined into one text."""
    first = (doc or "").strip().split("\n\n")[0]
    return " ".join(line.strip() for line in first.splitlines())
