"""Checkpoints: an SB3 PPO zip with the observation layout and the run's record inside.

Every checkpoint ``craneassist train`` writes records its observation layout (camera
channels, number of scalars, tip speed, variant), the run's seed, and where known its
teacher, stage and stage evaluation (:func:`save_checkpoint`), so a checkpoint of another
layout is refused (:func:`init_weights`). :func:`average_checkpoints` writes the mean of
several checkpoints' weights, :func:`scale_grip` one with its grip output scaled.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig, env_config
from craneassist.learning.imitation import GRIP


def grip_gain(layout: dict) -> float:
    """The grip gain a checkpoint's weights carry: its own ``--grip-gain`` (``grip_gain``), else
    that of the network its run started from (``init_grip_gain``), else 1."""
    return float(layout.get("grip_gain", layout.get("init_grip_gain", 1.0)))


def save_checkpoint(model, path: Path, cfg: TrainConfig, extra: dict | None = None) -> Path:
    """Write ``model`` to ``path`` with the run's observation layout, tip speed [m/s], variant
    and seed recorded inside, and ``extra`` (teacher, stage, ...)."""
    from craneassist.policies.ppo import write_layout
    from craneassist.sim.env import observation_layout

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    ecfg = env_config(cfg)
    layout = {
        **observation_layout(ecfg.obs),
        "tip_speed": ecfg.tip_speed,
        "variant": cfg.obs_variant,
        "seed": cfg.seed,
        **(extra or {}),
    }
    write_layout(path, layout)
    return path


def keep_best(path: Path, best: Path, stage: str, success: float) -> None:
    """Copy checkpoint ``path`` to ``best`` with its record (teacher, grip gain) kept and its
    ``stage`` and stage evaluation's ``success`` added; atomically."""
    from craneassist.policies.ppo import read_layout, replace_layout

    tmp = best.with_name(best.name + ".part")
    shutil.copyfile(path, tmp)
    replace_layout(tmp, {**read_layout(path), "stage": stage, "success": success})
    tmp.replace(best)


def init_weights(model, path: Path, cfg: TrainConfig) -> dict:
    """Load the policy (and value) weights of checkpoint ``path`` into ``model`` and return its
    layout; refuses a checkpoint trained on another observation layout or network (a plain
    network goes into an asymmetric critic's, :func:`~.ppo.load_policy_weights`)."""
    from craneassist.learning.ppo import load_policy_weights
    from craneassist.policies.ppo import PPOPolicy
    from craneassist.sim.env import observation_layout

    src = PPOPolicy.from_checkpoint(path, expect_layout=observation_layout(env_config(cfg).obs))
    load_policy_weights(model.policy, src.model.policy.state_dict(), f"init_from {path}")
    return src.layout


def average_checkpoints(paths: list[Path], out: Path) -> Path:
    """Write ``out``: the checkpoints' policy and value weights averaged ("model soup", uniform
    weight averaging of one run's PPO stages). All must share the observation layout, the
    network and the grip gain; the optimizer state and settings are the last one's, so ``out``
    can be resumed."""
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
            raise InvalidInput(
                f"{x} was trained on observations {lay} unlike {paths[0]}'s {layouts[0]}"
            )
        if gain != gains[0]:
            raise InvalidInput(
                f"{x} has grip gain {gain}, {paths[0]} {gains[0]} (--grip-gain): "
                "average unscaled checkpoints"
            )
    models = [PPO.load(x, device="cpu") for x in paths]
    dicts = [m.policy.state_dict() for m in models]
    shapes = {k: tuple(v.shape) for k, v in dicts[0].items()}
    for x, d in zip(paths, dicts):
        if {k: tuple(v.shape) for k, v in d.items()} != shapes:
            raise InvalidInput(f"{x} has another network than {paths[0]}")
    with torch.no_grad():
        avg = {
            k: torch.stack([d[k].double() for d in dicts]).mean(0).to(dicts[-1][k].dtype)
            for k in shapes
        }
    model = models[-1]
    model.policy.load_state_dict(avg)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    # the last one's evaluations describe another network: the soup carries none
    layout = {k: v for k, v in layouts[-1].items() if k not in ("stage", "success", "record")}
    write_layout(out, {**layout, "averaged": [f"{x.parent.name}/{x.name}" for x in paths]})
    return Path(out)


def scale_grip(path: Path, gain: float, out: Path) -> Path:
    """Write ``out``: checkpoint ``path`` with the grip row of its action layer (weights and bias)
    multiplied by ``gain``, so its deterministic grip is ``clip(gain * g, -1, 1)``.

    The teacher's grip is only ever +1 or -1, and the clone regresses it, so near its decisions
    the clone closes at a fraction of the jaws' speed; a slow close holds far less often
    (docs/training.md). Everything else in the network, and its layout, is kept; the
    evaluations recorded inside describe the unscaled network and are dropped."""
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
    total = grip_gain(layout) * gain
    write_layout(
        out, {**kept, "grip_gain": total, "scaled_from": f"{path.parent.name}/{path.name}"}
    )
    return out
