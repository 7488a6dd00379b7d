"""The plugin interface: every policy turns an observation into a TipCommand."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from craneassist.kinematics.types import TipCommand, action_from_command


class Policy(ABC):
    """A source of crane-tip commands: a learned agent, a scripted expert, an operator.

    ``act`` is called once per control tick. Privileged policies (the scripted expert) read
    what they need from the environment's ``info`` (target pose, log poses); learned ones use
    only ``obs``.
    """

    #: registry name, set by :func:`craneassist.policies.register`
    name: str = ""
    #: tip speed that a full-scale action means [m/s]; matches the env's action scaling
    tip_speed: float = 1.0

    def reset(self) -> None:  # noqa: B027 (a no-op default, not abstract)
        """Forget any episode state; called at the start of every episode."""

    @abstractmethod
    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        """The command for this tick."""

    def predict(
        self,
        obs: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        info: dict | None = None,
    ) -> tuple[np.ndarray, None]:
        """Stable-Baselines3-style call: the normalised action (5,) and no recurrent state."""
        return action_from_command(self.act(obs, info), self.tip_speed), None


class ZeroPolicy(Policy):
    """Commands nothing: tip still, rotator still, grapple held."""

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        return TipCommand.zero()
