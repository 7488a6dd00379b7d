"""Imitation: behaviour cloning of the teacher's labels, and fitting the value head alone.

:func:`behaviour_clone` fits the policy's mean action to the stored labels (mean squared
error, optionally weighted by teacher phase, by action and on the learner's wrong grip
decisions) and its value head to the discounted returns; DAgger (in
:mod:`craneassist.learning.pipeline`) calls it again on the growing data. :func:`fit_value`
refits the value head alone before PPO goes on from a checkpoint. Everything here works on
an SB3 ``PPO`` model and the arrays of :func:`craneassist.learning.demonstrations.stack`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig, check_action_weights
from craneassist.policies.network import reads_privileged
from craneassist.sim.observation import PRIVILEGED_KEY, privileged_inputs

#: index of the grip (open/close) in the 5 actions (tip velocity 3, rotate, grip)
GRIP = 4


def batch_obs(data: dict, idx, critic: bool = False) -> dict:
    """The observations of the stored states ``idx`` as torch tensors (camera back in [0, 1]);
    ``critic``: with an asymmetric critic's privileged inputs, from ``data["yaw_err"]``."""
    import torch

    obs = {"state": torch.as_tensor(data["state"][idx])}
    if "camera" in data:
        obs["camera"] = torch.as_tensor(data["camera"][idx], dtype=torch.float32) / 255.0
    if critic:
        if "yaw_err" not in data:
            raise InvalidInput("an asymmetric critic needs the states' yaw errors (yaw_err)")
        obs[PRIVILEGED_KEY] = torch.as_tensor(privileged_inputs(data["yaw_err"][idx]))
    return obs


def features(policy, data: dict, batch: int = 1024):
    """The policy's features (camera features and scaled scalars, and an asymmetric critic's
    privileged inputs) of every stored state, (n, F)."""
    import torch

    n = len(data["state"])
    critic = reads_privileged(policy)
    with torch.no_grad():
        return torch.cat(
            [
                policy.extract_features(batch_obs(data, np.arange(i, min(i + batch, n)), critic))
                for i in range(0, n, batch)
            ]
        )


def mean_actions(model, data: dict, batch: int = 1024) -> np.ndarray:
    """The policy's mean (deterministic) action for every stored state of ``data``, (n, 5)."""
    import torch

    from craneassist.policies.ppo import head_mean

    with torch.no_grad():
        return head_mean(model.policy, features(model.policy, data, batch)).numpy()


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


def action_error(mean, target, saturation: bool = False, grip_margin: float = 1.0):
    """``mean - target`` (torch tensors); with ``saturation``, 0 where the target lies on an
    action bound (>= 1 or <= -1) and the mean beyond it: the env clips the action there, so
    such a mean acts as the label does (a grip at 16 acts as one at 1). ``grip_margin`` m >= 1
    (with ``saturation``) moves a grip label on its bound to +-m: the mean must reach +-m (or
    beyond) to count as no error, so the fitted grip closes and opens at full speed where the
    teacher's does, not at part speed near a decision."""
    import torch

    if saturation and grip_margin != 1.0:
        grip = target[:, -1]
        target = torch.cat(
            [target[:, :-1], torch.where(grip.abs() >= 1.0, grip * grip_margin, grip)[:, None]],
            dim=1,
        )
    err = mean - target
    if not saturation:
        return err
    beyond = ((target >= 1.0) & (err > 0)) | ((target <= -1.0) & (err < 0))
    return torch.where(beyond, torch.zeros_like(err), err)


def fit_value(
    model,
    data: dict,
    held: dict,
    epochs: int,
    batch: int,
    lr: float,
    seed: int,
    log: Callable[[str], None] | None = None,
) -> tuple[float, float]:
    """Refit the value head alone (its own MLP and output layer; the shared camera features and
    the policy are untouched) to ``data["return"]``, keeping the epoch (0: the head as it was)
    that predicts the returns of the held-out episodes ``held`` best (mean squared error): the
    outcome of a grasp is close to a coin toss, so a head fitted to the seen episodes memorises
    them (0.63 of the variance explained on the fitted states, worse than before on new ones).
    Returns the held-out mean squared error before and after."""
    import torch

    policy = model.policy
    head = [policy.mlp_extractor.value_net, policy.value_net]
    params = [p for m in head for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=lr)

    def value(f):
        return policy.value_net(policy.mlp_extractor.forward_critic(f)).squeeze(-1)

    fit_f, held_f = features(policy, data), features(policy, held)  # fixed: computed once
    fit_r = torch.as_tensor(np.asarray(data["return"], dtype=np.float32))
    held_r = np.asarray(held["return"], dtype=np.float64)

    def held_error() -> tuple[float, float]:  # mean squared error, explained variance
        with torch.no_grad():
            v = value(held_f).numpy()
        explained = 1.0 - np.var(held_r - v) / max(np.var(held_r), 1e-12)
        return float(np.mean((held_r - v) ** 2)), float(explained)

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
        log(
            f"value warm-up on {n} states, {len(held_r)} held out: their mean squared error "
            f"{before[0]:.3f} -> {best[0]:.3f}, "
            f"explained variance {before[1]:.3f} -> {best[1]:.3f} "
            f"(epoch {best_epoch} of {epochs})"
        )
    return before[0], best[0]


def behaviour_clone(
    model,
    data: dict,
    epochs: int,
    batch: int,
    lr: float,
    value_weight: float,
    seed: int,
    log: Callable[[str], None] | None = None,
    yaw_weight: float = 0.0,
    balance: float = 0.0,
    action_weights=None,
    hard_weight: float = 0.0,
    saturation: bool = False,
    grip_margin: float = 1.0,
) -> list[float]:
    """Fit the policy mean to the teacher's actions and the value to the returns; returns the
    imitation loss per epoch (unweighted mean squared error).

    ``yaw_weight`` > 0 (with a camera and ``data["yaw_err"]``) adds an auxiliary regression of
    (sin 2e, cos 2e) of the yaw error e [rad] from the camera features by a linear probe used
    only here: it makes the convolutions read the logs' orientation, which the rotator command
    needs and which the action loss alone taught poorly. ``balance`` > 0 (with
    ``data["phase"]``) weights states by :func:`phase_weights`; ``action_weights`` (5 numbers,
    mean taken as the scale) weights the actions' squared errors. ``hard_weight`` > 0 weights
    (1 + hard_weight) times the states where the model's grip, before this fit, has the other
    sign than the label (see :func:`grip_disagreement`). ``saturation`` (see
    :func:`action_error`) forgives a mean beyond a label that lies on the action bound, and
    ``grip_margin`` asks a grip on its bound to reach +-margin; the imitation loss returned is
    then that error's.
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
        probe = torch.nn.Linear(int(extractor.actor_dim - data["state"].shape[1]), 2)
        params += list(probe.parameters())
        yaw_target = privileged_inputs(data["yaw_err"])  # (sin 2e, cos 2e), as the critic's
    weights = phase_weights(data["phase"], balance) if balance > 0 and "phase" in data else None
    if hard_weight > 0:
        wrong = grip_disagreement(model, data)
        w = (np.ones(n, np.float32) if weights is None else weights) * (
            1.0 + float(hard_weight) * wrong
        )
        weights = (w / w.mean()).astype(np.float32)
        if log:
            log(
                f"hard states: {int(wrong.sum())} of {n} with the grip's sign wrong, "
                f"weighted {1 + hard_weight:g}x"
            )
    aw = None
    if action_weights is not None:
        aw = torch.as_tensor(check_action_weights(action_weights, data["action"].shape[1]))
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(seed)
    critic = reads_privileged(policy)
    losses = []
    for ep in range(epochs):
        order = rng.permutation(n)
        tot, cnt = 0.0, 0
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            obs = batch_obs(data, idx, critic)
            target = torch.as_tensor(data["action"][idx])
            ret = torch.as_tensor(data["return"][idx])
            feats = policy.extract_features(obs)
            latent_pi, latent_vf = policy.mlp_extractor(feats)
            mean = policy.action_net(latent_pi)
            value = policy.value_net(latent_vf).squeeze(-1)
            sq = action_error(mean, target, saturation, grip_margin) ** 2
            imit = torch.mean(sq)
            per_state = torch.mean(sq if aw is None else sq * aw, dim=1)
            if weights is None:
                fit = torch.mean(per_state)
            else:
                fit = torch.mean(per_state * torch.as_tensor(weights[idx]))
            loss = fit + value_weight * torch.mean((value - ret) ** 2) / (1.0 + ret.abs().mean())
            if use_yaw:
                cam_features = feats[:, : probe.in_features]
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


def clone_with(
    model,
    data: dict,
    cfg: TrainConfig,
    seed: int,
    epochs: int,
    log: Callable[[str], None] | None = None,
) -> list[float]:
    """:func:`behaviour_clone` with the run's cloning settings (``bc_*``), then the action
    noise and learning rate PPO goes on with (:func:`after_cloning`)."""
    losses = behaviour_clone(
        model,
        data,
        epochs,
        cfg.bc_batch,
        cfg.bc_lr,
        cfg.bc_value_weight,
        seed,
        log,
        cfg.bc_yaw_weight,
        cfg.bc_balance,
        cfg.bc_action_weights,
        cfg.bc_hard_weight,
        cfg.bc_saturation,
        cfg.bc_grip_margin,
    )
    after_cloning(model, cfg)
    return losses


def after_cloning(model, cfg: TrainConfig) -> None:
    """Small action noise (``post_bc_log_std``) and a small learning rate
    (``post_bc_learning_rate``) for PPO after cloning; saved with every cloned checkpoint, so
    ``--resume`` from one fine-tunes gently too."""
    import torch

    with torch.no_grad():
        model.policy.log_std.fill_(cfg.post_bc_log_std)
    model.learning_rate = cfg.post_bc_learning_rate
    model._setup_lr_schedule()
