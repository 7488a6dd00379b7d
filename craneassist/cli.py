"""The ``craneassist`` command. Each subcommand lives in its own module and parses its own
arguments (``main(argv) -> int``); this file only dispatches, so ``craneassist --help``
stays fast and imports nothing heavy."""

from __future__ import annotations

import importlib
import importlib.util
import sys

# (words, module, help): the module's ``main(argv)`` receives the remaining arguments.
COMMANDS: list[tuple[tuple[str, ...], str, str]] = [
    (("demo",), "craneassist.demo", "run the best shipped policy on evaluation piles (main job)"),
    (("eval",), "craneassist.policies.evaluate", "evaluate a policy on fresh or library piles"),
    (("train",), "craneassist.policies.train", "train the PPO grasping agent (BC warm start)"),
    (("piles",), "craneassist.sim.library", "generate or summarise a pile library"),
    (("study",), "craneassist.studies", "the paper's studies: perturb, noise-eval, sensitivity, retrain"),
    (("bridge",), "craneassist.bridge.nodes", "Zenoh nodes: sim, agent, operator, mixer"),
    (("bench", "resolver"), "craneassist.benchmarks.resolver", "resolver latency per backend vs pink"),
    (("bench", "vcam"), "craneassist.benchmarks.vcam", "virtual camera render time vs PyBullet"),
    (("bench", "sim"), "craneassist.benchmarks.sim", "simulated world control steps/s vs bare physics"),
    (("bench", "env"), "craneassist.benchmarks.env", "grasping env steps/s and time shares"),
    (("bench", "bridge"), "craneassist.benchmarks.bridge", "Zenoh command round trip and mixer cost"),
]


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def _usage(prefix: tuple[str, ...] = ()) -> str:
    lines = ["usage: craneassist " + " ".join(prefix) + (" " if prefix else "") + "COMMAND [ARGS]", ""]
    lines.append("commands:")
    for words, module, text in COMMANDS:
        if words[: len(prefix)] != prefix:
            continue
        if not _available(module):
            continue
        lines.append(f"  {' '.join(words):<18} {text}")
    lines.append("")
    lines.append("Run 'craneassist COMMAND --help' for a command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("--version", "-V"):
        from craneassist import __version__

        print(f"craneassist {__version__}")
        return 0
    best = None
    for words, module, _ in COMMANDS:
        if tuple(argv[: len(words)]) == words and _available(module):
            if best is None or len(words) > len(best[0]):
                best = (words, module)
    if best is None:
        prefix = tuple(argv[:1]) if argv and any(w[0] == argv[0] for w, _, _ in COMMANDS) else ()
        if argv and argv[0] not in ("-h", "--help") and not prefix:
            print(f"craneassist: unknown command {argv[0]!r}\n", file=sys.stderr)
            print(_usage(), file=sys.stderr)
            return 2
        if prefix and len(argv) > 1 and argv[1] not in ("-h", "--help"):
            print(f"craneassist: unknown command {' '.join(argv[:2])!r}\n", file=sys.stderr)
            print(_usage(prefix), file=sys.stderr)
            return 2
        print(_usage(prefix))
        return 0
    words, module = best
    mod = importlib.import_module(module)
    try:
        return int(mod.main(argv[len(words) :]) or 0)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except ValueError as exc:  # every craneassist input error is a ValueError
        print(f"craneassist: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
