"""The ``craneassist`` command: one argparse tree over every sub-command.

Each leaf command lives in its own module, which exposes ``configure(parser)`` and
``run(args) -> int`` (see :mod:`craneassist.argtypes`). The tree lists every command, but a
leaf's module is imported, and its options added, only when that leaf is the one asked for:
``craneassist --help`` and ``craneassist train --help`` import nothing heavy.

Exit codes: 0 success, 2 bad input (the option or the problem named in one line), 130
interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import sys
from dataclasses import dataclass

from craneassist.argtypes import HelpFormatter, description

PROG = "craneassist"
DESCRIPTION = (
    "A Cartesian grasp-assist controller for forestry cranes: a crane model and velocity "
    "resolver, a PyBullet grasping environment with a virtual camera, learned and scripted "
    "policies, and a Zenoh bridge for shared control."
)


@dataclass(frozen=True)
class Command:
    """One leaf of the tree: its words, the module that implements it and a one-line help."""

    words: tuple[str, ...]
    module: str
    help: str


COMMANDS: tuple[Command, ...] = (
    Command(("demo",), "craneassist.demo", "Run the best shipped policy on evaluation piles."),
    Command(("eval",), "craneassist.rollout.evaluate", "Evaluate a policy on many piles."),
    Command(
        ("compare",),
        "craneassist.rollout.compare",
        "Compare evaluation runs on the same episodes.",
    ),
    Command(("train",), "craneassist.learning.cli", "Train a grasping agent from a config."),
    Command(
        ("piles", "generate"), "craneassist.sim.library_cli:Generate", "Generate a pile library."
    ),
    Command(("piles", "info"), "craneassist.sim.library_cli:Info", "Summarise a pile library."),
    Command(("piles", "render"), "craneassist.sim.library_cli:Render", "Draw one pile to a PNG."),
    Command(("study", "perturb"), "craneassist.studies.perturb", "Offset the target over a grid."),
    Command(
        ("study", "noise-eval"),
        "craneassist.studies.noise_eval",
        "Evaluate with noise on one observation at a time.",
    ),
    Command(
        ("study", "sensitivity"),
        "craneassist.studies.sensitivity",
        "Measure each action's change under observation noise.",
    ),
    Command(
        ("study", "retrain"), "craneassist.studies.retrain", "Retrain with observation variants."
    ),
    Command(
        ("study", "straight-line"),
        "craneassist.studies.straight_line",
        "Drive the tip along a straight line at full demand, coordinated and per joint.",
    ),
    Command(("bridge", "sim"), "craneassist.bridge.nodes.sim", "Run the simulated crane node."),
    Command(("bridge", "agent"), "craneassist.bridge.nodes.agent", "Run the agent node."),
    Command(
        ("bridge", "operator"),
        "craneassist.bridge.nodes.operator",
        "Run the operator node (keyboard or script).",
    ),
    Command(
        ("bridge", "mixer"),
        "craneassist.bridge.nodes.mixer",
        "Run the mixer: arbitration and geo-fence.",
    ),
    Command(
        ("bridge", "all"),
        "craneassist.bridge.nodes.launcher",
        "Run every node on loopback with a scripted take-over.",
    ),
    Command(
        ("bridge", "keys"),
        "craneassist.bridge.keys",
        "Write a CA and one certificate per node role.",
    ),
    Command(
        ("bridge", "view"),
        "craneassist.view.bridge",
        "Watch a running bridge in the 3D viewer.",
    ),
    Command(
        ("bench", "resolver"),
        "craneassist.benchmarks.resolver",
        "Time the resolver per backend against pink.",
    ),
    Command(
        ("bench", "vcam"),
        "craneassist.benchmarks.vcam",
        "Time the virtual camera against PyBullet's renderer.",
    ),
    Command(
        ("bench", "sim"),
        "craneassist.benchmarks.sim",
        "Time the simulated world against bare physics.",
    ),
    Command(
        ("bench", "env"),
        "craneassist.benchmarks.env",
        "Time the grasping env's step and its parts.",
    ),
    Command(
        ("bench", "fence"),
        "craneassist.benchmarks.fence",
        "Drive an adversarial operator at the fence and report the closest approaches.",
    ),
    Command(
        ("bench", "bridge"),
        "craneassist.benchmarks.bridge",
        "Time the Zenoh command round trip and the mixer.",
    ),
)

GROUPS: dict[str, str] = {
    "piles": "Generate or summarise pile libraries.",
    "study": "The paper's studies of why the agent works.",
    "bridge": "Zenoh nodes for shared control of the crane.",
    "bench": "Benchmarks that print their figures.",
}


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _usable(cmd: Command) -> bool:
    return _installed(cmd.module.partition(":")[0])


def _implementation(cmd: Command):
    """The module (or the ``module:attr`` object) that has the leaf's configure and run."""
    module, _, attr = cmd.module.partition(":")
    found = importlib.import_module(module)
    return getattr(found, attr) if attr else found


def _verbosity() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv: debug)")
    common.add_argument(
        "-q", "--quiet", action="count", default=0, help="log only warnings and errors"
    )
    return common


def _selected(argv: list[str]) -> Command | None:
    """The leaf whose words begin ``argv`` (options may not come between the words)."""
    for cmd in COMMANDS:
        if tuple(argv[: len(cmd.words)]) == cmd.words:
            return cmd
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole tree; only the leaf that ``argv`` selects is configured (its module imported)."""
    chosen = _selected(list(argv or []))
    common = _verbosity()
    root = argparse.ArgumentParser(
        prog=PROG,
        description=DESCRIPTION,
        formatter_class=HelpFormatter,
        parents=[common],
    )
    from craneassist import __version__

    root.add_argument("-V", "--version", action="version", version=f"{PROG} {__version__}")
    root.set_defaults(_parser=root)
    top = root.add_subparsers(title="commands", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for cmd in COMMANDS:
        if not _usable(cmd):
            continue
        where = top
        if len(cmd.words) == 2:
            group = cmd.words[0]
            if group not in groups:
                gp = top.add_parser(
                    group,
                    help=GROUPS[group],
                    description=GROUPS[group],
                    formatter_class=HelpFormatter,
                    parents=[common],
                )
                gp.set_defaults(_parser=gp)
                groups[group] = gp.add_subparsers(title="commands", metavar="COMMAND")
            where = groups[group]
        leaf = where.add_parser(
            cmd.words[-1],
            help=cmd.help,
            description=cmd.help,
            formatter_class=HelpFormatter,
            parents=[common],
        )
        leaf.set_defaults(_parser=leaf, _command=cmd)
        if cmd is chosen:
            impl = _implementation(cmd)
            leaf.description = description(impl.__doc__) or cmd.help
            impl.configure(leaf)
    return root


def _configure_logging(verbose: int, quiet: int) -> None:
    level = logging.INFO - 10 * verbose + 10 * quiet
    logging.basicConfig(
        level=max(logging.DEBUG, min(level, logging.ERROR)), format="%(name)s: %(message)s"
    )
    if level > logging.DEBUG:  # third-party chatter only when asked for
        for name in ("matplotlib", "PIL", "zenoh", "urllib3", "h5py"):
            logging.getLogger(name).setLevel(max(level, logging.WARNING))


def main(argv: list[str] | None = None) -> int:
    """Run the command ``argv`` (default: ``sys.argv[1:]``) and return its exit code."""
    try:
        code = _main(list(sys.argv[1:] if argv is None else argv))
        sys.stdout.flush()
    except BrokenPipeError:  # `craneassist ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    return code


def _fail(cmd: Command, exc: BaseException) -> int:
    if isinstance(exc, KeyboardInterrupt):
        print("\ninterrupted", file=sys.stderr)
        return 130
    print(f"{PROG} {' '.join(cmd.words)}: error: {exc}", file=sys.stderr)
    return 2


_LOUDER = {"-v": 1, "--verbose": 1, "-vv": 2, "-vvv": 3}
_QUIETER = {"-q": 1, "--quiet": 1, "-qq": 2}


def _main(argv: list[str]) -> int:
    louder = quieter = 0
    while argv and argv[0] in _LOUDER.keys() | _QUIETER.keys():  # `craneassist -v eval ...`
        louder += _LOUDER.get(argv[0], 0)
        quieter += _QUIETER.get(argv[0], 0)
        argv = argv[1:]
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    args.verbose += louder
    args.quiet += quieter
    command: Command | None = getattr(args, "_command", None)
    if command is None:  # the root or a group without its sub-command
        args._parser.print_help(sys.stderr)
        return 2
    _configure_logging(args.verbose, args.quiet)
    try:
        return int(_implementation(command).run(args) or 0)
    except (ValueError, KeyboardInterrupt) as exc:  # every input error is a ValueError
        return _fail(command, exc)


if __name__ == "__main__":
    sys.exit(main())
