"""The learned grasping agent: a Stable-Baselines3 PPO checkpoint behind the Policy interface."""

from __future__ import annotations

import json
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand, command_from_action
from craneassist.policies.base import Policy

#: the checkpoint shipped in the package (made by the command in docs/training.md)
SHIPPED = "ppo_grasp.zip"
#: a behaviour-cloned network (cloning + 2 DAgger rounds from the servo expert's "loose"
#: preset; 87.4 % on the 1000 piles of record), which the paper's studies in
#: docs/results.md were measured on: ``load("ppo-clone")``
CLONE = "ppo_clone.zip"
#: what every checkpoint written by ``craneassist train`` records beside the SB3 model
LAYOUT_FILE = "craneassist_layout.json"


def shipped_checkpoint(name: str = SHIPPED) -> Path:
    return Path(str(resources.files("craneassist.policies") / "data" / name))


def read_layout(path: Path) -> dict | None:
    """The observation layout recorded in a checkpoint, or None for a plain SB3 zip."""
    try:
        with zipfile.ZipFile(path) as z:
            if LAYOUT_FILE not in z.namelist():
                return None
            return json.loads(z.read(LAYOUT_FILE))
    except (zipfile.BadZipFile, OSError, json.JSONDecodeError) as exc:
        raise InvalidInput(f"{path} is not a craneassist/SB3 checkpoint: {exc}") from exc


def require_layout(path: Path) -> dict:
    """The layout recorded in checkpoint ``path``; refuses a file without one."""
    layout = read_layout(path)
    if layout is None:
        raise InvalidInput(f"{path} has no {LAYOUT_FILE}: not written by craneassist train")
    return layout


def write_layout(path: Path, layout: dict) -> None:
    """Record the observation layout inside an SB3 zip (so a mismatch can be refused)."""
    with zipfile.ZipFile(path, "a") as z:
        if LAYOUT_FILE not in z.namelist():
            z.writestr(LAYOUT_FILE, json.dumps(layout))


def replace_layout(path: Path, layout: dict) -> None:
    """Rewrite the layout record of checkpoint ``path`` (the SB3 entries are copied unchanged)."""
    path = Path(path)
    read_layout(path)  # a foreign file is refused before anything is written
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename != LAYOUT_FILE:
                dst.writestr(item, src.read(item.filename))
        dst.writestr(LAYOUT_FILE, json.dumps(layout))
    tmp.replace(path)  # atomic: an interrupted rewrite leaves the checkpoint as it was


def network_inputs(model) -> dict:
    """What an SB3 model's network takes: camera channels and state scalars, read from its
    observation space and, where it has them, its first convolution's and the state scaling's
    weights (``{"channels": C, "state": S}``; C is 0 without a camera)."""
    spaces = getattr(model.observation_space, "spaces", {})
    got = {
        "channels": int(spaces["camera"].shape[0]) if "camera" in spaces else 0,
        "state": int(spaces["state"].shape[0]) if "state" in spaces else -1,
    }
    weights = model.policy.state_dict()
    conv = weights.get("features_extractor.cnn.0.weight")
    scale = weights.get("features_extractor.state_scale")
    for key, n in (
        ("channels", None if conv is None else conv.shape[1]),
        ("state", None if scale is None else scale.shape[0]),
    ):
        if n is not None and int(n) != got[key]:
            got[key] = -1  # the weights disagree with the space: no layout fits
    return got


def check_network_layout(model, layout: dict, path: Path) -> None:
    """Refuse (InvalidInput) a checkpoint whose layout record (camera channels, number of
    state scalars) disagrees with what its network takes (:func:`network_inputs`)."""
    want = {"channels": len(layout.get("channels") or []), "state": layout.get("state")}
    got = network_inputs(model)
    if got != want:
        raise InvalidInput(
            f"checkpoint {Path(path).name} records {want['channels']} camera channels "
            f"{list(layout.get('channels') or [])} and {want['state']} state scalars, but its "
            f"network takes {got['channels']} channels and {got['state']} scalars: its layout "
            "record does not describe its weights"
        )


def recorded_success(layout: dict | None) -> float:
    """The success a checkpoint records: its evaluation of record (``craneassist eval
    --record``) where it has one, else its training-stage evaluation, else 0."""
    layout = layout or {}
    rec = layout.get("record") or {}
    return float(rec.get("success", layout.get("success", 0.0)))


def head_mean(policy, features):
    """The Gaussian's mean (the deterministic action) of an SB3 actor-critic ``policy`` from its
    features: the actor MLP, then the action layer."""
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


class PPOPolicy(Policy):
    """Deterministic actions of a trained PPO model."""

    def __init__(self, model, layout: dict, path: Path | None = None):
        self.model = model
        self.layout = layout
        self.path = path
        self.tip_speed = float(layout.get("tip_speed", 1.0))
        self._net64 = None  # the policy network in float64, made on first use

    def mean_action(self, obs: dict) -> np.ndarray:
        """The network's mean action (the deterministic one), unclipped, as float32.

        Computed in float64 and rounded once. In float32 the convolutions' kernels differ
        by CPU (oneDNN picks them by instruction set): the same observation gave actions
        up to 2.5e-3 apart, and the same agent on the same 1000 piles succeeded on 962 on
        one machine and 956 on another (docs/training.md). The float64 results
        differ by rounding only (~1e-16), far below float32's step, so the actions, and the
        episodes, are the same on every machine. A batch (leading axis) is accepted."""
        import torch

        if self._net64 is None:
            import copy

            self._net64 = copy.deepcopy(self.model.policy).double().eval()
        net = self._net64
        single = np.ndim(obs["state"]) == 1
        t = {k: torch.as_tensor(np.asarray(v, dtype=np.float64)) for k, v in obs.items()}
        if single:
            t = {k: v.unsqueeze(0) for k, v in t.items()}
        with torch.no_grad():
            # no SB3 preprocessing (extract_features): it would cast to float32
            mean = head_mean(net, net.pi_features_extractor(t))
        out = mean.numpy().astype(np.float32)
        return out[0] if single else out

    @classmethod
    def from_checkpoint(cls, path: str | Path, expect_layout: dict | None = None) -> PPOPolicy:
        """Load ``path``; refuse it if its observation layout differs from ``expect_layout``
        (default: the paper's layout, camera depth + grey and 16 scalars)."""
        from stable_baselines3 import PPO

        from craneassist.sim.config import ObservationConfig
        from craneassist.sim.env import observation_layout

        path = Path(path)
        if not path.is_file():
            raise InvalidInput(f"checkpoint not found: {path}")
        layout = require_layout(path)
        want = expect_layout or observation_layout(ObservationConfig())
        got = {k: layout.get(k) for k in want}
        if got != want:
            raise InvalidInput(
                f"checkpoint {path.name} was trained on observations {got}, not {want}; "
                "pass the matching ObservationConfig variant"
            )
        try:
            model = PPO.load(path, device="cpu")
        except Exception as exc:  # SB3 raises many kinds on a foreign zip
            raise InvalidInput(f"cannot load checkpoint {path}: {exc}") from exc
        check_network_layout(model, layout, path)
        return cls(model, layout, path)

    def _check(self, obs: Any) -> None:
        if not isinstance(obs, dict) or "state" not in obs:
            raise InvalidInput("PPOPolicy.act needs the env's observation dict (camera, state)")
        n = np.shape(obs["state"])[-1]
        if n != self.layout["state"]:
            raise InvalidInput(
                f"observation has {n} scalars, the checkpoint expects {self.layout['state']}"
            )

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        self._check(obs)
        return command_from_action(np.clip(self.mean_action(obs), -1.0, 1.0), self.tip_speed)

    def predict(self, obs, state=None, episode_start=None, deterministic=True, info=None):
        self._check(obs)
        if deterministic:
            action = self.mean_action(obs)
        else:  # a sample of SB3's Gaussian (float32, as PPO trained it)
            action, _ = self.model.predict(obs, deterministic=False)
        return np.clip(action, -1.0, 1.0).astype(np.float32), None


def load_clone(**kwargs) -> PPOPolicy:
    """The behaviour-cloned network the paper's studies were measured on (``load("ppo-clone")``):
    cloning and 2 DAgger rounds from the servo expert's "loose" preset, no grip gain."""
    return load_shipped(name=CLONE, **kwargs)


def load_shipped(name: str = SHIPPED, **kwargs) -> PPOPolicy:
    """A checkpoint shipped in the package, by file name. The default is the agent of
    ``load("ppo")``: one network of the paper's size, trained by behaviour cloning and DAgger
    from an ensemble of five cloned agents (docs/training.md)."""
    path = shipped_checkpoint(name)
    if not path.is_file():
        raise InvalidInput(
            f"no shipped PPO checkpoint at {path}; train one with 'craneassist train' "
            "(docs/training.md) or load a checkpoint path"
        )
    return PPOPolicy.from_checkpoint(path, **kwargs)
