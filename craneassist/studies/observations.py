"""Observation groups the studies perturb, and a policy that perceives them with noise.

A *group* is one scalar of the observation's ``"state"`` (by its name in
:class:`craneassist.sim.observation.ObservationLayout`), one camera channel (``depth``,
``grey``), or an alias of several scalars noised together (:data:`ALIASES`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from craneassist.errors import UnknownName
from craneassist.kinematics.types import TipCommand
from craneassist.policies.base import Policy
from craneassist.sim.observation import GROUPS, PAPER_LAYOUT, ObservationLayout

#: named groups of scalars besides the single ones (noised together)
ALIASES: dict[str, tuple[str, ...]] = {"rel_pos": GROUPS["rel"], "velocity": GROUPS["vel"]}

# scalars with an info field that carries the same quantity (the same positions in every
# layout: a variant's extra scalars come after the paper's 16)
_REL = range(PAPER_LAYOUT.group("rel").start, PAPER_LAYOUT.group("rel").stop)
_VEL = range(PAPER_LAYOUT.group("vel").start, PAPER_LAYOUT.group("vel").stop)
_ROTATOR = PAPER_LAYOUT.index("rotator_angle")
_JAW = PAPER_LAYOUT.index("jaw_opening")


def layout_of(n_state: int, channels: list[str] | tuple[str, ...]) -> ObservationLayout:
    """The observation layout with ``n_state`` scalars and camera ``channels``."""
    return ObservationLayout.from_record({"state": n_state, "channels": list(channels)})


def default_groups(n_state: int, channels: list[str] | tuple[str, ...]) -> list[str]:
    """Each scalar of the layout, then each camera channel."""
    return list(layout_of(n_state, channels).scalars) + list(channels)


def resolve_group(
    name: str, n_state: int, channels: list[str] | tuple[str, ...]
) -> tuple[list[int], list[int]]:
    """(state indices, camera channel indices) that group ``name`` noises."""
    channels = list(channels)
    names = list(layout_of(n_state, channels).scalars)
    if name in channels:
        return [], [channels.index(name)]
    members = ALIASES.get(name, (name,))
    if all(m in names for m in members):
        return [names.index(m) for m in members], []
    raise UnknownName("observation group", name, names + channels + list(ALIASES))


class NoisyPolicy(Policy):
    """``policy`` acting on observations with Gaussian noise on some scalars / channels.

    ``state_sigma[i]`` and ``camera_sigma[c]`` are the noise's standard deviations (same units
    as the observation); ``rng`` draws them, fresh every tick. The noise is on what the policy
    perceives, not on the simulation. A privileged policy (the scripted expert) reads the
    env's ``info`` rather than the observation, so the same noise is mirrored onto the info
    fields that carry the same quantity (relative position -> ``target``, velocity ->
    ``grapple_vel``, rotator angle -> ``grapple_yaw``, jaw opening -> ``jaw_open_fraction``);
    ``limits`` (the world's, or a function giving them, read at the first tick: a fresh env
    knows them only after its first reset) scale that mirror.
    """

    def __init__(
        self,
        policy: Policy,
        state_sigma: dict[int, float],
        camera_sigma: dict[int, float],
        rng: np.random.Generator,
        limits: dict[str, float] | Callable[[], dict[str, float]] | None = None,
    ):
        self.policy = policy
        self.state_sigma = dict(state_sigma)
        self.camera_sigma = dict(camera_sigma)
        self.rng = rng
        self._limits = limits
        self.tip_speed = policy.tip_speed
        self.name = f"noisy-{policy.name}"

    @property
    def limits(self) -> dict[str, float]:
        """The world's observation scales (read once, at the first use)."""
        if callable(self._limits):
            self._limits = self._limits()
        return self._limits or {}

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        obs = dict(obs)
        state = np.array(obs["state"], dtype=np.float32)
        noise = {i: float(self.rng.normal(0.0, s)) for i, s in self.state_sigma.items()}
        for i, n in noise.items():
            state[i] += n
        obs["state"] = state
        if self.camera_sigma:
            cam = np.array(obs["camera"], dtype=np.float32)
            for c, s in self.camera_sigma.items():
                cam[c] += self.rng.normal(0.0, s, cam[c].shape).astype(np.float32)
            obs["camera"] = cam
        if info is not None and noise:
            info = self._mirror(dict(info), noise)
        return self.policy.act(obs, info)

    def _mirror(self, info: dict, noise: dict[int, float]) -> dict:
        if any(i in noise for i in _REL) and "target" in info:
            t = np.array(info["target"], dtype=float)
            for k, i in enumerate(_REL):
                t[k] -= noise.get(i, 0.0)  # rel = grapple - target
            info["target"] = t
        if any(i in noise for i in _VEL) and "grapple_vel" in info:
            info["grapple_vel"] = np.asarray(info["grapple_vel"], float) + [
                noise.get(i, 0.0) for i in _VEL
            ]
        if _ROTATOR in noise and "grapple_yaw" in info:
            info["grapple_yaw"] = float(info["grapple_yaw"]) + noise[_ROTATOR] * self.limits.get(
                "rotator_angle", 1.0
            )
        if _JAW in noise and "jaw_open_fraction" in info:
            info["jaw_open_fraction"] = float(info["jaw_open_fraction"]) + noise[_JAW]
        return info
