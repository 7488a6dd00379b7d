"""Running policies in the grasping env: one episode loop and one worker pool.

:func:`run_episode` runs one episode and returns its record; :class:`WorkerPool` runs tasks
on worker processes that each build their state (an env and a policy) once;
:func:`run_specs` runs a policy's evaluation episodes on such a pool; :mod:`.summary` adds
the records up. ``craneassist eval`` (:mod:`craneassist.rollout.evaluate`) writes an
evaluation's records, summary and figures.
"""

from __future__ import annotations

from craneassist.rollout.episode import (
    ACTION_PARTS,
    EPISODE_KEYS,
    ActionNoise,
    EpisodeSpec,
    PolicyEnv,
    Recorder,
    check_policy,
    episode_specs,
    load_for_env,
    logs_range,
    parse_logs,
    run_episode,
    run_specs,
)
from craneassist.rollout.pool import RemoteTraceback, WorkerPool
from craneassist.rollout.summary import (
    format_summary,
    plot_summary,
    read_records,
    summarize,
    wilson_interval,
)

__all__ = [
    "ACTION_PARTS",
    "EPISODE_KEYS",
    "ActionNoise",
    "EpisodeSpec",
    "PolicyEnv",
    "Recorder",
    "RemoteTraceback",
    "WorkerPool",
    "check_policy",
    "episode_specs",
    "format_summary",
    "load_for_env",
    "logs_range",
    "parse_logs",
    "plot_summary",
    "read_records",
    "run_episode",
    "run_specs",
    "summarize",
    "wilson_interval",
]
