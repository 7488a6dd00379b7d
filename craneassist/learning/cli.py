"""Train a grasping agent: demonstrations, behaviour cloning, DAgger and PPO stages, as the
settings say. It also reports finished runs, averages checkpoints and scales a checkpoint's
grip.

The settings are the defaults, then ``--config FILE`` (JSON), then the flags, then each
``--set KEY=VALUE`` in order (see :class:`craneassist.learning.config.TrainConfig`). The run
writes its checkpoints, ``evals.jsonl``, ``train.log`` and ``training.png`` into ``--out``.
The recipe, ``--config configs/recipe.json``, is a staged run (one folder per stage, a stages
record, the final checkpoint ``ppo.zip``) that the same command again continues after an
interruption (:mod:`craneassist.learning.recipe`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from craneassist.argtypes import HelpFormatter, description, nonnegative_int
from craneassist.errors import InvalidInput

#: the flags that set a setting of the same name (after --config, before --set)
FLAG_SETTINGS = ("seed", "bc_demos", "dagger", "ppo_steps", "workers")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add ``craneassist train``'s options to ``parser``."""
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/train"),
        help="the run's folder; with --average or --grip-gain, the FILE.zip to write",
    )
    parser.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help="seed of everything random in the run (default: the config's seed)",
    )
    parser.add_argument(
        "--bc-demos",
        type=nonnegative_int,
        default=None,
        help="teacher episodes to clone, 0 for none (default: the config's bc_demos)",
    )
    parser.add_argument(
        "--dagger",
        type=nonnegative_int,
        default=None,
        help="DAgger rounds after cloning (default: the config's dagger)",
    )
    parser.add_argument(
        "--ppo-steps",
        type=nonnegative_int,
        default=None,
        help="PPO environment steps after cloning (default: the config's ppo_steps)",
    )
    parser.add_argument(
        "--workers",
        type=nonnegative_int,
        default=None,
        help="processes for demonstrations and evaluations, 0 for one per core "
        "(default: the config's workers)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="JSON file of settings (nested sections as objects)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting, e.g. ppo.learning_rate=1e-4 (repeatable)",
    )
    parser.add_argument(
        "--resume", type=Path, default=None, help="continue PPO from this checkpoint"
    )
    parser.add_argument(
        "--report",
        nargs="+",
        default=None,
        metavar="RUN",
        help="print the learning-efficiency table of finished runs and exit; "
        "RUN1+RUN2 counts a run resumed from RUN1 on from RUN1's end",
    )
    parser.add_argument(
        "--curve",
        type=Path,
        default=None,
        metavar="PNG",
        help="with --report: also draw the runs' success against env steps and wall-clock "
        "into this PNG",
    )
    parser.add_argument(
        "--average",
        type=Path,
        nargs="+",
        default=None,
        metavar="CKPT",
        help="write --out FILE.zip: the checkpoints' weights averaged, and exit",
    )
    parser.add_argument(
        "--grip-gain",
        nargs=2,
        default=None,
        metavar=("CKPT", "K"),
        help="write --out FILE.zip: CKPT with its grip output multiplied by K, and exit",
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``craneassist train`` command line on its own."""
    parser = argparse.ArgumentParser(
        prog="craneassist train", description=description(__doc__), formatter_class=HelpFormatter
    )
    configure(parser)
    return parser


def config_from_args(args: argparse.Namespace):
    """The run's settings from a parsed command line: the defaults, then ``--config``, then the
    flags, then each ``--set`` in order (a misspelt key or a bad value is refused here)."""
    from craneassist.learning.config import TrainConfig, apply_overrides, config_from_file

    pairs = config_from_file(args.config) if args.config else []
    for key in FLAG_SETTINGS:
        value = getattr(args, key)
        if value is not None:
            pairs.append(f"{key}={value}")
    return apply_overrides(TrainConfig(), pairs + args.set)


def run(args: argparse.Namespace) -> int:
    """Do what the parsed command line asks for; returns the exit code."""
    if args.grip_gain:
        from craneassist.learning.checkpoint import scale_grip

        ckpt, k = args.grip_gain
        try:
            gain = float(k)
        except ValueError:
            raise InvalidInput(f"--grip-gain needs a number K, got {k!r}") from None
        path = scale_grip(Path(ckpt), gain, args.out)
        print(f"grip gain {gain:g}: {path}")
        return 0
    if args.average:
        from craneassist.learning.checkpoint import average_checkpoints

        path = average_checkpoints(args.average, args.out)
        print(f"averaged {len(args.average)} checkpoints: {path}")
        return 0
    if args.report:
        from craneassist.learning.report import efficiency_table, plot_curves

        print("\n".join(efficiency_table(args.report)))
        if args.curve is not None:
            print(f"curve: {plot_curves(args.report, args.curve)}")
        return 0
    if args.curve is not None:
        raise InvalidInput("--curve draws the runs of --report RUN...: give --report")
    cfg = config_from_args(args)
    if not cfg.clones and cfg.ppo_steps == 0:
        raise InvalidInput(
            "nothing to train: give --bc-demos N (or --set bc_data=FILE) and/or --ppo-steps N"
        )
    from craneassist.learning.pipeline import train

    result = train(cfg, args.out, args.resume, command_line(args))
    print(f"{'final' if cfg.staged else 'best'} checkpoint: {result}")
    return 0


def command_line(args: argparse.Namespace) -> str:
    """The ``craneassist train`` command line of a parsed training run, as a shell line."""
    import shlex

    parts = ["craneassist", "train"]
    if args.config:
        parts += ["--config", str(args.config)]
    for key in FLAG_SETTINGS:
        if getattr(args, key) is not None:
            parts += [f"--{key.replace('_', '-')}", str(getattr(args, key))]
    parts += ["--out", str(args.out)]
    if args.resume:
        parts += ["--resume", str(args.resume)]
    for kv in args.set:
        parts += ["--set", kv]
    return shlex.join(parts)


def main(argv: list[str] | None = None) -> int:
    """``craneassist train`` on its own: parse ``argv`` and :func:`run` it."""
    return run(build_parser().parse_args(argv))
