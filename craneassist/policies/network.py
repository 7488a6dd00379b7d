"""The paper's network: a small CNN on the 2 x 64 x 64 camera, concatenated with the scalars.

Feature extractor: 3 conv layers of 8 filters (kernels 8, 4, 3; strides 4, 2, 1), ReLU, then a
linear layer to 64 features; the state vector is concatenated unchanged. Policy and value heads
of (64, 64) with tanh are SB3's ``net_arch``; :func:`policy_kwargs` builds the whole setting.

An asymmetric actor-critic (:class:`AsymmetricActorCriticPolicy`, Pinto et al. 2018) gives the
value head privileged inputs the actor never reads: the observation key
:data:`~craneassist.sim.observation.PRIVILEGED_KEY`, appended after the actor's features. The
actor's layers and its actions are those of the plain network; acting needs no privileged key.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from craneassist.errors import InvalidInput, require
from craneassist.sim.observation import PAPER_LAYOUT, PRIVILEGED_KEY

torch = require("torch", "rl")
nn = torch.nn
_sb3_layers = require("stable_baselines3.common.torch_layers", "rl")
_sb3_policies = require("stable_baselines3.common.policies", "rl")
_sb3_utils = require("stable_baselines3.common.utils", "rl")


@dataclass(frozen=True)
class NetworkConfig:
    conv_filters: tuple[int, int, int] = (8, 8, 8)
    conv_kernels: tuple[int, int, int] = (8, 4, 3)
    conv_strides: tuple[int, int, int] = (4, 2, 1)
    camera_features: int = 64
    head: tuple[int, int] = (64, 64)  # policy and value heads, tanh
    # Fixed input scaling of the paper's 16 scalars (not learned): the observation layout's
    # (craneassist.sim.observation.PAPER_SCALARS). Extra scalars of the ablation variants are
    # in [-1, 1] already (scale 1). Keeps the tanh heads out of saturation; without it cloning
    # drifted (docs/training.md).
    state_scale: tuple[float, ...] = PAPER_LAYOUT.scales
    # Fixed (parameter-free) normalisation of each camera channel of each image before the
    # convolutions: "standardize" = (x - mean) / max(std, camera_std_floor), "none" = as
    # rendered. The rendered depth of a pile spans ~0.08 of its [0, 1] range and the grey
    # ~0.3, so without it the log edges the yaw must be read from are a faint signal on a
    # large offset. Measured: cloning the same 564 demonstrations gave 63 % success with
    # "none" and 8 % with "standardize" (it amplifies near-uniform views into noise), so the
    # default is "none" (docs/training.md).
    camera_norm: str = "none"
    camera_std_floor: float = 0.01


class CraneCNN(_sb3_layers.BaseFeaturesExtractor):
    """SB3 features extractor for ``Dict(camera=Box(C, 64, 64), state=Box(S))``.

    The camera is expected already scaled (the env renders floats in [0, 1]), channel-first.
    An observation without a ``camera`` key (the "-cameras" ablation) passes the state only.
    A space with a :data:`PRIVILEGED_KEY` appends those inputs, unscaled, after the camera
    features and the state (``actor_dim`` features are the actor's); an observation without the
    key gives the actor's features alone.
    """

    def __init__(self, observation_space, config: NetworkConfig | None = None):
        cfg = config or NetworkConfig()
        spaces = observation_space.spaces
        n_state = int(spaces["state"].shape[0])
        has_camera = "camera" in spaces
        n_cam = cfg.camera_features if has_camera else 0
        n_priv = int(spaces[PRIVILEGED_KEY].shape[0]) if PRIVILEGED_KEY in spaces else 0
        super().__init__(observation_space, features_dim=n_cam + n_state + n_priv)
        self.has_camera = has_camera
        self.n_privileged = n_priv
        self.actor_dim = n_cam + n_state
        self.camera_norm = getattr(cfg, "camera_norm", "none")
        self.camera_std_floor = float(getattr(cfg, "camera_std_floor", 0.01))
        if self.camera_norm not in ("none", "standardize"):
            from craneassist.errors import InvalidInput

            raise InvalidInput(
                f"camera_norm must be 'none' or 'standardize', got {self.camera_norm!r}"
            )
        scale = list(cfg.state_scale[:n_state]) + [1.0] * max(0, n_state - len(cfg.state_scale))
        self.register_buffer("state_scale", torch.tensor(scale, dtype=torch.float32))
        if has_camera:
            c, h, w = spaces["camera"].shape
            layers: list[nn.Module] = []
            prev = c
            for f, k, s in zip(cfg.conv_filters, cfg.conv_kernels, cfg.conv_strides):
                layers += [nn.Conv2d(prev, f, kernel_size=k, stride=s), nn.ReLU()]
                prev = f
            layers.append(nn.Flatten())
            self.cnn = nn.Sequential(*layers)
            with torch.no_grad():
                n_flat = self.cnn(torch.zeros(1, c, h, w)).shape[1]
            self.linear = nn.Sequential(nn.Linear(n_flat, cfg.camera_features), nn.ReLU())

    def forward(self, observations):
        parts = [observations["state"] * self.state_scale]
        if self.has_camera:
            cam = observations["camera"]
            if self.camera_norm == "standardize":
                mean = cam.mean(dim=(2, 3), keepdim=True)
                std = cam.std(dim=(2, 3), keepdim=True).clamp_min(self.camera_std_floor)
                cam = (cam - mean) / std
            parts.insert(0, self.linear(self.cnn(cam)))
        if self.n_privileged and PRIVILEGED_KEY in observations:
            parts.append(observations[PRIVILEGED_KEY].to(parts[0].dtype))
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)


def reads_privileged(policy) -> bool:
    """Whether an SB3 actor-critic's value head reads privileged inputs (an asymmetric critic:
    its features extractor appends :data:`PRIVILEGED_KEY`)."""
    return getattr(policy.features_extractor, "n_privileged", 0) > 0


class SplitMlpExtractor(_sb3_layers.MlpExtractor):
    """SB3's policy and value MLPs, the policy's reading only the first ``actor_dim`` features
    (the value's reads them all: the actor's and the privileged ones)."""

    def __init__(self, feature_dim, net_arch, activation_fn, device, actor_dim: int):
        super().__init__(feature_dim, net_arch, activation_fn, device)
        sizes = net_arch.get("pi", []) if isinstance(net_arch, dict) else net_arch
        layers: list[nn.Module] = []
        last = int(actor_dim)
        for size in sizes:
            layers += [nn.Linear(last, size), activation_fn()]
            last = size
        self.policy_net = nn.Sequential(*layers).to(_sb3_utils.get_device(device))
        self.actor_dim = int(actor_dim)

    def forward_actor(self, features):
        return self.policy_net(features[..., : self.actor_dim])


class AsymmetricActorCriticPolicy(_sb3_policies.MultiInputActorCriticPolicy):
    """SB3's actor-critic on :class:`CraneCNN` whose value head alone also reads the
    observation's :data:`PRIVILEGED_KEY`. ``predict`` without that key (acting in an env that
    does not provide it) fills it with zeros, which the actor does not read."""

    def __init__(self, observation_space, *args, **kwargs):
        if PRIVILEGED_KEY not in getattr(observation_space, "spaces", {}):
            raise InvalidInput(
                f"an asymmetric critic needs an observation key {PRIVILEGED_KEY!r} "
                "(craneassist.sim.env.CriticObservation adds it)"
            )
        super().__init__(observation_space, *args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitMlpExtractor(
            self.features_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            device=self.device,
            actor_dim=self.features_extractor.actor_dim,
        )

    def obs_to_tensor(self, observation):
        if isinstance(observation, dict) and PRIVILEGED_KEY not in observation:
            lead = np.shape(observation["state"])[:-1]
            shape = self.observation_space[PRIVILEGED_KEY].shape
            observation = {**observation, PRIVILEGED_KEY: np.zeros((*lead, *shape), np.float32)}
        return super().obs_to_tensor(observation)


def policy_kwargs(config: NetworkConfig | None = None) -> dict:
    """``policy_kwargs`` for ``PPO("MultiInputPolicy", ...)`` giving the paper's network."""
    cfg = config or NetworkConfig()
    return dict(
        features_extractor_class=CraneCNN,
        features_extractor_kwargs=dict(config=cfg),
        net_arch=dict(pi=list(cfg.head), vf=list(cfg.head)),
        activation_fn=nn.Tanh,
        normalize_images=False,
        share_features_extractor=True,
    )
