"""Run the nodes of the Zenoh bridge: the simulated crane, a policy agent, an operator and
the mixer, each in its own process, or all of them on one machine.

Every node opens one zenoh session and closes it cleanly on Ctrl-C (SIGINT) or SIGTERM.
The wire format, the roles and the safety behaviour are described in docs/bridge.md.
"""

from __future__ import annotations

import argparse
import importlib

from craneassist.argtypes import HelpFormatter, description

#: ``craneassist bridge <node>``: the module of each command and its one-line help
COMMANDS: dict[str, tuple[str, str]] = {
    "mixer": (
        "craneassist.bridge.nodes.mixer",
        "arbiter + whole-crane fence: cmd/operator, cmd/agent -> cmd/out",
    ),
    "operator": (
        "craneassist.bridge.nodes.operator",
        "keyboard teleop or a scripted operator profile",
    ),
    "agent": (
        "craneassist.bridge.nodes.agent",
        "run a policy on camera + state, publish cmd/agent",
    ),
    "sim": (
        "craneassist.bridge.nodes.sim",
        "simulated crane: apply cmd/out, publish state, camera and terrain",
    ),
    "view": (
        "craneassist.view.bridge",
        "live 3D view in Rerun of state, cmd/* and camera",
    ),
    "keys": ("craneassist.bridge.keys", "make a CA and one certificate per role for --tls"),
    "all": (
        "craneassist.bridge.nodes.launcher",
        "mixer, sim, agent and a scripted operator as processes",
    ),
}


def configure(parser: argparse.ArgumentParser) -> None:
    """One sub-command per node, each configured by its module's ``configure``."""
    sub = parser.add_subparsers(dest="node", required=True, metavar="NODE")
    for name, (module, text) in COMMANDS.items():
        mod = importlib.import_module(module)
        sp = sub.add_parser(
            name, help=text, description=description(mod.__doc__), formatter_class=HelpFormatter
        )
        mod.configure(sp)
        sp.set_defaults(run_node=mod.run)


def run(args: argparse.Namespace) -> int:
    """Run the chosen node's ``run``."""
    return int(args.run_node(args) or 0)


def main(argv: list[str] | None = None) -> int:
    """``craneassist bridge NODE [options]``."""
    parser = argparse.ArgumentParser(
        prog="craneassist bridge", description=description(__doc__), formatter_class=HelpFormatter
    )
    configure(parser)
    return run(parser.parse_args(argv))
