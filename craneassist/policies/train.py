"""``craneassist train``: the grasping agent, faster than the paper's 20 M PPO steps.

Pipeline (each stage optional, all from one seed):

1. **Behaviour cloning** from ``--bc-demos N`` scripted-expert episodes: the paper's network
   regresses the expert's actions (MSE on the Gaussian mean) and its value head regresses
   the demonstrations' discounted returns (so PPO does not start with a random critic and
   wash the cloned behaviour out, a known failure).
2. **DAgger** (``--dagger K`` rounds): the learner drives, the expert labels the states it
   visits (the expert's phases are decided from the state, so it can), the data grow and the
   network is refitted. This fixes plain cloning's drift.
3. **PPO** (``--ppo-steps``) with the paper's hyperparameters and curriculum, starting from
   the cloned network with a small action noise.

Every stage writes a checkpoint (``bc.zip``, ``dagger_K.zip``, ``ppo_N.zip`` at N PPO steps,
``lesson_K.zip``, ``best.zip``, ``last.zip``) with the observation layout recorded inside, an evaluation line in
``evals.jsonl`` (env steps, wall-clock, success at d=1) and the training-curve PNG.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.policies.curriculum import CurriculumConfig
from craneassist.policies.network import NetworkConfig


@dataclass(frozen=True)
class PPOConfig:
    """The paper's PPO hyperparameters (sec. 2.7)."""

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


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    obs_variant: str = ""  # "" (the paper's) or an ablation, see ObservationConfig.variant
    pile_library: str | None = "train"  # piles for training episodes (None: fresh piles)
    difficulty: float = 1.0  # difficulty of demonstrations and evaluations
    workers: int = 0  # processes for demonstrations/evaluations (0: all cores)
    expert: str = "servo"  # the teacher: "servo" (memoryless, imitable) or "scripted"
    expert_config: str = ""  # JSON of ServoConfig fields for the servo teacher, e.g. {"yaw_tolerance": 0.35}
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
    # another discount is off in level. Session 8 at gamma 0.999 (with ppo.target_kl, which is
    # what kept the updates small): it fixed the level, not more; the returns there are
    # unpredictable from the observation (docs/training.md)
    resume_value_warmup: int = 0
    resume_value_epochs: int = 20
    eval_episodes: int = 60  # evaluation episodes after each stage (at `difficulty`)
    ppo_evals: int = 4  # evaluations (and last.zip checkpoints) spread over the PPO steps
    eval_seed: int = 900_000  # evaluation pile seeds start here (disjoint from training)
    eval_library: str | None = "eval"  # stage evaluations: held-out library piles (None: fresh)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    net: NetworkConfig = field(default_factory=NetworkConfig)


def apply_overrides(cfg: TrainConfig, pairs: list[str]) -> TrainConfig:
    """``["ppo.learning_rate=1e-4", "bc_demos=200"]`` applied to ``cfg`` (types checked)."""
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep:
            raise InvalidInput(f"--set takes KEY=VALUE, got {pair!r}")
        path = key.strip().split(".")
        cfg = _set(cfg, path, raw.strip(), key)
    return cfg


_BOOLS = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False}


def _set(obj, path, raw, full):
    names = {f.name: f for f in fields(obj)}
    if path[0] not in names:
        from craneassist.errors import UnknownName

        raise UnknownName(f"setting of {type(obj).__name__}", full, list(names))
    cur = getattr(obj, path[0])
    if len(path) > 1:
        return replace(obj, **{path[0]: _set(cur, path[1:], raw, full)})
    optional = names[path[0]].default is None or "None" in str(names[path[0]].type)
    if optional and raw.lower() in ("null", "none"):
        return replace(obj, **{path[0]: None})  # an optional setting back to "unset"
    try:
        if isinstance(cur, bool):
            if raw.lower() not in _BOOLS:
                raise ValueError(f"a switch takes one of {', '.join(_BOOLS)}")
            val = _BOOLS[raw.lower()]
        elif isinstance(cur, (int, float, str)) or cur is None:
            val = json.loads(raw) if cur is None or not isinstance(cur, str) else raw
            if isinstance(cur, float):
                val = float(val)
            elif isinstance(cur, int):
                if float(val) != int(val):
                    raise ValueError("not an integer")
                val = int(val)
        elif isinstance(cur, tuple):
            val = json.loads(raw)
            if not isinstance(val, list):
                raise ValueError("a list is needed, e.g. [1, 2]")
            val = tuple(val)
        else:
            raise ValueError(f"cannot set a {type(cur).__name__}")
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise InvalidInput(f"bad value for {full}: {raw!r} ({exc})") from exc
    return replace(obj, **{path[0]: val})


def config_from_file(path: Path) -> list[str]:
    """KEY=VALUE pairs from a JSON file of (nested) settings."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InvalidInput(f"cannot read training config {path}: {exc}") from exc

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}={json.dumps(v) if not isinstance(v, str) else v}"

    return list(flat(data))


# -- environments -----------------------------------------------------------------------
def env_config(cfg: TrainConfig, library: str | None = "keep"):
    from craneassist.sim.config import EnvConfig, ObservationConfig

    lib = cfg.pile_library if library == "keep" else library
    return EnvConfig(obs=ObservationConfig.variant(cfg.obs_variant), pile_library=lib,
                     difficulty=cfg.difficulty)


def _make_env_fn(env_cfg, rank: int, seed: int):
    def _init():
        import torch

        torch.set_num_threads(1)
        from stable_baselines3.common.monitor import Monitor

        from craneassist.sim.env import make_env

        env = Monitor(make_env(env_cfg), info_keywords=("is_success",))
        env.reset(seed=seed + rank)
        return env

    return _init


def n_workers(cfg: TrainConfig) -> int:
    return cfg.workers if cfg.workers > 0 else (os.cpu_count() or 1)


# -- demonstrations and DAgger ----------------------------------------------------------
_W: dict = {}


#: registry names of the policies that can teach (they label states from the env's info)
EXPERTS = ("servo", "scripted")


def make_expert(name: str, expert_config: str = ""):
    """The teacher by its registry name (one of ``EXPERTS``); ``expert_config`` (JSON) sets
    fields of the servo expert's :class:`ServoConfig`."""
    if name not in EXPERTS:
        from craneassist.errors import UnknownName

        raise UnknownName("expert", name, list(EXPERTS))
    from craneassist.policies import load

    if expert_config:
        if name != "servo":
            raise InvalidInput(f"expert_config is for the servo expert, not {name!r}")
        from craneassist.policies.servo import config_from_json

        return load(name, config=config_from_json(expert_config))
    return load(name)


#: the named servo teachers, for a checkpoint's record of what it was cloned from
NAMED_TEACHERS = ("servo", "servo-loose", "servo-fast", "servo-press")


def teacher_name(expert: str, expert_config: str = "") -> str:
    """The registry name of the teacher ``make_expert(expert, expert_config)`` builds (the
    servo expert with one of :data:`NAMED_TEACHERS`' configs), else ``expert`` and the JSON."""
    teacher = make_expert(expert, expert_config)
    if expert == "servo":
        from craneassist.policies import load

        for name in NAMED_TEACHERS:
            if load(name).config == teacher.config:
                return name
    return f"{expert} {expert_config}".strip()


def _rollout_init(env_cfg, model_path: str | None, expert: str = "servo", expert_config: str = "",
                  driver: str = "") -> None:
    import torch

    torch.set_num_threads(1)
    from craneassist.sim.env import make_env

    _W["env"] = make_env(env_cfg)
    _W["expert"] = make_expert(expert, expert_config)
    _W["learner"] = None
    if model_path:
        from stable_baselines3 import PPO

        _W["learner"] = PPO.load(model_path, device="cpu")
    _W["driver"] = None
    if driver:
        from craneassist.policies import load

        _W["driver"] = load(driver)


def _rollout(job: tuple) -> dict:
    """One episode labelled by the expert; the learner drives if loaded and not ``expert``
    (then the driver if loaded, else the expert)."""
    seed, difficulty, gamma, expert_drives = job
    env, expert, learner, driver = _W["env"], _W["expert"], _W["learner"], _W["driver"]
    if expert_drives:
        learner = None
    else:
        driver = None
    obs, info = env.reset(seed=seed, options={"difficulty": difficulty})
    expert.reset()
    cams, states, acts, rews, yaws = [], [], [], [], []
    done = False
    while not done:
        label = env.action_from_command(expert.act(obs, info))
        if learner is not None:
            drive, _ = learner.predict(obs, deterministic=True)
        elif driver is not None:
            drive = driver.mean_action(obs)
        else:
            drive = label
        if "camera" in obs:
            cams.append(np.round(obs["camera"] * 255).astype(np.uint8))
        states.append(obs["state"])
        acts.append(label)
        yaws.append(float(info["target"][3]) - float(info["grapple_yaw"]))
        obs, r, term, trunc, info = env.step(np.clip(drive, -1, 1))
        rews.append(r)
        done = term or trunc
    rets = np.zeros(len(rews), np.float32)
    g = 0.0
    for i in range(len(rews) - 1, -1, -1):
        g = rews[i] + gamma * g
        rets[i] = g
    return {
        "camera": np.stack(cams) if cams else None,
        "state": np.stack(states).astype(np.float32),
        "action": np.stack(acts).astype(np.float32),
        "return": rets,
        "yaw_err": np.asarray(yaws, np.float32),  # what the servo expert reads besides the state
        "success": bool(info.get("is_success", False)),
        "steps": len(rews),
    }


def rollouts(env_cfg, seeds: list[int], difficulty: float, gamma: float, workers: int,
             model_path: str | None = None, desc: str = "demos",
             expert_drives: list[bool] | None = None, expert: str = "servo",
             expert_config: str = "", driver: str = "") -> list[dict]:
    """Episodes on ``seeds``, labelled by the expert. The learner (``model_path``) drives those
    not marked in ``expert_drives``; a marked one the expert drives, or ``driver`` where given (a
    registry key of a learned policy, e.g. an ensemble ``"a.zip+b.zip"``: its mean action)."""
    from tqdm import tqdm

    make_expert(expert, expert_config)  # a bad name fails here, not in a worker
    if driver:
        from craneassist.policies import load

        load(driver)  # likewise a bad driver
    drives = expert_drives or [model_path is None] * len(seeds)
    jobs = [(s, difficulty, gamma, e) for s, e in zip(seeds, drives)]
    out = []
    init = (env_cfg, model_path, expert, expert_config, driver)
    if workers <= 1:
        _rollout_init(*init)
        for j in tqdm(jobs, desc=desc, unit="ep"):
            out.append(_rollout(j))
        _W["env"].close()
        return out
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    with ctx.Pool(workers, initializer=_rollout_init, initargs=init) as pool:
        for r in tqdm(pool.imap(_rollout, jobs), total=len(jobs), desc=desc, unit="ep"):
            out.append(r)
    return out


def stack(episodes: list[dict]) -> dict:
    keys = ["state", "action", "return", "yaw_err"]
    keys += [k for k in ("camera", "phase") if all(e.get(k) is not None for e in episodes)]
    return {k: np.concatenate([e[k] for e in episodes]) for k in keys}


def save_demonstrations(path: Path, data: dict, env_steps: int) -> Path:
    """The cloning data (states, camera, labels, yaw errors) for another run's ``bc_data``."""
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, env_steps=np.int64(env_steps), **data)
    os.replace(tmp, path)
    return path


def load_demonstrations(path: Path) -> tuple[dict, int]:
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files if k != "env_steps"}
            steps = int(z["env_steps"]) if "env_steps" in z.files else 0
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"cannot read demonstrations {path}: {exc}") from exc
    missing = {"state", "action", "return", "yaw_err"} - set(data)
    if missing:
        raise InvalidInput(f"demonstrations {path} lack {sorted(missing)}")
    return data, steps


def relabel(data: dict, expert: str, tip_speed: float, expert_config: str = "") -> int:
    """Label every stored state again with the servo expert's current law (it reads only the
    state and the yaw error, both stored), so demonstrations saved with an earlier revision of
    the teacher stay consistent, and record each state's teacher phase (``data["phase"]``, an
    index into ``servo.PHASES``); returns how many labels changed."""
    if expert != "servo":
        return 0
    from craneassist.kinematics.types import action_from_command
    from craneassist.policies.servo import PHASES, ServoExpert, config_from_json

    teacher = ServoExpert(config_from_json(expert_config), tip_speed=tip_speed)
    acts, phases = [], []
    for s, y in zip(data["state"], data["yaw_err"]):
        acts.append(action_from_command(teacher.act({"state": s}, {"target": (0, 0, 0, y), "grapple_yaw": 0.0}),
                                        tip_speed))
        phases.append(PHASES.index(teacher.phase))
    new = np.stack(acts).astype(np.float32)
    changed = int(np.sum(np.any(np.abs(new - data["action"]) > 1e-6, axis=1)))
    data["action"] = new
    data["phase"] = np.asarray(phases, np.int8)
    return changed


def ensemble_labels(paths, data: dict, batch: int = 1024) -> np.ndarray:
    """The ensemble of checkpoints ``paths``' action for every stored state of ``data``, (n, 5)
    float32: the clipped mean of their unclipped mean actions (``ensemble_mean``)."""
    from stable_baselines3 import PPO

    from craneassist.policies.ensemble import ensemble_mean

    return ensemble_mean([mean_actions(PPO.load(p, device="cpu"), data, batch) for p in paths]).astype(np.float32)


def _batch_obs(data: dict, idx):
    import torch

    obs = {"state": torch.as_tensor(data["state"][idx])}
    if "camera" in data:
        obs["camera"] = torch.as_tensor(data["camera"][idx], dtype=torch.float32) / 255.0
    return obs


def _features(policy, data: dict, batch: int = 1024):
    """The policy's features (camera features and scaled scalars) of every stored state, (n, F)."""
    import torch

    n = len(data["state"])
    with torch.no_grad():
        return torch.cat([policy.extract_features(_batch_obs(data, np.arange(i, min(i + batch, n))))
                          for i in range(0, n, batch)])


def mean_actions(model, data: dict, batch: int = 1024) -> np.ndarray:
    """The policy's mean (deterministic) action for every stored state of ``data``, (n, 5)."""
    import torch

    from craneassist.policies.ppo import head_mean

    with torch.no_grad():
        return head_mean(model.policy, _features(model.policy, data, batch)).numpy()


def fit_value(model, data: dict, held: dict, epochs: int, batch: int, lr: float, seed: int,
              log=None) -> tuple[float, float]:
    """Refit the value head alone (its own MLP and output layer; the shared camera features and
    the policy are untouched) to ``data["return"]``, keeping the epoch (0: the head as it was)
    that predicts the returns of the held-out episodes ``held`` best (mean squared error): the
    outcome of a grasp is close to a coin toss, so a head fitted to the seen episodes memorises
    them (session 8: 0.63 of the variance explained on the fitted states, worse than before on
    new ones). Returns the held-out mean squared error before and after."""
    import torch

    policy = model.policy
    head = [policy.mlp_extractor.value_net, policy.value_net]
    params = [p for m in head for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=lr)

    def value(f):
        return policy.value_net(policy.mlp_extractor.forward_critic(f)).squeeze(-1)

    fit_f, held_f = _features(policy, data), _features(policy, held)  # fixed: computed once
    fit_r = torch.as_tensor(np.asarray(data["return"], dtype=np.float32))
    held_r = np.asarray(held["return"], dtype=np.float64)

    def held_error() -> tuple[float, float]:  # mean squared error, explained variance
        with torch.no_grad():
            v = value(held_f).numpy()
        return float(np.mean((held_r - v) ** 2)), float(1.0 - np.var(held_r - v) / max(np.var(held_r), 1e-12))

    before = best = held_error()
    best_state = [{k: v.clone() for k, v in m.state_dict().items()} for m in head]
    best_epoch = 0
    rng = np.random.default_rng(seed)
    n = len(fit_r)
    for ep in range(1, epochs + 1):
        order = rng.permutation(n)
        for i in range(0, n, batch):
            idx = torch.as_tensor(order[i : i + batch])
            loss = torch.mean((value(fit_f[idx]) - fit_r[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        err = held_error()
        if err[0] < best[0]:
            best, best_epoch = err, ep
            best_state = [{k: v.clone() for k, v in m.state_dict().items()} for m in head]
    for m, st in zip(head, best_state):
        m.load_state_dict(st)
    if log:
        log(f"value warm-up on {n} states, {len(held_r)} held out: their mean squared error "
            f"{before[0]:.3f} -> {best[0]:.3f}, explained variance {before[1]:.3f} -> {best[1]:.3f} "
            f"(epoch {best_epoch} of {epochs})")
    return before[0], best[0]


def imitation_loss(model, data: dict, batch: int = 1024) -> float:
    """Mean squared error of the policy's mean action against ``data["action"]``."""
    err = mean_actions(model, data, batch) - data["action"]
    return float(np.mean(np.square(err, dtype=np.float64)))


def phase_weights(phase: np.ndarray, power: float) -> np.ndarray:
    """Per-state weights (share of the state's phase) ** -power, mean 1: the rare phases (a
    retry's re-opening, the close) count as much as the long approach does at power 1."""
    counts = np.bincount(phase.astype(np.int64)).astype(float)
    share = counts[phase.astype(np.int64)] / len(phase)
    w = share ** -float(power)
    return (w / w.mean()).astype(np.float32)


def grip_disagreement(model, data: dict, batch: int = 1024) -> np.ndarray:
    """1.0 where the model's mean grip (the last action) and the label's lie on opposite sides
    of 0 (one closes, the other opens), else 0.0; (n,) float32."""
    pred = mean_actions(model, data, batch)[:, -1]
    return ((pred > 0) != (data["action"][:, -1] > 0)).astype(np.float32)


def grip_gain(layout: dict) -> float:
    """The grip gain a checkpoint's weights carry: its own ``--grip-gain`` (``grip_gain``), else
    that of the network its run started from (``init_grip_gain``), else 1."""
    return float(layout.get("grip_gain", layout.get("init_grip_gain", 1.0)))


def action_error(mean, target, saturation: bool = False):
    """``mean - target`` (torch tensors); with ``saturation``, 0 where the target lies on an
    action bound (>= 1 or <= -1) and the mean beyond it: the env clips the action there, so
    such a mean acts as the label does (a grip at 16 acts as one at 1)."""
    import torch

    err = mean - target
    if not saturation:
        return err
    beyond = ((target >= 1.0) & (err > 0)) | ((target <= -1.0) & (err < 0))
    return torch.where(beyond, torch.zeros_like(err), err)


def check_action_weights(weights, n: int = 5) -> np.ndarray:
    """``weights`` as n finite numbers >= 0, not all 0, scaled to mean 1."""
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        w = np.array([np.nan])
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InvalidInput(f"bc_action_weights must be {n} finite numbers >= 0, not all 0, got {weights}")
    return (w / w.mean()).astype(np.float32)


def behaviour_clone(model, data: dict, epochs: int, batch: int, lr: float, value_weight: float,
                    seed: int, log=None, yaw_weight: float = 0.0, balance: float = 0.0,
                    action_weights=None, hard_weight: float = 0.0, saturation: bool = False) -> list[float]:
    """Fit the policy mean to the expert's actions and the value to the returns; returns the
    imitation loss per epoch (unweighted mean squared error).

    ``yaw_weight`` > 0 (with a camera and ``data["yaw_err"]``) adds an auxiliary regression of
    (sin 2e, cos 2e) of the yaw error e from the camera features by a linear probe used only
    here: it makes the convolutions read the logs' orientation, which the rotator command needs
    and which the action loss alone taught poorly. ``balance`` > 0 (with ``data["phase"]``)
    weights states by :func:`phase_weights`; ``action_weights`` (5 numbers, mean taken as the
    scale) weights the actions' squared errors. ``hard_weight`` > 0 weights (1 + hard_weight)
    times the states where the model's grip, before this fit, has the other sign than the label
    (see :func:`grip_disagreement`). ``saturation`` (see :func:`action_error`) forgives a mean
    beyond a label that lies on the action bound; the imitation loss returned is then that error's.
    """
    import torch

    policy = model.policy
    policy.set_training_mode(True)
    n = len(data["action"])
    extractor = policy.features_extractor
    use_yaw = yaw_weight > 0 and "yaw_err" in data and getattr(extractor, "has_camera", False)
    params = list(policy.parameters())
    if use_yaw:
        torch.manual_seed(seed)
        probe = torch.nn.Linear(int(extractor.features_dim - data["state"].shape[1]), 2)
        params += list(probe.parameters())
        yaw = np.asarray(data["yaw_err"], dtype=np.float64)
        yaw_target = np.stack([np.sin(2 * yaw), np.cos(2 * yaw)], axis=1).astype(np.float32)
    weights = phase_weights(data["phase"], balance) if balance > 0 and "phase" in data else None
    if hard_weight > 0:
        wrong = grip_disagreement(model, data)
        w = (np.ones(n, np.float32) if weights is None else weights) * (1.0 + float(hard_weight) * wrong)
        weights = (w / w.mean()).astype(np.float32)
        if log:
            log(f"hard states: {int(wrong.sum())} of {n} with the grip's sign wrong, weighted {1 + hard_weight:g}x")
    aw = None
    if action_weights is not None:
        aw = torch.as_tensor(check_action_weights(action_weights, data["action"].shape[1]))
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(seed)
    losses = []
    for ep in range(epochs):
        order = rng.permutation(n)
        tot, cnt = 0.0, 0
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            obs = _batch_obs(data, idx)
            target = torch.as_tensor(data["action"][idx])
            ret = torch.as_tensor(data["return"][idx])
            features = policy.extract_features(obs)
            latent_pi, latent_vf = policy.mlp_extractor(features)
            mean = policy.action_net(latent_pi)
            value = policy.value_net(latent_vf).squeeze(-1)
            sq = action_error(mean, target, saturation) ** 2
            imit = torch.mean(sq)
            per_state = torch.mean(sq if aw is None else sq * aw, dim=1)
            fit = torch.mean(per_state) if weights is None else torch.mean(per_state * torch.as_tensor(weights[idx]))
            loss = fit + value_weight * torch.mean((value - ret) ** 2) / (1.0 + ret.abs().mean())
            if use_yaw:
                cam_features = features[:, : probe.in_features]
                yaw_loss = torch.mean((probe(cam_features) - torch.as_tensor(yaw_target[idx])) ** 2)
                loss = loss + yaw_weight * yaw_loss
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            opt.step()
            tot += float(imit.detach()) * len(idx)
            cnt += len(idx)
        losses.append(tot / cnt)
        if log:
            log(f"bc epoch {ep + 1}/{epochs}: imitation loss {losses[-1]:.4f}")
    policy.set_training_mode(False)
    return losses


# -- evaluation and checkpoints ---------------------------------------------------------
def save_checkpoint(model, path: Path, cfg: TrainConfig, extra: dict | None = None) -> Path:
    from craneassist.policies.ppo import write_layout
    from craneassist.sim.env import observation_layout

    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    layout = {**observation_layout(env_config(cfg).obs), "tip_speed": env_config(cfg).tip_speed,
              "variant": cfg.obs_variant, "seed": cfg.seed, **(extra or {})}
    write_layout(path, layout)
    return path


def average_checkpoints(paths: list[Path], out: Path) -> Path:
    """Write ``out``: the checkpoints' policy and value weights averaged ("model soup", uniform
    weight averaging of one run's PPO stages). All must share the observation layout and the
    network; the optimizer state and settings are the last one's, so ``out`` can be resumed."""
    import torch
    from stable_baselines3 import PPO

    from craneassist.policies.ppo import require_layout, write_layout

    paths = [Path(x) for x in paths]
    if len(paths) < 2:
        raise InvalidInput(f"--average needs 2 or more checkpoints, got {len(paths)}")
    missing = [str(x) for x in paths if not x.is_file()]
    if missing:
        raise InvalidInput(f"checkpoint not found: {', '.join(missing)}")
    if Path(out).suffix != ".zip":
        raise InvalidInput(f"--out of --average must be a .zip file, got {out}")
    layouts = [require_layout(x) for x in paths]
    keys = ("channels", "state", "tip_speed", "variant")
    ref = {k: layouts[0].get(k) for k in keys}
    gains = [grip_gain(lay) for lay in layouts]  # --grip-gain
    for x, lay, gain in zip(paths, layouts, gains):
        if {k: lay.get(k) for k in keys} != ref:
            raise InvalidInput(f"{x} was trained on observations {lay} unlike {paths[0]}'s {layouts[0]}")
        if gain != gains[0]:
            raise InvalidInput(f"{x} has grip gain {gain}, {paths[0]} {gains[0]} (--grip-gain): "
                               "average unscaled checkpoints")
    models = [PPO.load(x, device="cpu") for x in paths]
    dicts = [m.policy.state_dict() for m in models]
    shapes = {k: tuple(v.shape) for k, v in dicts[0].items()}
    for x, d in zip(paths, dicts):
        if {k: tuple(v.shape) for k, v in d.items()} != shapes:
            raise InvalidInput(f"{x} has another network than {paths[0]}")
    with torch.no_grad():
        avg = {k: torch.stack([d[k].double() for d in dicts]).mean(0).to(dicts[-1][k].dtype) for k in shapes}
    model = models[-1]
    model.policy.load_state_dict(avg)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    # the last one's evaluations describe another network: the soup carries none
    layout = {k: v for k, v in layouts[-1].items() if k not in ("stage", "success", "record")}
    write_layout(out, {**layout, "averaged": [f"{x.parent.name}/{x.name}" for x in paths]})
    return Path(out)


def init_weights(model, path: Path, cfg: TrainConfig) -> dict:
    """Load the policy (and value) weights of checkpoint ``path`` into ``model`` and return its
    layout; refuses a checkpoint trained on another observation layout."""
    from craneassist.policies.ppo import PPOPolicy
    from craneassist.sim.env import observation_layout

    src = PPOPolicy.from_checkpoint(path, expect_layout=observation_layout(env_config(cfg).obs))
    try:
        model.policy.load_state_dict(src.model.policy.state_dict())
    except RuntimeError as exc:  # another network (net.* settings)
        raise InvalidInput(f"init_from {path} has another network than this run's net settings: {exc}") from exc
    return src.layout


def evaluate_success(model_path: Path, cfg: TrainConfig, workers: int) -> dict:
    """Success at ``cfg.difficulty`` on ``cfg.eval_episodes`` fresh held-out piles."""
    from craneassist.policies.evaluate import episode_specs, run_specs, summarize
    specs = episode_specs(cfg.eval_episodes, cfg.eval_seed, (2, 5), cfg.difficulty)
    env_kwargs = {"config": env_config(cfg, library=cfg.eval_library)}
    recs = list(run_specs(str(model_path), specs, workers, env_kwargs))
    return summarize(recs)


class Run:
    """Bookkeeping of one training run: the clock, env steps, evaluations, logs."""

    def __init__(self, out: Path, cfg: TrainConfig):
        self.out = out
        self.cfg = cfg
        self.t0 = time.perf_counter()
        self.env_steps = 0
        self.evals_path = out / "evals.jsonl"
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(asdict(cfg), indent=1))

    def log(self, msg: str) -> None:
        line = f"[{time.perf_counter() - self.t0:8.1f} s] {msg}"
        print(line, flush=True)
        with (self.out / "train.log").open("a") as f:
            f.write(line + "\n")

    def record_eval(self, stage: str, summary: dict, checkpoint: Path) -> None:
        rec = {"stage": stage, "env_steps": self.env_steps,
               "wall_s": round(time.perf_counter() - self.t0, 1),
               "success": summary["success_rate"], "mean_return": summary["mean_return"],
               "by_size": {k: v["success_rate"] for k, v in summary["by_pile_size"].items()},
               "checkpoint": checkpoint.name}
        with self.evals_path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        self.log(f"eval {stage}: success {rec['success']:.1%} at {self.env_steps} env steps")


def _after_cloning(model, cfg: TrainConfig) -> None:
    """Small action noise and a small learning rate for PPO after cloning (saved with every
    cloned checkpoint, so ``--resume`` from one fine-tunes gently too)."""
    import torch

    with torch.no_grad():
        model.policy.log_std.fill_(cfg.post_bc_log_std)
    model.learning_rate = cfg.post_bc_learning_rate
    model._setup_lr_schedule()


def build_model(cfg: TrainConfig, env, log_std: float | None = None):
    from stable_baselines3 import PPO

    from craneassist.policies.network import policy_kwargs

    p = cfg.ppo
    kw = policy_kwargs(cfg.net)
    kw["log_std_init"] = p.log_std_init if log_std is None else log_std
    batch = min(p.batch_size, p.n_steps * env.num_envs)  # one env when only cloning
    return PPO(
        "MultiInputPolicy", env, n_steps=p.n_steps, batch_size=batch,
        learning_rate=p.learning_rate, gamma=p.gamma, n_epochs=p.n_epochs, ent_coef=p.ent_coef,
        vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm, gae_lambda=p.gae_lambda,
        clip_range=p.clip_range, target_kl=p.target_kl, policy_kwargs=kw, seed=cfg.seed, device="cpu", verbose=0,
    )


def train(cfg: TrainConfig, out: Path, resume: Path | None = None) -> Path:
    """Run the pipeline; returns the path of the best checkpoint."""
    import torch

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(1)
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from craneassist.sim.env import make_env

    if resume is not None and not Path(resume).is_file():
        raise InvalidInput(f"--resume checkpoint not found: {resume}")
    check_action_weights(cfg.bc_action_weights)
    if not (math.isfinite(cfg.bc_hard_weight) and cfg.bc_hard_weight >= 0):
        raise InvalidInput(f"bc_hard_weight must be a finite number >= 0, got {cfg.bc_hard_weight}")
    for name, ok, span, cloning in (
        ("resume_log_std", lambda v: -10.0 <= v <= 2.0, "[-10, 2] (a log std)", "post_bc_log_std"),
        ("resume_learning_rate", lambda v: 0.0 < v <= 1e-2, "(0, 0.01]", "post_bc_learning_rate"),
    ):
        v = getattr(cfg, name)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not ok(v):
            raise InvalidInput(f"{name} must be a number in {span}, got {v!r}")
        if resume is None:
            raise InvalidInput(f"{name} applies to --resume CHECKPOINT only (cloning sets {cloning})")
    for name, least in (("resume_value_warmup", 0), ("resume_value_epochs", 1)):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise InvalidInput(f"{name} must be a whole number >= {least}, got {v!r}")
    if cfg.resume_value_warmup > 0 and resume is None:
        raise InvalidInput("resume_value_warmup applies to --resume CHECKPOINT only")
    tk = cfg.ppo.target_kl
    if tk is not None and (isinstance(tk, bool) or not isinstance(tk, (int, float)) or not tk > 0):
        raise InvalidInput(f"ppo.target_kl must be a positive number or null, got {tk!r}")
    # builds the teacher: a bad one or a bad config fails before any work
    taught = {"teacher": teacher_name(cfg.expert, cfg.expert_config)}
    d = cfg.ensemble_drives
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0:
        raise InvalidInput(f"ensemble_drives must be a share in [0, 1], got {d!r}")
    if d > 0 and not cfg.teacher_ensemble:
        raise InvalidInput("ensemble_drives is the share of DAgger episodes teacher_ensemble drives: "
                           "it needs teacher_ensemble")
    if cfg.teacher_ensemble:
        from craneassist.policies.ppo import PPOPolicy
        from craneassist.sim.env import observation_layout

        if resume is not None or not (cfg.bc_demos > 0 or cfg.bc_data):
            raise InvalidInput("teacher_ensemble labels the cloning and DAgger states: it needs bc_data or "
                               "bc_demos, and no --resume")
        for p in cfg.teacher_ensemble:  # a missing file or another layout is refused here
            if not isinstance(p, str):
                raise InvalidInput(f"teacher_ensemble takes checkpoint paths, got {p!r}")
            PPOPolicy.from_checkpoint(p, expect_layout=observation_layout(env_config(cfg).obs))
        taught["teacher"] = f"ensemble of {len(cfg.teacher_ensemble)}: " + ", ".join(
            Path(p).name for p in cfg.teacher_ensemble)  # the files' names, not this machine's paths
    if cfg.bc_data and cfg.dagger > 0 and Path(cfg.bc_data).resolve() == (Path(out) / "demonstrations.npz").resolve():
        raise InvalidInput(
            f"bc_data {cfg.bc_data} is this run's own demonstrations.npz, which DAgger rewrites with "
            "the aggregate: copy it elsewhere or pick another --out"
        )
    run = Run(out, cfg)
    workers = n_workers(cfg)
    ecfg = env_config(cfg)
    best = {"success": -1.0, "path": out / "best.zip"}

    def consider(stage: str, path: Path) -> None:
        s = evaluate_success(path, cfg, workers)
        run.record_eval(stage, s, path)
        if s["success_rate"] > best["success"]:
            best["success"] = s["success_rate"]
            # a copy of the stage's checkpoint, its record (teacher, grip gain) kept
            from craneassist.policies.ppo import read_layout, replace_layout

            tmp = best["path"].with_name(best["path"].name + ".part")
            shutil.copyfile(path, tmp)
            replace_layout(tmp, {**read_layout(path), "stage": stage, "success": s["success_rate"]})
            tmp.replace(best["path"])

    venv = None
    if cfg.ppo_steps > 0:
        n = cfg.ppo.n_envs
        fns = [_make_env_fn(ecfg, i, cfg.seed * 1000) for i in range(n)]
        venv = SubprocVecEnv(fns, start_method="forkserver") if n > 1 else DummyVecEnv(fns)
    env = venv if venv is not None else DummyVecEnv([lambda: make_env(ecfg)])
    if resume is not None:
        from stable_baselines3 import PPO

        # the rollout and update sizes and the discount are the config's (a checkpoint's own
        # are only its history; every run before session 8 used the paper's gamma and lambda)
        p = cfg.ppo
        custom = {"n_steps": p.n_steps, "batch_size": min(p.batch_size, p.n_steps * env.num_envs),
                  "n_epochs": p.n_epochs, "gamma": p.gamma, "gae_lambda": p.gae_lambda,
                  "target_kl": p.target_kl}
        if cfg.resume_learning_rate is not None:
            custom["learning_rate"] = float(cfg.resume_learning_rate)
        model = PPO.load(resume, env=env, device="cpu", custom_objects=custom)
        run.log(f"resumed from {resume} at {model.num_timesteps} PPO steps (n_steps {model.n_steps}, "
                f"batch {model.batch_size}, epochs {model.n_epochs}, learning rate {model.learning_rate:g}, "
                f"gamma {model.gamma:g}, lambda {model.gae_lambda:g})")
        if cfg.resume_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(float(cfg.resume_log_std))
            run.log(f"action log std set to {cfg.resume_log_std} (std {math.exp(cfg.resume_log_std):.3f})")
        if cfg.resume_value_warmup > 0:
            wrng = np.random.default_rng(cfg.seed + 7919)
            seeds = [int(x) for x in wrng.integers(0, 2**31 - 1, cfg.resume_value_warmup)]
            eps = rollouts(ecfg, seeds, cfg.difficulty, cfg.ppo.gamma, workers, str(resume), desc="value warm-up")
            run.env_steps += sum(e["steps"] for e in eps)
            k = max(1, len(eps) // 5)  # a fifth of the episodes judges the fit
            fit_value(model, stack(eps[k:] or eps), stack(eps[:k]), cfg.resume_value_epochs, cfg.bc_batch,
                      1e-3, cfg.seed, run.log)
    else:
        model = build_model(cfg, env)
        if cfg.init_from:
            gain = grip_gain(init_weights(model, Path(cfg.init_from), cfg))
            run.log(f"weights from {cfg.init_from}")
            if gain != 1.0:  # the fits keep it only with bc_saturation (docs/training.md, session 16)
                taught["init_grip_gain"] = gain
                run.log(f"the init's grip gain is {gain:g}" + ("" if cfg.bc_saturation else
                        "; without bc_saturation the fits pull its grip back toward +-1"))
    # 1-2: cloning and DAgger (demonstrations.npz keeps the data so far after every round)
    if (cfg.bc_demos > 0 or cfg.bc_data) and resume is None:
        rng = np.random.default_rng(cfg.seed)
        seeds = [int(s) for s in rng.integers(0, 2**31 - 1, cfg.bc_demos)]
        if cfg.bc_data:
            data, steps = load_demonstrations(Path(cfg.bc_data))
            run.env_steps += steps
            run.log(f"{len(data['action'])} demonstrated states from {cfg.bc_data} ({steps} env steps)")
            if Path(cfg.bc_data).resolve() != (out / "demonstrations.npz").resolve():
                save_demonstrations(out / "demonstrations.npz", data, run.env_steps)
        else:
            eps = rollouts(ecfg, seeds, cfg.difficulty, cfg.ppo.gamma, workers, desc="expert demos",
                           expert=cfg.expert, expert_config=cfg.expert_config)
            run.env_steps += sum(e["steps"] for e in eps)
            ok = sum(e["success"] for e in eps)
            run.log(f"{len(eps)} expert demos, {ok} successful, {run.env_steps} steps")
            data = stack([e for e in eps if e["success"]] or eps)
            save_demonstrations(out / "demonstrations.npz", data, run.env_steps)
        relabel(data, cfg.expert, ecfg.tip_speed, cfg.expert_config)
        if cfg.teacher_ensemble:  # the servo's phases stay (bc_balance), the labels are the ensemble's
            data["action"] = ensemble_labels(cfg.teacher_ensemble, data)
            run.log(f"{len(data['action'])} states labelled by the ensemble of {len(cfg.teacher_ensemble)}")
        behaviour_clone(model, data, cfg.bc_epochs, cfg.bc_batch, cfg.bc_lr, cfg.bc_value_weight,
                        cfg.seed, run.log, cfg.bc_yaw_weight, cfg.bc_balance, cfg.bc_action_weights,
                        cfg.bc_hard_weight, cfg.bc_saturation)
        _after_cloning(model, cfg)
        where = f"{out.parent.name}/{out.name}"
        path = save_checkpoint(model, out / "bc.zip", cfg, {**taught, "stage": f"bc ({where})"})
        consider("bc", path)
        for k in range(cfg.dagger):
            seeds = [int(s) for s in rng.integers(0, 2**31 - 1, cfg.dagger_episodes)]
            drives = [bool(x) for x in rng.random(cfg.dagger_episodes) < cfg.dagger_beta ** (k + 1)]
            if cfg.teacher_ensemble:  # the ensemble drives a share, the learner the rest
                n = round(cfg.ensemble_drives * cfg.dagger_episodes)
                drives = [bool(i < n) for i in rng.permutation(cfg.dagger_episodes)] if n else [False] * len(seeds)
            new = rollouts(ecfg, seeds, cfg.difficulty, cfg.ppo.gamma, workers, str(path),
                           desc=f"dagger {k + 1}", expert_drives=drives, expert=cfg.expert,
                           expert_config=cfg.expert_config,
                           driver="+".join(cfg.teacher_ensemble) if cfg.ensemble_drives > 0 else "")
            run.env_steps += sum(e["steps"] for e in new)
            fresh = stack(new)
            relabel(fresh, cfg.expert, ecfg.tip_speed, cfg.expert_config)  # labelled by this teacher already: the phases
            if cfg.teacher_ensemble:
                fresh["action"] = ensemble_labels(cfg.teacher_ensemble, fresh)
            data = stack([data, fresh])
            save_demonstrations(out / "demonstrations.npz", data, run.env_steps)
            behaviour_clone(model, data, cfg.dagger_epochs or cfg.bc_epochs, cfg.bc_batch, cfg.bc_lr,
                            cfg.bc_value_weight, cfg.seed + k + 1, run.log, cfg.bc_yaw_weight,
                            cfg.bc_balance, cfg.bc_action_weights, cfg.bc_hard_weight,
                            cfg.bc_saturation)
            _after_cloning(model, cfg)
            path = save_checkpoint(model, out / f"dagger_{k + 1}.zip", cfg,
                                   {**taught, "stage": f"dagger {k + 1} ({where})"})
            consider(f"dagger {k + 1}", path)
    # 3: PPO with the curriculum
    if cfg.ppo_steps > 0:
        from stable_baselines3.common.callbacks import CallbackList
        from stable_baselines3.common.logger import configure

        from craneassist.policies.curriculum import CurriculumCallback

        fmt = ["csv"]
        try:
            import tensorboard  # noqa: F401

            fmt.append("tensorboard")
        except ImportError:
            pass
        model.set_logger(configure(str(out / "logs"), fmt))
        cur_cfg = cfg.curriculum
        if cfg.bc_demos > 0 or cfg.bc_data:
            cur_cfg = replace(cur_cfg, start=cfg.difficulty)
        eval_env = make_env(env_config(cfg, library=None))
        steps0 = run.env_steps

        def on_lesson(cb):
            p = save_checkpoint(model, out / f"lesson_{cb.lesson}.zip", cfg, {"difficulty": cb.difficulty})
            run.log(f"lesson {cb.lesson} (d={cb.difficulty:.1f}) at {model.num_timesteps} PPO steps: {p.name}")

        cur = CurriculumCallback(eval_env, cur_cfg, on_lesson=on_lesson)
        def stage() -> None:
            # every stage keeps its own checkpoint (60-episode evaluations are too noisy to
            # pick by: the candidates get judged on more piles), and last.zip resumes
            path = save_checkpoint(model, out / f"ppo_{model.num_timesteps}.zip", cfg)
            shutil.copyfile(path, out / "last.zip")
            consider(f"ppo {model.num_timesteps}", path)

        stage_cb = _StageEval(stage,
                              every=max(cfg.ppo_steps // max(cfg.ppo_evals, 1), 1), run=run, steps0=steps0)
        model.learn(cfg.ppo_steps, callback=CallbackList([cur, stage_cb]), progress_bar=True,
                    reset_num_timesteps=resume is None)
        (out / "curriculum.json").write_text(json.dumps(cur.log, indent=1))
        eval_env.close()
    if venv is not None:
        venv.close()
    last = save_checkpoint(model, out / "last.zip", cfg)
    if cfg.ppo_steps > 0 or not best["path"].exists():
        consider("final", last)
    plot_training(out)
    run.log(f"best checkpoint {best['path']} (success {best['success']:.1%})")
    return best["path"]


def _stage_eval_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class StageEval(BaseCallback):
        def __init__(self, fn, every: int, run: Run, steps0: int):
            super().__init__()
            self.fn, self.every, self.run, self.steps0 = fn, every, run, steps0
            self._start, self._next = 0, every

        def _on_training_start(self) -> None:
            # a resumed model counts on from its checkpoint's steps: evaluate every `every`
            # steps of *this* run (not at every step until the count catches up)
            self._start = self.model.num_timesteps
            self._next = self._start + self.every

        def _on_step(self) -> bool:
            self.run.env_steps = self.steps0 + self.num_timesteps - self._start
            if self.num_timesteps >= self._next:
                self._next += self.every
                self.fn()
            return True

    return StageEval


def _StageEval(*a, **k):  # noqa: N802 (a class made on first use: SB3 is an optional extra)
    return _stage_eval_class()(*a, **k)


def first_reaching(evals: list[dict], levels=(0.5, 0.8, 0.9)) -> dict:
    """Env steps and wall-clock of the first evaluation at or above each success level
    (``None``: not reached), from the records of ``evals.jsonl``: the learning-efficiency table."""
    out = {}
    for level in levels:
        hit = next((e for e in sorted(evals, key=lambda e: e["env_steps"]) if e["success"] >= level), None)
        out[level] = None if hit is None else {"env_steps": hit["env_steps"], "wall_s": hit["wall_s"],
                                               "stage": hit["stage"]}
    return out


def read_evals(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "evals.jsonl"
    if not path.exists():
        raise InvalidInput(f"no evals.jsonl in {run_dir}")
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def chained_evals(run_dirs: list[Path]) -> list[dict]:
    """The records of runs each resumed from the one before (``--report A+B``): a later run's
    env steps and wall-clock counted on from the end of the runs before it."""
    out: list[dict] = []
    steps0 = wall0 = 0.0
    for run_dir in run_dirs:
        evals = read_evals(run_dir)
        if not evals:
            raise InvalidInput(f"no evaluation records in {run_dir}/evals.jsonl")
        out += [{**e, "env_steps": int(steps0 + e["env_steps"]), "wall_s": wall0 + e["wall_s"]} for e in evals]
        steps0, wall0 = out[-1]["env_steps"], max(e["wall_s"] for e in out)
    return out


def plot_training(out: Path) -> Path | None:
    """Training curve: evaluation success vs env steps, and the PPO reward/lesson if logged."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = [json.loads(x) for x in (out / "evals.jsonl").read_text().splitlines()] \
        if (out / "evals.jsonl").exists() else []
    prog = out / "logs" / "progress.csv"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    if evals:
        axes[0].plot([e["env_steps"] for e in evals], [100 * e["success"] for e in evals], "o-")
        for e in evals:
            axes[0].annotate(e["stage"], (e["env_steps"], 100 * e["success"]), fontsize=7)
    axes[0].set_xlabel("env steps")
    axes[0].set_ylabel("success at d=1 [%]")
    axes[0].set_ylim(0, 100)
    axes[0].set_title("evaluation")
    if prog.exists():
        import csv

        rows = list(csv.DictReader(prog.open()))
        xs = [float(r["time/total_timesteps"]) for r in rows if r.get("rollout/ep_rew_mean")]
        ys = [float(r["rollout/ep_rew_mean"]) for r in rows if r.get("rollout/ep_rew_mean")]
        if ys:
            axes[1].plot(xs, ys, alpha=0.4, label="reward")
            k = max(1, len(ys) // 20)
            sm = np.convolve(ys, np.ones(k) / k, mode="valid")
            axes[1].plot(xs[k - 1:], sm, label="smoothed")
        ls = [(float(r["time/total_timesteps"]), float(r["curriculum/lesson"])) for r in rows
              if r.get("curriculum/lesson")]
        if ls:
            ax2 = axes[1].twinx()
            ax2.step(*zip(*ls), "k--", where="post", label="lesson")
            ax2.set_ylabel("lesson")
        axes[1].legend(loc="lower right")
    axes[1].set_xlabel("PPO steps")
    axes[1].set_ylabel("episode reward")
    axes[1].set_title("PPO")
    fig.tight_layout()
    path = out / "training.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: index of the grip (open/close) in the 5 actions (tip velocity 3, rotate, grip)
GRIP = 4


def scale_grip(path: Path, gain: float, out: Path) -> Path:
    """Write ``out``: checkpoint ``path`` with the grip row of its action layer (weights and bias)
    multiplied by ``gain``, so its deterministic grip is ``clip(gain * g, -1, 1)``.

    The teacher's grip is only ever +1 or -1, and the clone regresses it, so near its decisions
    the clone closes at a fraction of the jaws' speed; a slow close holds far less often
    (docs/training.md, session 14). Everything else in the network, and its layout, is kept;
    the evaluations recorded inside describe the unscaled network and are dropped."""
    import torch
    from stable_baselines3 import PPO

    from craneassist.policies.ppo import require_layout, write_layout

    path, out = Path(path), Path(out)
    if not path.is_file():
        raise InvalidInput(f"checkpoint not found: {path}")
    if not (math.isfinite(gain) and gain > 0):
        raise InvalidInput(f"--grip-gain needs a finite gain > 0, got {gain}")
    if out.suffix != ".zip":
        raise InvalidInput(f"--out of --grip-gain must be a .zip file, got {out}")
    if out.resolve() == path.resolve():
        raise InvalidInput(f"--out must not overwrite the checkpoint it scales ({path})")
    layout = require_layout(path)
    model = PPO.load(path, device="cpu")
    with torch.no_grad():
        layer = model.policy.action_net
        layer.weight[GRIP].mul_(gain)
        layer.bias[GRIP].mul_(gain)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    kept = {k: v for k, v in layout.items() if k not in ("success", "record")}
    gain_total = grip_gain(layout) * gain
    write_layout(out, {**kept, "grip_gain": gain_total, "scaled_from": f"{path.parent.name}/{path.name}"})
    return out


def build_parser() -> argparse.ArgumentParser:
    """The ``craneassist train`` command line."""
    ap = argparse.ArgumentParser(prog="craneassist train", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/train"))
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--bc-demos", type=int, default=None, help="scripted-expert episodes to clone")
    ap.add_argument("--dagger", type=int, default=None, help="DAgger rounds after cloning")
    ap.add_argument("--ppo-steps", type=int, default=None, help="PPO steps after cloning")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--config", type=Path, default=None, help="JSON file of settings")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a setting, e.g. ppo.learning_rate=1e-4 (repeatable)")
    ap.add_argument("--resume", type=Path, default=None, help="continue PPO from a checkpoint")
    ap.add_argument("--report", nargs="+", default=None, metavar="RUN",
                    help="print the learning-efficiency table of finished runs and exit; "
                         "RUN1+RUN2 counts a run resumed from RUN1 on from RUN1's end")
    ap.add_argument("--average", type=Path, nargs="+", default=None, metavar="CKPT",
                    help="write --out FILE.zip: the checkpoints' weights averaged, and exit")
    ap.add_argument("--grip-gain", nargs=2, default=None, metavar=("CKPT", "K"),
                    help="write --out FILE.zip: CKPT with its grip output multiplied by K, and exit")
    return ap


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    """The run's settings from a parsed command line: the defaults, then ``--config``, then the
    flags, then each ``--set`` in order (a misspelt key or a bad value is refused here)."""
    pairs = config_from_file(a.config) if a.config else []
    for flag, key in (("seed", "seed"), ("bc_demos", "bc_demos"), ("dagger", "dagger"),
                      ("ppo_steps", "ppo_steps"), ("workers", "workers")):
        v = getattr(a, flag)
        if v is not None:
            pairs.append(f"{key}={v}")
    return apply_overrides(TrainConfig(), pairs + a.set)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.grip_gain:
        ckpt, k = a.grip_gain
        try:
            gain = float(k)
        except ValueError:
            raise InvalidInput(f"--grip-gain needs a number K, got {k!r}") from None
        path = scale_grip(Path(ckpt), gain, a.out)
        print(f"grip gain {gain:g}: {path}")
        return 0
    if a.average:
        path = average_checkpoints(a.average, a.out)
        print(f"averaged {len(a.average)} checkpoints: {path}")
        return 0
    if a.report:
        print("| run | max success | " + " | ".join(f"to {int(100 * lv)} %" for lv in (0.5, 0.8, 0.9)) + " |")
        print("|---|---|---|---|---|")
        for run_dir in a.report:
            evals = chained_evals([Path(x) for x in run_dir.split("+")])
            cells = []
            for hit in first_reaching(evals).values():
                cells.append("not reached" if hit is None else
                             f"{hit['env_steps']:,} steps, {hit['wall_s'] / 60:.0f} min ({hit['stage']})")
            best = max(e["success"] for e in evals)
            print(f"| {run_dir} | {best:.1%} | " + " | ".join(cells) + " |")
        return 0
    cfg = config_from_args(a)
    if cfg.bc_demos == 0 and not cfg.bc_data and cfg.ppo_steps == 0:
        raise InvalidInput("nothing to train: give --bc-demos N (or --set bc_data=FILE) and/or --ppo-steps N")
    best = train(cfg, a.out, a.resume)
    print(f"best checkpoint: {best}")
    return 0
