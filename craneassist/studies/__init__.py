"""``craneassist study``: the paper's studies of why the agent works.

- ``perturb``: offset the target over a grid on one pile, heatmap of the actual grasps;
- ``noise-eval``: Gaussian noise on one observation at a time during evaluation;
- ``sensitivity``: noise on one observation at a time over recorded episodes, change of
  each action (overall and by grasp-cycle stage);
- ``retrain``: retrain with the observation variants, lessons passed per variant.

All share the recording format of :mod:`craneassist.studies.recording` and the worker /
Ray runner of :mod:`craneassist.studies.runner`; each writes JSON + PNG to ``--out`` and
continues an interrupted run with ``--resume``.
"""

from __future__ import annotations

import importlib
import sys

STUDIES: dict[str, tuple[str, str]] = {
    "perturb": ("craneassist.studies.perturb", "target offsets over a grid on one pile"),
    "noise-eval": ("craneassist.studies.noise_eval", "noise on one observation during evaluation"),
    "sensitivity": ("craneassist.studies.sensitivity", "action change under observation noise"),
    "retrain": ("craneassist.studies.retrain", "retrain with observation variants"),
}


def usage() -> str:
    lines = ["usage: craneassist study STUDY [ARGS]", "", "studies:"]
    lines += [f"  {name:<12} {text}" for name, (_, text) in STUDIES.items()]
    lines += ["", "Run 'craneassist study STUDY --help' for its options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if argv[0] not in STUDIES:
        from craneassist.errors import UnknownName

        raise UnknownName("study", argv[0], list(STUDIES))
    return int(importlib.import_module(STUDIES[argv[0]][0]).main(argv[1:]) or 0)
