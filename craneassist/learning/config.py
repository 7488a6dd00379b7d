"""The settings of a training run: dataclasses checked when they are made.

A :class:`TrainConfig` is the defaults, then a JSON file of (nested) settings
(:func:`config_from_file`), then ``KEY=VALUE`` overrides (:func:`apply_overrides`); each
section (``ppo``, ``curriculum``, ``net``) is a dataclass of its own. A value out of range
raises :class:`~craneassist.errors.InvalidInput` naming the setting, before any work starts.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput, UnknownName
from craneassist.policies.network import NetworkConfig

#: the policies that can teach: they label a state from the env's observation and info
EXPERTS = ("servo", "scripted")


def _whole(name: str, value: Any, least: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise InvalidInput(f"{name} must be a whole number >= {least}, got {value!r}")


def _number(name: str, value: Any, ok, span: str) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or not ok(value)
    ):
        raise InvalidInput(f"{name} must be a number in {span}, got {value!r}")


def _finite(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInput(f"{name} must be a finite number, got {value!r}")


def _optional_text(name: str, value: Any) -> None:
    if value is not None and not isinstance(value, str):
        raise InvalidInput(f"{name} must be a text or null, got {value!r}")


def check_action_weights(weights, n: int = 5) -> np.ndarray:
    """``weights`` as ``n`` finite numbers >= 0, not all 0, scaled to mean 1 (float32)."""
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        w = np.array([np.nan])
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InvalidInput(
            f"bc_action_weights must be {n} finite numbers >= 0, not all 0, got {weights}"
        )
    return (w / w.mean()).astype(np.float32)


@dataclass(frozen=True)
class CurriculumConfig:
    """The paper's curriculum: difficulty d rises in lessons of ``step``.

    Every ``eval_every`` env steps the model runs ``eval_episodes`` evaluation episodes at the
    current d; when the mean reward over the last ``window`` evaluations of this lesson exceeds
    ``threshold``, d rises by ``step``. Paper: 50,000 steps, 20 episodes, 10 x 20 episodes, 21.
    """

    start: float = 0.0  # first lesson's difficulty
    step: float = 0.1  # difficulty added per lesson
    eval_every: int = 50_000  # env steps between evaluations
    eval_episodes: int = 20  # episodes per evaluation
    window: int = 10  # evaluations averaged for the advance test
    full_window: bool = True  # require `window` evaluations in a lesson before advancing
    threshold: float = 21.0  # mean evaluation reward to advance

    def __post_init__(self) -> None:
        if not (0.0 <= self.start <= 1.0) or not (0.0 < self.step <= 1.0):
            raise InvalidInput(
                f"curriculum.start must be in [0, 1] and curriculum.step in (0, 1]: {self}"
            )
        if self.eval_every < 1 or self.eval_episodes < 1 or self.window < 1:
            raise InvalidInput(
                f"curriculum counts (eval_every, eval_episodes, window) must be >= 1: {self}"
            )
        _finite("curriculum.threshold", self.threshold)


@dataclass(frozen=True)
class PPOConfig:
    """The paper's PPO hyperparameters (sec. 2.7); the ``ppo`` section of a run's settings."""

    n_envs: int = 8
    n_steps: int = 200  # per env per update: 8 x 200 = 1600 = one batch
    batch_size: int = 1600
    learning_rate: float = 2.5e-4
    gamma: float = 0.99
    n_epochs: int = 4
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    # stop an update's epochs once the approximate KL passes 1.5 x this (SB3's target_kl);
    # None: the paper's PPO (no limit)
    target_kl: float | None = None
    log_std_init: float = 0.0  # initial log std of the Gaussian policy (-1.5 after cloning)

    def __post_init__(self) -> None:
        for name in ("n_envs", "n_steps", "batch_size", "n_epochs"):
            _whole(f"ppo.{name}", getattr(self, name), 1)
        _number("ppo.learning_rate", self.learning_rate, lambda v: v > 0, "(0, inf)")
        _number("ppo.gamma", self.gamma, lambda v: 0 < v <= 1, "(0, 1]")
        _number("ppo.gae_lambda", self.gae_lambda, lambda v: 0 <= v <= 1, "[0, 1]")
        for name in ("ent_coef", "vf_coef"):
            _number(f"ppo.{name}", getattr(self, name), lambda v: v >= 0, "[0, inf)")
        for name in ("max_grad_norm", "clip_range"):
            _number(f"ppo.{name}", getattr(self, name), lambda v: v > 0, "(0, inf)")
        _finite("ppo.log_std_init", self.log_std_init)
        tk = self.target_kl
        if tk is not None and (
            isinstance(tk, bool) or not isinstance(tk, (int, float)) or not tk > 0
        ):
            raise InvalidInput(f"ppo.target_kl must be a positive number or null, got {tk!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run does, stage by stage (see :mod:`craneassist.learning`)."""

    seed: int = 0
    obs_variant: str = ""  # "" (the paper's) or an ablation, see ObservationConfig.variant
    pile_library: str | None = "train"  # piles for training episodes (None: fresh piles)
    difficulty: float = 1.0  # difficulty of demonstrations and evaluations
    workers: int = 0  # processes for demonstrations/evaluations (0: all cores)
    expert: str = "servo"  # the teacher: "servo" (memoryless, imitable) or "scripted"
    # JSON of ServoConfig fields for the servo teacher, e.g. {"yaw_tolerance": 0.35}
    expert_config: str = ""
    bc_demos: int = 0  # expert episodes to clone (0: no cloning)
    bc_data: str = ""  # demonstrations.npz of an earlier run to clone instead of new demos
    init_from: str = ""  # a checkpoint whose weights the cloning starts from (same layout)
    bc_epochs: int = 25
    bc_batch: int = 256
    bc_lr: float = 1e-3
    bc_value_weight: float = 0.1
    bc_yaw_weight: float = 0.5  # auxiliary loss: camera features -> (sin 2 yaw_err, cos 2 yaw_err)
    bc_balance: float = 0.5  # weight each state by (share of its teacher phase) ** -bc_balance
    # weights of the 5 actions in the cloning loss (tip x, y, z, rotate, grip)
    bc_action_weights: tuple = (1.0, 1.0, 1.0, 1.0, 1.0)
    # each fit: a state where the model's grip (close / open) has the other sign than its label
    # counts (1 + bc_hard_weight) times (the learner's own wrong close decisions; 0: off)
    bc_hard_weight: float = 0.0
    # each fit: where a label lies on an action's bound (+-1: the grip, the rotator at full
    # turn), a mean beyond that bound counts as no error, since the env clips it there. The
    # fit then keeps a grip gain (``--grip-gain``) of the network it starts from (init_from)
    bc_saturation: bool = False
    # with bc_saturation: a grip label on its bound (+-1) asks the fit for a grip mean of at
    # least +-bc_grip_margin (1: the bound itself), so the clone closes and opens at full speed
    # where the teacher does (the env clips the grip to [-1, 1]); also PPO's cloning term
    bc_grip_margin: float = 1.0
    # checkpoints whose ensemble (craneassist.policies.ensemble: the clipped mean of their mean
    # actions) labels every state instead of the servo expert: distils them into one network.
    # The learner drives the DAgger episodes, the ensemble a share of them (ensemble_drives);
    # dagger_beta is not used
    teacher_ensemble: tuple[str, ...] = ()
    # with teacher_ensemble: the share of each DAgger round's episodes the ensemble itself
    # drives (its states, labelled by it), the learner the rest
    ensemble_drives: float = 0.0
    dagger: int = 0  # DAgger rounds after cloning
    dagger_episodes: int = 60  # episodes labelled per round
    dagger_beta: float = 0.5  # round k: the expert drives an episode with probability beta^k
    dagger_epochs: int = 0  # refitting epochs per DAgger round (0: bc_epochs)
    ppo_steps: int = 0  # PPO environment steps after cloning (0: none)
    post_bc_log_std: float = -1.5  # action noise PPO starts with after cloning
    post_bc_learning_rate: float = 5e-5  # PPO learning rate after cloning (paper's from scratch)
    # --resume: set the checkpoint's action noise (log std) before PPO goes on; None keeps it.
    # A grasp tolerates far less noise than a cloned checkpoint's -1.5 (std 0.22; docs/training.md)
    resume_log_std: float | None = None
    # --resume: the PPO learning rate from here on; None keeps the checkpoint's
    resume_learning_rate: float | None = None
    # --resume: before PPO goes on, the checkpoint drives this many training-pile episodes and
    # its value head alone (features and policy untouched) is refitted to their returns at
    # ppo.gamma (the epoch that predicts a held-out fifth of them best): a value trained at
    # another discount is off in level. At gamma 0.999 (with ppo.target_kl, which kept the
    # updates small) it fixed the level, not more: the returns there are unpredictable from
    # the observation (docs/training.md)
    resume_value_warmup: int = 0
    resume_value_epochs: int = 20
    eval_episodes: int = 60  # evaluation episodes after each stage (at `difficulty`)
    ppo_evals: int = 4  # evaluations (and last.zip checkpoints) spread over the PPO steps
    eval_seed: int = 900_000  # evaluation pile seeds start here (disjoint from training)
    eval_library: str | None = "eval"  # stage evaluations: held-out library piles (None: fresh)
    # PPO's updates (craneassist.learning.anchor): for the first ppo_critic_steps PPO steps only
    # the value head learns; after them the cloning loss on the run's demonstrations is added,
    # weighted ppo_bc_weight * 0.5 ** (steps / ppo_bc_half_life) (half life 0: constant), on
    # ppo_bc_batch states per gradient step
    ppo_critic_steps: int = 0
    ppo_bc_weight: float = 0.0
    ppo_bc_half_life: int = 0
    ppo_bc_batch: int = 256
    # PPO with an asymmetric critic (craneassist.policies.network.AsymmetricActorCriticPolicy):
    # the value head alone also reads (sin 2e, cos 2e) of the grapple's yaw error e to the
    # target, which the actor reads from the camera only. A cloned checkpoint PPO starts from
    # gets those inputs with zero weights (its values unchanged until the critic warm-up)
    asymmetric_critic: bool = False
    # a staged run (craneassist.learning.recipe, configs/recipe.json): every stage in its own
    # folder with its checkpoint, evaluation and figures, a stages record, and the same command
    # again goes on from the last finished stage (or PPO checkpoint)
    staged: bool = False
    # staged: first generate a training library of this many piles (library seed
    # train_piles_seed) and train on it instead of pile_library (0: pile_library as given)
    train_piles: int = 0
    train_piles_seed: int = 11
    # staged: the final evaluation of the last PPO checkpoint, final_eval_episodes episodes at
    # `difficulty` from seed final_eval_seed, on final_eval_library's piles (None: fresh piles)
    final_eval_episodes: int = 0
    final_eval_seed: int = 1
    final_eval_library: str | None = None
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    net: NetworkConfig = field(default_factory=NetworkConfig)

    def __post_init__(self) -> None:
        for name in (
            "seed",
            "workers",
            "bc_demos",
            "bc_epochs",
            "dagger",
            "dagger_epochs",
            "ppo_steps",
            "resume_value_warmup",
            "ppo_evals",
            "eval_seed",
            "ppo_critic_steps",
            "ppo_bc_half_life",
            "train_piles",
            "train_piles_seed",
            "final_eval_episodes",
            "final_eval_seed",
        ):
            _whole(name, getattr(self, name), 0)
        for name in (
            "bc_batch",
            "dagger_episodes",
            "resume_value_epochs",
            "eval_episodes",
            "ppo_bc_batch",
        ):
            _whole(name, getattr(self, name), 1)
        _number("ppo_bc_weight", self.ppo_bc_weight, lambda v: v >= 0, "[0, inf)")
        _optional_text("final_eval_library", self.final_eval_library)
        for name in ("obs_variant", "expert_config", "bc_data", "init_from"):
            if not isinstance(getattr(self, name), str):
                raise InvalidInput(f"{name} must be a text, got {getattr(self, name)!r}")
        _optional_text("pile_library", self.pile_library)
        _optional_text("eval_library", self.eval_library)
        if self.expert not in EXPERTS:
            raise UnknownName("expert", str(self.expert), list(EXPERTS))
        _number("difficulty", self.difficulty, lambda v: 0 <= v <= 1, "[0, 1]")
        _number("bc_lr", self.bc_lr, lambda v: v > 0, "(0, inf)")
        for name in ("bc_value_weight", "bc_yaw_weight", "bc_balance"):
            _number(name, getattr(self, name), lambda v: v >= 0, "[0, inf)")
        check_action_weights(self.bc_action_weights)
        hw = self.bc_hard_weight
        if (
            isinstance(hw, bool)
            or not isinstance(hw, (int, float))
            or not (math.isfinite(hw) and hw >= 0)
        ):
            raise InvalidInput(f"bc_hard_weight must be a finite number >= 0, got {hw!r}")
        for name in ("bc_saturation", "staged", "asymmetric_critic"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInput(f"{name} must be true or false, got {getattr(self, name)!r}")
        _number("bc_grip_margin", self.bc_grip_margin, lambda v: 1 <= v <= 100, "[1, 100]")
        if self.bc_grip_margin != 1 and not self.bc_saturation:
            raise InvalidInput(
                "bc_grip_margin asks a grip on its bound for a mean beyond it: it needs "
                "bc_saturation=true"
            )
        _number("dagger_beta", self.dagger_beta, lambda v: 0 <= v <= 1, "[0, 1]")
        _finite("post_bc_log_std", self.post_bc_log_std)
        _number("post_bc_learning_rate", self.post_bc_learning_rate, lambda v: v > 0, "(0, inf)")
        for name, ok, span in (
            ("resume_log_std", lambda v: -10.0 <= v <= 2.0, "[-10, 2] (a log std)"),
            ("resume_learning_rate", lambda v: 0.0 < v <= 1e-2, "(0, 0.01]"),
        ):
            if getattr(self, name) is not None:
                _number(name, getattr(self, name), ok, span)
        for p in self.teacher_ensemble:
            if not isinstance(p, str):
                raise InvalidInput(f"teacher_ensemble takes checkpoint paths, got {p!r}")
        d = self.ensemble_drives
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0:
            raise InvalidInput(f"ensemble_drives must be a share in [0, 1], got {d!r}")
        if d > 0 and not self.teacher_ensemble:
            raise InvalidInput(
                "ensemble_drives is the share of DAgger episodes teacher_ensemble drives: "
                "it needs teacher_ensemble"
            )

    @property
    def clones(self) -> bool:
        """Whether the run clones (new demonstrations or ``bc_data``)."""
        return self.bc_demos > 0 or bool(self.bc_data)


# -- overrides --------------------------------------------------------------------------
_BOOLS = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False}


def _tree(obj) -> dict:
    """A dataclass as {name: value}, nested sections as trees (their class under ``None``)."""
    out: dict = {None: type(obj)}
    for f in fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = _tree(v) if is_dataclass(v) else v
    return out


def _build(tree: dict):
    cls = tree[None]
    return cls(
        **{k: _build(v) if isinstance(v, dict) else v for k, v in tree.items() if k is not None}
    )


def _parse(cls, name: str, cur, raw: str, full: str):
    """``raw`` as a value for field ``name`` of ``cls`` whose value is now ``cur``."""
    spec = {f.name: f for f in fields(cls)}[name]
    optional = spec.default is None or "None" in str(spec.type)
    if optional and raw.lower() in ("null", "none"):
        return None  # an optional setting back to "unset"
    try:
        if isinstance(cur, bool):
            if raw.lower() not in _BOOLS:
                raise ValueError(f"a switch takes one of {', '.join(_BOOLS)}")
            return _BOOLS[raw.lower()]
        if isinstance(cur, (int, float, str)) or cur is None:
            val = json.loads(raw) if cur is None or not isinstance(cur, str) else raw
            if isinstance(cur, float):
                val = float(val)
            elif isinstance(cur, int):
                if float(val) != int(val):
                    raise ValueError("not an integer")
                val = int(val)
            return val
        if isinstance(cur, tuple):
            val = json.loads(raw)
            if not isinstance(val, list):
                raise ValueError("a list is needed, e.g. [1, 2]")
            return tuple(val)
        raise ValueError(f"cannot set a {type(cur).__name__}")
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise InvalidInput(f"bad value for {full}: {raw!r} ({exc})") from exc


def _child(node: dict, name: str, key: str):
    names = [k for k in node if k is not None]
    if name not in names:
        raise UnknownName(f"setting of {node[None].__name__}", key, names)
    return node[name]


def apply_overrides(cfg: TrainConfig, pairs: list[str]) -> TrainConfig:
    """``["ppo.learning_rate=1e-4", "bc_demos=200"]`` applied to ``cfg`` in order (each value
    read as the type of the setting it replaces); the result is checked once, at the end."""
    tree = _tree(cfg)
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep:
            raise InvalidInput(f"--set takes KEY=VALUE, got {pair!r}")
        node, path = tree, key.strip().split(".")
        for name in path[:-1]:
            node = _child(node, name, key)
            if not isinstance(node, dict):
                raise InvalidInput(f"bad setting {key}: {name} has no settings of its own")
        name = path[-1]
        if isinstance(_child(node, name, key), dict):
            raise InvalidInput(f"bad value for {key}: {raw.strip()!r} (cannot set a whole section)")
        node[name] = _parse(node[None], name, node[name], raw.strip(), key)
    return _build(tree)


def config_from_file(path: Path) -> list[str]:
    """KEY=VALUE pairs from a JSON file of (nested) settings."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InvalidInput(f"cannot read training config {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise InvalidInput(f"training config {path} must hold a JSON object of settings")

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}={json.dumps(v) if not isinstance(v, str) else v}"

    return list(flat(data))


# -- what the settings mean for the environment -----------------------------------------
def env_config(cfg: TrainConfig, library: str | None = "keep"):
    """The env's :class:`~craneassist.sim.config.EnvConfig` for the run: its observation
    variant, difficulty and pile library (``library``: another one, ``None`` for fresh piles)."""
    from craneassist.sim.config import EnvConfig, ObservationConfig

    lib = cfg.pile_library if library == "keep" else library
    return EnvConfig(
        obs=ObservationConfig.variant(cfg.obs_variant), pile_library=lib, difficulty=cfg.difficulty
    )


def n_workers(cfg: TrainConfig) -> int:
    """Worker processes for demonstrations and evaluations (``workers``; 0: every core)."""
    return cfg.workers if cfg.workers > 0 else (os.cpu_count() or 1)
