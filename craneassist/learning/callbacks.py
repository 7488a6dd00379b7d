"""What runs beside PPO's updates: the paper's curriculum and the stage evaluations.

:class:`CurriculumCallback` (a Stable-Baselines3 callback) raises the training envs'
difficulty in lessons (:class:`~craneassist.learning.config.CurriculumConfig`);
:class:`StageEval` saves and evaluates a checkpoint every so many PPO steps. Every evaluation
runs its episodes through :func:`craneassist.rollout.run_episode`, the loop of ``craneassist
eval``; :func:`evaluate_success` is the evaluation after each stage, on held-out piles.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import require
from craneassist.learning.config import CurriculumConfig, TrainConfig, env_config
from craneassist.policies.base import Policy

_cb = require("stable_baselines3.common.callbacks", "rl")
log = logging.getLogger(__name__)


class ModelPolicy(Policy):
    """An SB3 model's deterministic action (``model.predict``, float32, clipped to the action
    box) behind the Policy interface, stepped exactly as SB3 gives it."""

    def __init__(self, model, tip_speed: float):
        self.model = model
        self.tip_speed = float(tip_speed)

    def action(self, obs: Any, info: dict | None = None) -> np.ndarray:
        return self.model.predict(obs, deterministic=True)[0]

    def act(self, obs: Any, info: dict | None = None):
        from craneassist.kinematics.types import command_from_action

        return command_from_action(self.action(obs, info), self.tip_speed)


def evaluate_model(model, env, episodes: int, difficulty: float, seed: int) -> tuple[float, float]:
    """Mean return and success rate of ``model``'s deterministic actions on ``env``: episode
    ``i`` from reset seed ``seed + i`` at ``difficulty`` (the env draws the pile)."""
    from craneassist.learning.demonstrations import reward_log
    from craneassist.rollout import EpisodeSpec, run_episode

    policy = ModelPolicy(model, env.unwrapped.config.tip_speed)
    logged = reward_log(env)
    returns, wins = [], 0
    for i in range(episodes):
        rec = run_episode(logged, policy, EpisodeSpec(i, seed + i, None, difficulty))
        total = 0.0
        for r in logged.rewards:
            total += r
        returns.append(total)
        wins += rec["success"]
    return float(np.mean(returns)), wins / episodes


class CurriculumCallback(_cb.BaseCallback):
    """Evaluates periodically and raises the training envs' difficulty (``set_difficulty``).

    ``on_lesson(callback)`` is called after each advance; ``log`` keeps every evaluation
    (steps, lesson, difficulty, reward, success, window mean)."""

    def __init__(
        self,
        eval_env,
        config: CurriculumConfig | None = None,
        seed: int = 10_000,
        on_lesson: Callable | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.cfg = config or CurriculumConfig()
        self.eval_env = eval_env
        self.seed = seed
        self.on_lesson = on_lesson
        self.difficulty = self.cfg.start
        self.lesson = 0
        self.history: list[float] = []  # evaluation rewards in the current lesson
        self.log: list[dict] = []  # every evaluation: steps, lesson, d, reward, success
        self._last = 0

    def state(self) -> dict:
        """Where the curriculum is (difficulty, lesson, this lesson's evaluation rewards, every
        evaluation so far), as JSON-able data for :meth:`restore`."""
        return {
            "difficulty": self.difficulty,
            "lesson": self.lesson,
            "history": list(self.history),
            "log": list(self.log),
        }

    def restore(self, state: dict) -> None:
        """Go on from :meth:`state`'s record (an interrupted run's curriculum)."""
        self.difficulty = float(state["difficulty"])
        self.lesson = int(state["lesson"])
        self.history = [float(x) for x in state["history"]]
        self.log = list(state["log"])

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps
        self.training_env.env_method("set_difficulty", self.difficulty)

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last < self.cfg.eval_every:
            return True
        self._last = self.num_timesteps
        reward, success = evaluate_model(
            self.model,
            self.eval_env,
            self.cfg.eval_episodes,
            self.difficulty,
            self.seed + len(self.log) * 1000,
        )
        self.history.append(reward)
        window = self.history[-self.cfg.window :]
        mean = float(np.mean(window))
        self.log.append(
            {
                "steps": int(self.num_timesteps),
                "lesson": self.lesson,
                "difficulty": self.difficulty,
                "reward": reward,
                "success": success,
                "window_mean": mean,
            }
        )
        self.logger.record("curriculum/lesson", self.lesson)
        self.logger.record("curriculum/difficulty", self.difficulty)
        self.logger.record("curriculum/eval_reward", reward)
        self.logger.record("curriculum/eval_success", success)
        full = len(window) >= self.cfg.window or not self.cfg.full_window
        if full and mean > self.cfg.threshold and self.difficulty < 1.0 - 1e-9:
            self.difficulty = min(1.0, round(self.difficulty + self.cfg.step, 10))
            self.lesson += 1
            self.history = []
            self.training_env.env_method("set_difficulty", self.difficulty)
            log.info("curriculum: lesson %d, difficulty %.1f", self.lesson, self.difficulty)
            if self.on_lesson is not None:
                self.on_lesson(self)
        return True


class StageEval(_cb.BaseCallback):
    """Calls ``fn()`` every ``every`` PPO steps of this run (a resumed model counts on from its
    checkpoint's steps; ``aligned``: at every multiple of ``every`` of the model's PPO steps)
    and keeps the run's env-step count (``counter.env_steps``: ``steps0`` plus this run's PPO
    steps) up to date."""

    def __init__(
        self, fn: Callable[[], None], every: int, counter, steps0: int, aligned: bool = False
    ):
        super().__init__()
        self.fn, self.every, self.counter, self.steps0 = fn, every, counter, steps0
        self.aligned = aligned
        self._start, self._next = 0, every

    def _on_training_start(self) -> None:
        # evaluate every `every` steps of *this* run (not at every step until the count of a
        # resumed model catches up)
        self._start = self.model.num_timesteps
        if self.aligned:
            self._next = (self._start // self.every + 1) * self.every
        else:
            self._next = self._start + self.every

    def _on_step(self) -> bool:
        self.counter.env_steps = self.steps0 + self.num_timesteps - self._start
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.fn()
        return True


def evaluate_success(
    model_path: Path, cfg: TrainConfig, workers: int, folder: Path | None = None
) -> dict:
    """The summary (:func:`craneassist.rollout.summarize`) of checkpoint ``model_path`` on
    ``cfg.eval_episodes`` held-out piles (``eval_library``; fresh ones from ``eval_seed`` if
    None) at ``cfg.difficulty``: the evaluation after each stage. With ``folder``, its
    episodes (``episodes.jsonl``), ``summary.json`` and figures are written there."""
    import json

    from craneassist.rollout import episode_specs, plot_summary, run_specs, summarize

    specs = episode_specs(cfg.eval_episodes, cfg.eval_seed, (2, 5), cfg.difficulty)
    env_kwargs = {"config": env_config(cfg, library=cfg.eval_library)}
    records = sorted(
        run_specs(str(model_path), specs, workers, env_kwargs), key=lambda r: r["episode"]
    )
    summary = summarize(records)
    if folder is not None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
        (folder / "summary.json").write_text(json.dumps(summary, indent=1))
        where = cfg.eval_library or "fresh piles"
        plot_summary(records, summary, folder, f"{Path(model_path).name} on {where}")
    return summary
