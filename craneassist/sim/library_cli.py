"""``craneassist piles generate|info|render``: make, summarise and draw pile libraries.

A pile library (``.npz``) holds settled piles with their terrain and frozen camera
reconstruction, so that evaluations and training runs see the same piles. ``train`` and
``eval`` name the libraries shipped with the package.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from craneassist.argtypes import nonnegative_int, positive_int


def _library_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="library file, or 'train' / 'eval' for the shipped ones")


class Generate:
    """Generate N settled piles from a seed into an ``.npz`` library."""

    @staticmethod
    def configure(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--n", type=positive_int, required=True, help="number of piles")
        parser.add_argument("--seed", type=nonnegative_int, required=True, help="library seed")
        parser.add_argument("--out", type=Path, required=True, help="output file (.npz)")
        parser.add_argument(
            "--min-logs", type=positive_int, default=2, help="fewest logs a pile has"
        )
        parser.add_argument("--max-logs", type=positive_int, default=5, help="most logs a pile has")
        parser.add_argument(
            "--split", default="custom", help="name stored in the library (train, eval, ...)"
        )
        parser.add_argument(
            "--workers",
            type=positive_int,
            default=2,
            help="worker processes (the library is the same for any number)",
        )
        parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from craneassist.errors import InvalidInput
        from craneassist.sim.library import format_summary, generate_library

        if args.min_logs > args.max_logs:
            raise InvalidInput(
                f"--min-logs {args.min_logs} is more than --max-logs {args.max_logs}"
            )
        lib = generate_library(
            args.n,
            args.seed,
            (args.min_logs, args.max_logs),
            args.split,
            progress=not args.no_progress,
            workers=args.workers,
        )
        out = lib.save(args.out)
        print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
        print(format_summary(lib, str(out)))
        return 0


class Info:
    """Summarise a pile library: piles per size, settle times, discards."""

    @staticmethod
    def configure(parser: argparse.ArgumentParser) -> None:
        _library_arg(parser)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from craneassist.sim.library import format_summary, load_library

        print(format_summary(load_library(args.file), args.file))
        return 0


class Render:
    """Draw one pile of a library to a PNG."""

    @staticmethod
    def configure(parser: argparse.ArgumentParser) -> None:
        _library_arg(parser)
        parser.add_argument("--index", type=nonnegative_int, default=0, help="pile to draw")
        parser.add_argument("--out", type=Path, required=True, help="output PNG")
        parser.add_argument("--size", type=positive_int, default=640, help="image width [px]")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        from craneassist.errors import InvalidInput
        from craneassist.sim.library import load_library
        from craneassist.sim.pile_render import render_pile_png

        lib = load_library(args.file)
        if not args.index < len(lib):
            raise InvalidInput(f"--index {args.index} outside 0..{len(lib) - 1}")
        print(f"wrote {render_pile_png(lib[args.index], args.out, width=args.size)}")
        return 0
