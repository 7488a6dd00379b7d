"""What PPO's updates add when they fine-tune a clone: a critic-only start and a decaying
cloning term.

PPO started from a cloned network forgets the cloned behaviour fast: its critic knows nothing
of the clone's returns, so the first advantages are noise that the actor follows, and nothing
pulls the actor back toward what the teacher showed. :class:`UpdateHooks` (a Stable-Baselines3
callback) hooks the policy optimizer's step (``torch.optim.Optimizer.register_step_pre_hook``),
so each of PPO's gradient steps, after PPO's own loss has been back-propagated and clipped to
``ppo.max_grad_norm``, is changed thus, ``t`` being the PPO env steps of the stage so far:

- ``t <= ppo_critic_steps``: only the value head (its MLP and output layer) keeps its
  gradients; the actor, its action noise and the shared camera features stay as cloned while
  the critic learns the returns of the clone's own noisy rollouts;
- after that, with ``ppo_bc_weight`` > 0, the gradient of ``w(t) * L_bc`` is added, where
  ``L_bc`` is the cloning loss of :func:`~craneassist.learning.imitation.behaviour_clone`
  (the policy mean's squared error to the teacher's labels, weighted by teacher phase and by
  action as the cloning was) on ``ppo_bc_batch`` states drawn from the run's demonstrations,
  and ``w(t) = ppo_bc_weight * 0.5 ** (t / ppo_bc_half_life)`` (half life 0: constant): the
  decaying demonstration term of DAPG (Rajeswaran et al., RSS 2018). The sum is clipped to
  ``ppo.max_grad_norm`` again.

The weight and the cloning loss are logged as ``anchor/weight`` and ``anchor/bc_loss``.
"""

from __future__ import annotations

import numpy as np

from craneassist.errors import require
from craneassist.learning.config import TrainConfig, check_action_weights
from craneassist.learning.imitation import action_error, batch_obs, phase_weights

_cb = require("stable_baselines3.common.callbacks", "rl")


def bc_weight(cfg: TrainConfig, t: int) -> float:
    """The cloning term's weight after ``t`` PPO steps of the stage (0 while only the critic
    learns)."""
    if t <= cfg.ppo_critic_steps or cfg.ppo_bc_weight <= 0:
        return 0.0
    if cfg.ppo_bc_half_life <= 0:
        return float(cfg.ppo_bc_weight)
    return float(cfg.ppo_bc_weight * 0.5 ** ((t - cfg.ppo_critic_steps) / cfg.ppo_bc_half_life))


def value_parameters(policy) -> list:
    """The parameters of an SB3 actor-critic's value head alone (its MLP and output layer)."""
    return [
        *policy.mlp_extractor.value_net.parameters(),
        *policy.value_net.parameters(),
    ]


class UpdateHooks(_cb.BaseCallback):
    """The critic-only start and the decaying cloning term (see the module docstring) on a PPO
    model's updates; ``data`` are the demonstrations (:func:`~.demonstrations.stack`'s arrays)
    the cloning term draws from (None: no cloning term), ``start`` the model's PPO step count
    when the stage began."""

    def __init__(self, cfg: TrainConfig, data: dict | None, start: int = 0):
        super().__init__()
        self.cfg, self.data, self.start = cfg, data, int(start)
        self.rng = np.random.default_rng(cfg.seed + 104_729)
        self.state_weights = None
        if data is not None and cfg.bc_balance > 0 and "phase" in data:
            self.state_weights = phase_weights(data["phase"], cfg.bc_balance)
        self.action_weights = None
        if data is not None:
            self.action_weights = check_action_weights(
                cfg.bc_action_weights, data["action"].shape[1]
            )
        self._handle = None
        self._losses: list[float] = []

    @property
    def steps(self) -> int:
        """PPO env steps of the stage so far."""
        return int(self.model.num_timesteps) - self.start

    def _on_training_start(self) -> None:
        policy = self.model.policy
        value = {id(p) for p in value_parameters(policy)}
        self._actor = [p for p in policy.parameters() if id(p) not in value]
        self._handle = policy.optimizer.register_step_pre_hook(self._pre_step)

    def _on_training_end(self) -> None:
        if self._handle is not None:
            self._handle.remove()
            self._handle = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("anchor/weight", bc_weight(self.cfg, self.steps))
        self.logger.record("anchor/critic_only", float(self.steps <= self.cfg.ppo_critic_steps))
        if self._losses:
            self.logger.record("anchor/bc_loss", float(np.mean(self._losses)))
            self._losses = []

    def bc_loss(self, data: dict, idx):
        """The cloning loss (weighted as the cloning's) of the policy mean on the states ``idx``
        of ``data``, and its unweighted mean squared error."""
        import torch

        policy = self.model.policy
        mean = policy.action_net(
            policy.mlp_extractor.forward_actor(policy.extract_features(batch_obs(data, idx)))
        )
        target = torch.as_tensor(data["action"][idx])
        sq = action_error(mean, target, self.cfg.bc_saturation, self.cfg.bc_grip_margin) ** 2
        per_state = torch.mean(sq * torch.as_tensor(self.action_weights), dim=1)
        if self.state_weights is not None:
            per_state = per_state * torch.as_tensor(self.state_weights[idx])
        return torch.mean(per_state), float(torch.mean(sq).detach())

    def _pre_step(self, optimizer, args, kwargs) -> None:
        import torch

        t = self.steps
        if t <= self.cfg.ppo_critic_steps:
            for p in self._actor:
                p.grad = None  # Adam leaves a parameter without a gradient alone
            return
        w, data = bc_weight(self.cfg, t), self.data
        if w <= 0 or data is None:
            return
        n = len(data["action"])
        idx = np.sort(self.rng.integers(0, n, min(self.cfg.ppo_bc_batch, n)))
        loss, plain = self.bc_loss(data, idx)
        params = [p for p in self._actor if p.requires_grad]
        grads = torch.autograd.grad(w * loss, params, allow_unused=True)
        for p, g in zip(params, grads):
            if g is not None:
                p.grad = g if p.grad is None else p.grad + g
        torch.nn.utils.clip_grad_norm_(self.model.policy.parameters(), self.model.max_grad_norm)
        self._losses.append(plain)
