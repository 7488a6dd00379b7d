"""Several learned checkpoints driven as one: the mean of their mean actions.

The law (docs/training.md): each member's *unclipped* mean action is averaged,
then clipped to the action bounds as the env does. A member whose grip output is scaled x16
(``craneassist train --grip-gain``) counts as a vote of 16, so the averaged grip still closes
at full speed where most members close, instead of the part speed a mean of clipped grips
would give. ``load("a.zip+b.zip")`` builds one, so ``craneassist eval --policy a.zip+b.zip``
evaluates it; ``TrainConfig.teacher_ensemble`` distils one into a single network of the paper's
size.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand, command_from_action
from craneassist.policies.base import Policy


def ensemble_mean(actions) -> np.ndarray:
    """The ensemble's action from its members' unclipped mean actions (members on axis 0)."""
    return np.clip(np.mean(np.asarray(actions, dtype=np.float64), axis=0), -1.0, 1.0)


class EnsemblePolicy(Policy):
    """Drives :func:`ensemble_mean` of ``members`` (policies with ``mean_action`` and ``tip_speed``)."""

    def __init__(self, members: list):
        if not members:
            raise InvalidInput("an ensemble needs one member or more")
        plain = [
            str(getattr(m, "name", None) or type(m).__name__)
            for m in members
            if not hasattr(m, "mean_action")
        ]
        if plain:
            raise InvalidInput(
                f"an ensemble averages learned policies' mean actions; {', '.join(plain)} has none"
            )
        speeds = {float(m.tip_speed) for m in members}
        if len(speeds) != 1:
            raise InvalidInput(f"the members scale the tip velocity differently: {sorted(speeds)}")
        self.members = list(members)
        self.tip_speed = speeds.pop()

    def mean_action(self, obs: dict) -> np.ndarray:
        """The clipped mean of the members' mean actions (a batch on the leading axis too)."""
        return ensemble_mean([m.mean_action(obs) for m in self.members])

    def act(self, obs: Any, info: dict | None = None) -> TipCommand:
        return command_from_action(self.mean_action(obs), self.tip_speed)
