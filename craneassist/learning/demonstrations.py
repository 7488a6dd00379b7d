"""Demonstrations: episodes whose every state a teacher labels, kept for cloning.

A teacher is the servo expert (memoryless, so any state the learner visits can be labelled
again later, :func:`relabel`) or the scripted expert. :func:`rollouts` runs episodes on
worker processes (:class:`craneassist.rollout.WorkerPool`, each episode through
:func:`craneassist.rollout.run_episode`): the teacher labels every state while the teacher,
the learner (DAgger) or another learned policy drives. :func:`stack` joins episodes into one
data set, which :func:`save_demonstrations` writes for another run's ``bc_data``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput, UnknownName
from craneassist.learning.config import EXPERTS
from craneassist.policies.base import Policy
from craneassist.sim.observation import yaw_error

log = logging.getLogger(__name__)

#: the named servo teachers (their preset), for a checkpoint's record of what it was cloned from
NAMED_TEACHERS = {
    "servo": "base",
    "servo-loose": "loose",
    "servo-fast": "fast",
    "servo-press": "press",
    "servo-edge": "edge",
}

#: the arrays every stored data set has (``camera`` and ``phase`` where known)
DATA_KEYS = ("state", "action", "return", "yaw_err")


def servo_preset(preset: str):
    """The servo expert with one of the presets of :data:`NAMED_TEACHERS` ("base", "loose",
    "fast", "press", "edge"; :func:`craneassist.policies.servo.make_servo`)."""
    from craneassist.policies.servo import make_servo

    return make_servo(preset)


def make_expert(name: str, expert_config: str = ""):
    """The teacher by name (one of :data:`~craneassist.learning.config.EXPERTS`);
    ``expert_config`` (JSON) sets fields of the servo expert's
    :class:`~craneassist.policies.servo.ServoConfig`."""
    if name not in EXPERTS:
        raise UnknownName("expert", name, list(EXPERTS))
    if name == "scripted":
        if expert_config:
            raise InvalidInput(f"expert_config is for the servo expert, not {name!r}")
        from craneassist.policies.scripted import ScriptedExpert

        return ScriptedExpert()
    from craneassist.policies.servo import ServoExpert, config_from_json

    return ServoExpert(config_from_json(expert_config)) if expert_config else servo_preset("base")


def teacher_name(expert: str, expert_config: str = "") -> str:
    """The name of the teacher ``make_expert(expert, expert_config)`` builds: one of
    :data:`NAMED_TEACHERS` where its config is that preset's, else ``expert`` and the JSON."""
    teacher = make_expert(expert, expert_config)
    if expert == "servo":
        for name, preset in NAMED_TEACHERS.items():
            if servo_preset(preset).config == teacher.config:
                return name
    return f"{expert} {expert_config}".strip()


# -- labelled episodes ------------------------------------------------------------------
def reward_log(env):
    """``env`` wrapped to keep each step's reward (``.rewards``, emptied at every reset)."""
    import gymnasium

    class RewardLog(gymnasium.Wrapper):
        def reset(self, **kwargs):
            self.rewards: list[float] = []
            return self.env.reset(**kwargs)

        def step(self, action):
            out = self.env.step(action)
            self.rewards.append(out[1])
            return out

    return RewardLog(env)


class Labelled(Policy):
    """A driver whose every state the teacher labels: a policy for
    :func:`~craneassist.rollout.run_episode` that records, before each step, the camera (as
    uint8), the 16+ scalars, the teacher's action and the yaw error the servo expert reads.

    ``drive(obs) -> action`` (a normalised action, stepped exactly as given) drives; ``None``:
    the teacher drives its own labels."""

    def __init__(self, env, teacher, drive: Callable[[Any], np.ndarray] | None = None):
        self.env, self.teacher, self.drive = env, teacher, drive
        self.tip_speed = float(env.unwrapped.config.tip_speed)
        self.reset()

    def reset(self) -> None:
        self.teacher.reset()
        self.cams: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.yaws: list[float] = []

    def action(self, obs, info) -> np.ndarray:
        label = self.env.unwrapped.action_from_command(self.teacher.act(obs, info))
        if "camera" in obs:
            self.cams.append(np.round(obs["camera"] * 255).astype(np.uint8))
        self.states.append(obs["state"])
        self.labels.append(label)
        self.yaws.append(yaw_error(info))
        return label if self.drive is None else np.clip(self.drive(obs), -1, 1)

    def act(self, obs, info=None):
        from craneassist.kinematics.types import command_from_action

        return command_from_action(self.action(obs, info), self.tip_speed)


class LabelWorker:
    """A worker's state for :func:`rollouts`: one env, the teacher, and the policies that may
    drive (the learner checkpoint ``model_path``, SB3's deterministic action; ``driver``, a
    registry key of a learned policy, its mean action)."""

    def __init__(
        self,
        env_cfg,
        model_path: str | None,
        expert: str = "servo",
        expert_config: str = "",
        driver: str = "",
    ):
        from craneassist.sim.env import make_env

        self.env = reward_log(make_env(env_cfg))
        self.expert = make_expert(expert, expert_config)
        self.learner = None
        if model_path:
            from stable_baselines3 import PPO

            self.learner = PPO.load(model_path, device="cpu")
        self.driver = None
        if driver:
            from craneassist.policies import load

            self.driver = load(driver)

    def close(self) -> None:
        self.env.close()


def labelled_episode(worker: LabelWorker, job: tuple) -> dict:
    """One episode labelled by the teacher, ``job`` = (seed, difficulty, gamma, expert_drives):
    the learner drives if loaded and not ``expert_drives``; else the driver if loaded, else the
    teacher. Returns the episode's arrays (camera, state, action, return, yaw_err), success and
    steps."""
    from craneassist.rollout import EpisodeSpec, run_episode

    seed, difficulty, gamma, expert_drives = job
    if expert_drives:
        drive = None if worker.driver is None else worker.driver.mean_action
    elif worker.learner is not None:

        def drive(obs, learner=worker.learner):
            return learner.predict(obs, deterministic=True)[0]
    else:
        drive = None
    labelled = Labelled(worker.env, worker.expert, drive)
    rec = run_episode(worker.env, labelled, EpisodeSpec(0, seed, None, difficulty))
    rews = worker.env.rewards
    rets = np.zeros(len(rews), np.float32)
    g = 0.0
    for i in range(len(rews) - 1, -1, -1):
        g = rews[i] + gamma * g
        rets[i] = g
    return {
        "camera": np.stack(labelled.cams) if labelled.cams else None,
        "state": np.stack(labelled.states).astype(np.float32),
        "action": np.stack(labelled.labels).astype(np.float32),
        "return": rets,
        "yaw_err": np.asarray(
            labelled.yaws, np.float32
        ),  # what the servo expert reads besides the state
        "success": rec["success"],
        "steps": len(rews),
    }


def rollouts(
    env_cfg,
    seeds: list[int],
    difficulty: float,
    gamma: float,
    workers: int,
    model_path: str | None = None,
    desc: str = "demos",
    expert_drives: list[bool] | None = None,
    expert: str = "servo",
    expert_config: str = "",
    driver: str = "",
) -> list[dict]:
    """Episodes on ``seeds`` (in their order), labelled by the teacher. The learner
    (``model_path``) drives those not marked in ``expert_drives``; a marked one the teacher
    drives, or ``driver`` where given (a registry key of a learned policy, e.g. an ensemble
    ``"a.zip+b.zip"``: its mean action). ``gamma`` discounts the returns."""
    from tqdm import tqdm

    from craneassist.rollout import WorkerPool

    make_expert(expert, expert_config)  # a bad name fails here, not in a worker
    if driver:
        from craneassist.policies import load

        load(driver)  # likewise a bad driver
    drives = expert_drives or [model_path is None] * len(seeds)
    jobs = [(s, difficulty, gamma, e) for s, e in zip(seeds, drives)]
    setup = (env_cfg, model_path, expert, expert_config, driver)
    with WorkerPool(LabelWorker, setup, workers=max(1, workers)) as pool:
        return list(tqdm(pool.imap(labelled_episode, jobs), total=len(jobs), desc=desc, unit="ep"))


# -- data sets --------------------------------------------------------------------------
def stack(episodes: list[dict]) -> dict:
    """The episodes' arrays joined: :data:`DATA_KEYS`, and ``camera`` and ``phase`` where every
    episode has them."""
    keys = list(DATA_KEYS)
    keys += [k for k in ("camera", "phase") if all(e.get(k) is not None for e in episodes)]
    return {k: np.concatenate([e[k] for e in episodes]) for k in keys}


def save_demonstrations(path: Path, data: dict, env_steps: int) -> Path:
    """Write the cloning data (states, camera, labels, yaw errors) for another run's
    ``bc_data``, with the env steps it took; atomically (an interruption leaves the old file)."""
    path = Path(path)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, env_steps=np.int64(env_steps), **data)
    os.replace(tmp, path)
    return path


def load_demonstrations(path: Path) -> tuple[dict, int]:
    """The data set and the env steps it took, from :func:`save_demonstrations`' file."""
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files if k != "env_steps"}
            steps = int(z["env_steps"]) if "env_steps" in z.files else 0
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"cannot read demonstrations {path}: {exc}") from exc
    missing = set(DATA_KEYS) - set(data)
    if missing:
        raise InvalidInput(f"demonstrations {path} lack {sorted(missing)}")
    return data, steps


def relabel(data: dict, expert: str, tip_speed: float, expert_config: str = "") -> int:
    """Label every stored state again with the servo expert's law (it reads only the state and
    the yaw error, both stored), so demonstrations saved with another teacher's labels get this
    teacher's, and record each state's teacher phase (``data["phase"]``, an index into
    ``servo.PHASES``); returns how many labels changed. A teacher with memory (the scripted
    expert) cannot relabel: 0, nothing changed."""
    if expert != "servo":
        return 0
    from craneassist.kinematics.types import action_from_command
    from craneassist.policies.servo import PHASES, ServoExpert, config_from_json

    teacher = ServoExpert(config_from_json(expert_config), tip_speed=tip_speed)
    acts, phases = [], []
    for s, y in zip(data["state"], data["yaw_err"]):
        cmd = teacher.act({"state": s}, {"target": (0, 0, 0, y), "grapple_yaw": 0.0})
        acts.append(action_from_command(cmd, tip_speed))
        phases.append(PHASES.index(teacher.phase))
    new = np.stack(acts).astype(np.float32)
    changed = int(np.sum(np.any(np.abs(new - data["action"]) > 1e-6, axis=1)))
    data["action"] = new
    data["phase"] = np.asarray(phases, np.int8)
    return changed


def ensemble_labels(paths, data: dict, batch: int = 1024) -> np.ndarray:
    """The ensemble of checkpoints ``paths``' action for every stored state of ``data``, (n, 5)
    float32: the clipped mean of their unclipped mean actions
    (:func:`~craneassist.policies.ensemble.ensemble_mean`)."""
    from stable_baselines3 import PPO

    from craneassist.learning.imitation import mean_actions
    from craneassist.policies.ensemble import ensemble_mean

    means = [mean_actions(PPO.load(p, device="cpu"), data, batch) for p in paths]
    return ensemble_mean(means).astype(np.float32)
