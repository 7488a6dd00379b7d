"""The paper's curriculum as a Stable-Baselines3 callback.

Difficulty d rises in lessons of 0.1. Every ``eval_every`` steps the model runs
``eval_episodes`` evaluation episodes at the current d; when the mean reward over the last
``window`` evaluations of this lesson exceeds ``threshold``, d rises by ``step``.
Paper: 50,000 steps, 20 episodes, 10 x 20 episodes, 21.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.errors import InvalidInput, require

_cb = require("stable_baselines3.common.callbacks", "rl")


@dataclass(frozen=True)
class CurriculumConfig:
    start: float = 0.0  # first lesson's difficulty
    step: float = 0.1  # difficulty added per lesson
    eval_every: int = 50_000  # env steps between evaluations
    eval_episodes: int = 20  # episodes per evaluation
    window: int = 10  # evaluations averaged for the advance test
    full_window: bool = True  # require `window` evaluations in a lesson before advancing
    threshold: float = 21.0  # mean evaluation reward to advance

    def __post_init__(self) -> None:
        if not (0.0 <= self.start <= 1.0) or not (0.0 < self.step <= 1.0):
            raise InvalidInput(f"curriculum start must be in [0, 1] and step in (0, 1]: {self}")
        if self.eval_every < 1 or self.eval_episodes < 1 or self.window < 1:
            raise InvalidInput(f"curriculum counts must be >= 1: {self}")


def evaluate_model(model, env, episodes: int, difficulty: float, seed: int) -> tuple[float, float]:
    """Mean return and success rate of ``model.predict(deterministic=True)`` on ``env``."""
    returns, wins = [], 0
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i, options={"difficulty": difficulty})
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(action)
            total += r
            done = term or trunc
        returns.append(total)
        wins += bool(info.get("is_success", False))
    return float(np.mean(returns)), wins / episodes


class CurriculumCallback(_cb.BaseCallback):
    """Evaluates periodically and raises the training envs' difficulty (``set_difficulty``)."""

    def __init__(self, eval_env, config: CurriculumConfig | None = None, seed: int = 10_000,
                 on_lesson=None, verbose: int = 0):
        super().__init__(verbose)
        self.cfg = config or CurriculumConfig()
        self.eval_env = eval_env
        self.seed = seed
        self.on_lesson = on_lesson  # called as on_lesson(callback) after each advance
        self.difficulty = self.cfg.start
        self.lesson = 0
        self.history: list[float] = []  # evaluation rewards in the current lesson
        self.log: list[dict] = []  # every evaluation: steps, lesson, d, reward, success
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps
        self.training_env.env_method("set_difficulty", self.difficulty)

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last < self.cfg.eval_every:
            return True
        self._last = self.num_timesteps
        reward, success = evaluate_model(self.model, self.eval_env, self.cfg.eval_episodes,
                                         self.difficulty, self.seed + len(self.log) * 1000)
        self.history.append(reward)
        window = self.history[-self.cfg.window:]
        mean = float(np.mean(window))
        self.log.append({"steps": int(self.num_timesteps), "lesson": self.lesson,
                         "difficulty": self.difficulty, "reward": reward, "success": success,
                         "window_mean": mean})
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
            if self.verbose:
                print(f"curriculum: lesson {self.lesson}, difficulty {self.difficulty:.1f}")
            if self.on_lesson is not None:
                self.on_lesson(self)
        return True
