"""The evaluation API's former place; everything here lives in :mod:`craneassist.rollout`."""

from __future__ import annotations

from craneassist.rollout import (
    EPISODE_KEYS,
    EpisodeSpec,
    episode_specs,
    format_summary,
    load_for_env,
    parse_logs,
    plot_summary,
    read_records,
    run_episode,
    run_specs,
    summarize,
    wilson_interval,
)
from craneassist.rollout.evaluate import configure, evaluate, main, run

__all__ = [
    "EPISODE_KEYS",
    "EpisodeSpec",
    "configure",
    "episode_specs",
    "evaluate",
    "format_summary",
    "load_for_env",
    "main",
    "parse_logs",
    "plot_summary",
    "read_records",
    "run",
    "run_episode",
    "run_specs",
    "summarize",
    "wilson_interval",
]
