"""Behaviour cloning, DAgger's refits and value fitting: the losses and what they fit."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from learning_helpers import cli_args, new_model  # noqa: E402

from craneassist.learning.checkpoint import save_checkpoint  # noqa: E402
from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.config import TrainConfig, apply_overrides, env_config  # noqa: E402
from craneassist.learning.demonstrations import rollouts, stack  # noqa: E402
from craneassist.learning.imitation import (  # noqa: E402
    batch_obs,
    behaviour_clone,
    fit_value,
    grip_disagreement,
    imitation_loss,
)
from craneassist.policies.network import NetworkConfig  # noqa: E402
from craneassist.policies.ppo import read_layout  # noqa: E402


def test_network_matches_the_paper():
    import torch

    model, _ = new_model()
    ex = model.policy.features_extractor
    convs = [m for m in ex.cnn if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (2, 8, (8, 8), (4, 4)),
        (8, 8, (4, 4), (2, 2)),
        (8, 8, (3, 3), (1, 1)),
    ]
    # 64 x 64 -> 15 -> 6 -> 4: 8 * 4 * 4 = 128 flat features -> 64
    lin = ex.linear[0]
    assert (lin.in_features, lin.out_features) == (128, 64)
    assert ex.features_dim == 64 + 16
    pi = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    vf = [m for m in model.policy.mlp_extractor.value_net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in pi] == [(80, 64), (64, 64)]
    assert [(m.in_features, m.out_features) for m in vf] == [(80, 64), (64, 64)]
    assert all(isinstance(m, torch.nn.Tanh) for m in model.policy.mlp_extractor.policy_net[1::2])
    n = sum(p.numel() for p in model.policy.parameters())
    conv = (2 * 64 + 1) * 8 + (8 * 16 + 1) * 8 + (8 * 9 + 1) * 8
    expected = conv + 129 * 64 + 2 * (81 * 64 + 65 * 64) + 65 * 5 + 65 + 5
    assert n == expected and 25_000 < n < 35_000
    assert NetworkConfig().conv_strides == (4, 2, 1)


def test_behaviour_cloning_lowers_the_imitation_loss():
    model, cfg = new_model()
    eps = rollouts(env_config(cfg), [1, 2], 0.0, 0.99, workers=1)
    data = stack(eps)
    assert data["camera"].dtype == np.uint8 and len(data["state"]) == len(data["action"]) > 50
    before = imitation_loss(model, data)
    losses = behaviour_clone(model, data, epochs=40, batch=64, lr=1e-3, value_weight=0.5, seed=0)
    after = imitation_loss(model, data)
    assert after < 0.5 * before and after < 3 * min(losses)
    assert np.all(np.diff(losses[-4:]) < 0.02)  # settled, not oscillating upwards


def test_value_warm_up_fits_the_returns_and_leaves_the_policy_alone():
    import torch

    model, cfg = new_model()
    eps = rollouts(env_config(cfg), [1, 2, 3, 4, 5], 0.0, 0.999, workers=1)
    data, held = stack(eps[1:]), stack(eps[:1])
    obs = batch_obs(data, np.arange(0, len(data["state"]), 7))
    with torch.no_grad():
        mean_before = model.policy.get_distribution(obs).distribution.mean.clone()
    feats_before = [p.detach().clone() for p in model.policy.features_extractor.parameters()]
    before, after = fit_value(model, data, held, epochs=60, batch=64, lr=3e-3, seed=0)
    assert after < 0.2 * before, (before, after)  # on the episode it did not see
    # and a fit that cannot help is not kept: a head fitted to other returns keeps its weights
    state = {k: v.clone() for k, v in model.policy.value_net.state_dict().items()}
    wrong = {**data, "return": -data["return"]}
    b2, a2 = fit_value(model, wrong, held, epochs=5, batch=64, lr=3e-3, seed=0)
    assert a2 == b2 and all(
        torch.equal(v, model.policy.value_net.state_dict()[k]) for k, v in state.items()
    )
    with torch.no_grad():
        mean_after = model.policy.get_distribution(obs).distribution.mean
    assert torch.equal(mean_before, mean_after)  # the policy's actions are exactly as they were
    for a, b in zip(feats_before, model.policy.features_extractor.parameters()):
        assert torch.equal(a, b)


def test_hard_weight_fits_the_states_whose_grip_the_model_gets_wrong():
    eps = rollouts(env_config(TrainConfig(pile_library="eval")), [3], 0.0, 0.99, workers=1)
    data = stack(eps)
    model, _ = new_model()
    behaviour_clone(model, data, epochs=2, batch=64, lr=1e-3, value_weight=0.0, seed=0)
    wrong = grip_disagreement(model, data)
    # the law: 1 exactly where the model's grip and the label's lie on opposite sides of 0
    from craneassist.learning.imitation import mean_actions

    pred = mean_actions(model, data)[:, -1]
    assert np.array_equal(wrong == 1.0, (pred > 0) != (data["action"][:, -1] > 0))
    assert 0 < wrong.sum() < len(wrong)  # a short fit leaves some grip decisions wrong
    state = {k: v.clone() for k, v in model.policy.state_dict().items()}

    def still_wrong(hard):
        model.policy.load_state_dict(state)
        behaviour_clone(
            model, data, epochs=3, batch=64, lr=1e-3, value_weight=0.0, seed=1, hard_weight=hard
        )
        return float(np.sum(grip_disagreement(model, data) * wrong))

    # weighting those states 20x puts more of them right than the unweighted fit does
    assert still_wrong(20.0) < still_wrong(0.0)
    with pytest.raises(ValueError, match="bc_hard_weight must be a finite number >= 0"):
        main(["--out", "/nonexistent/x", "--bc-demos", "1", "--set", "bc_hard_weight=-1"])


def test_action_weights_steer_what_cloning_fits():
    eps = rollouts(env_config(TrainConfig(pile_library="eval")), [3], 0.0, 0.99, workers=1)
    data = stack(eps)

    def grip_error(weights):
        model, _ = new_model()
        behaviour_clone(
            model,
            data,
            epochs=8,
            batch=64,
            lr=1e-3,
            value_weight=0.0,
            seed=0,
            action_weights=weights,
        )
        import torch

        with torch.no_grad():
            pol = model.policy
            latent, _ = pol.mlp_extractor(
                pol.extract_features(batch_obs(data, np.arange(len(data["action"]))))
            )
            mean = pol.action_net(latent).numpy()
        return float(np.mean((mean - data["action"]) ** 2, axis=0)[4])

    # all the weight on the grip fits the grip better than spreading it over the 5 actions
    assert grip_error((0, 0, 0, 0, 1)) < grip_error(None)
    for bad in ((1, 1, 1), (1, 1, 1, float("nan"), 1), (0, 0, 0, 0, 0), (1, 1, 1, -1, 1)):
        with pytest.raises(ValueError, match="bc_action_weights must be 5 finite numbers"):
            grip_error(bad)
    with pytest.raises(ValueError, match="a list is needed"):
        apply_overrides(TrainConfig(), ["bc_action_weights=2"])
    # refused before any demonstration is collected
    with pytest.raises(ValueError, match="bc_action_weights must be"):
        main(["--out", "/nonexistent/x", "--bc-demos", "1", "--set", "bc_action_weights=[1,2]"])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-20, 20), st.sampled_from([-1.0, -0.5, 0.0, 0.3, 1.0])),
        min_size=1,
        max_size=30,
    )
)
def test_saturated_error_forgives_only_a_mean_beyond_a_bound_label(pairs):
    import torch

    from craneassist.learning.imitation import action_error

    mean = torch.tensor([m for m, _ in pairs], dtype=torch.float64)
    target = torch.tensor([t for _, t in pairs], dtype=torch.float64)
    plain, sat = action_error(mean, target), action_error(mean, target, saturation=True)
    assert torch.equal(plain, mean - target)
    beyond = ((target == 1.0) & (mean > 1.0)) | ((target == -1.0) & (mean < -1.0))
    assert torch.equal(sat[beyond], torch.zeros_like(sat[beyond]))
    assert torch.equal(sat[~beyond], plain[~beyond])
    # what the env does with the action (clip to [-1, 1]) is the label wherever it is forgiven
    assert torch.equal(torch.clamp(mean, -1, 1)[beyond], target[beyond])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-20, 20),
            st.sampled_from([-1.0, -0.5, 0.0, 0.3, 1.0]),
            st.floats(-3, 3),
            st.sampled_from([-1.0, 0.2, 1.0]),
        ),
        min_size=1,
        max_size=30,
    ),
    st.floats(1.0, 20.0),
)
def test_a_grip_margin_asks_a_bound_grip_label_for_a_mean_beyond_the_margin(rows, margin):
    import torch

    from craneassist.learning.imitation import action_error

    # two action columns: another action, then the grip (the last)
    mean = torch.tensor([[m2, m] for m, _, m2, _ in rows], dtype=torch.float64)
    target = torch.tensor([[t2, t] for _, t, _, t2 in rows], dtype=torch.float64)
    err = action_error(mean, target, saturation=True, grip_margin=margin)
    sat = action_error(mean, target, saturation=True)
    # the other action is unchanged by the margin
    assert torch.equal(err[:, 0], sat[:, 0])
    grip, label = mean[:, 1], target[:, 1]
    on_bound = label.abs() == 1.0
    # a grip label inside the bounds is fitted as before
    assert torch.equal(err[~on_bound, 1], sat[~on_bound, 1])
    # on the bound: no error exactly where the mean reaches +-margin on the label's side
    goal = label * margin
    reached = on_bound & (((label > 0) & (grip >= goal)) | ((label < 0) & (grip <= goal)))
    assert torch.all(err[reached, 1] == 0)
    short = on_bound & ~reached
    assert torch.allclose(err[short, 1], grip[short] - goal[short])
    assert torch.all(err[short, 1].abs() >= sat[short, 1].abs())
    # the env's clip of a forgiven mean is the label
    assert torch.equal(torch.clamp(grip[reached], -1, 1), label[reached])


def test_a_grip_margin_fits_a_grip_that_closes_and_opens_at_full_speed():
    from craneassist.learning.imitation import GRIP, mean_actions

    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3, 4], 0.0, 0.99, workers=1))
    bound = np.abs(data["action"][:, GRIP]) >= 1.0

    def fit(margin):
        model, _ = new_model(cfg)
        behaviour_clone(
            model,
            data,
            epochs=30,
            batch=64,
            lr=1e-3,
            value_weight=0.0,
            seed=0,
            saturation=True,
            grip_margin=margin,
        )
        return mean_actions(model, data)[:, GRIP]

    plain, firm = fit(1.0), fit(3.0)
    label = data["action"][bound, GRIP]
    out = lambda grip: label * grip[bound]  # noqa: E731  # how far out on the label's side
    # without the margin the fitted grip stays near the bound; with it, it goes on towards +-3
    assert np.mean(out(plain) >= 2.0) < 0.1 and np.mean(out(firm) >= 2.0) > 0.3
    assert np.median(out(firm)) > np.median(out(plain)) + 0.2
    # and it still decides as the labels do on most of those states
    assert np.mean(np.sign(firm[bound]) == label) > 0.85
    with pytest.raises(ValueError, match="bc_grip_margin .* needs bc_saturation"):
        TrainConfig(bc_grip_margin=2.0)
    with pytest.raises(ValueError, match="bc_grip_margin must be a number in"):
        TrainConfig(bc_grip_margin=0.5, bc_saturation=True)


def test_saturation_keeps_the_grip_gain_of_the_network_a_fit_starts_from(tmp_path):
    from stable_baselines3 import PPO

    from craneassist.learning.demonstrations import save_demonstrations
    from craneassist.learning.imitation import GRIP, mean_actions
    from craneassist.policies.ppo import require_layout

    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3, 4], 0.0, 0.99, workers=1))
    model, _ = new_model(cfg)
    behaviour_clone(model, data, epochs=30, batch=64, lr=1e-3, value_weight=0.0, seed=0)
    a = save_checkpoint(model, tmp_path / "a.zip", cfg)
    assert main(["--grip-gain", str(a), "16", "--out", str(tmp_path / "g.zip")]) == 0
    scaled = PPO.load(tmp_path / "g.zip").policy.state_dict()
    grip0 = mean_actions(PPO.load(tmp_path / "g.zip"), data)[:, GRIP]

    def refit(saturation):
        model.policy.load_state_dict(scaled)
        behaviour_clone(
            model,
            data,
            epochs=3,
            batch=64,
            lr=1e-3,
            value_weight=0.0,
            seed=1,
            saturation=saturation,
        )
        return mean_actions(model, data)[:, GRIP]

    sharp0 = np.mean(np.abs(grip0) >= 1)
    kept, plain = refit(True), refit(False)
    # the plain fit pulls the x16 grip back toward the labels' +-1; the saturated one keeps it
    assert sharp0 > 0.9 and np.mean(np.abs(kept) >= 1) > 0.9 * sharp0
    assert np.median(np.abs(plain)) < 0.5 * np.median(np.abs(kept))
    assert (
        np.mean(np.sign(kept) == data["action"][:, GRIP])
        >= np.mean(np.sign(grip0) == data["action"][:, GRIP]) - 0.02
    )
    # a run started from the scaled network records the gain it started from
    save_demonstrations(tmp_path / "d.npz", data, 100)
    out = tmp_path / "run"
    assert (
        main(
            cli_args(
                "--out",
                str(out),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                f"init_from={tmp_path / 'g.zip'}",
                "--set",
                "bc_saturation=true",
                "--set",
                "bc_epochs=1",
                "--set",
                "eval_episodes=1",
                skip=("bc_epochs", "eval_episodes"),
            )
        )
        == 0
    )
    assert require_layout(out / "bc.zip")["init_grip_gain"] == 16.0
    # best.zip is that stage's checkpoint with its record: the gain and the teacher too
    best = require_layout(out / "best.zip")
    assert (
        best["init_grip_gain"] == 16.0
        and best["teacher"] == require_layout(out / "bc.zip")["teacher"]
    )
    assert best["stage"] == "bc" and 0.0 <= best["success"] <= 1.0
    assert (
        PPO.load(out / "best.zip")
        .policy.state_dict()["action_net.weight"]
        .equal(PPO.load(out / "bc.zip").policy.state_dict()["action_net.weight"])
    )
    # and so does a run started from that one's checkpoint; scaling it again multiplies the gain
    out2 = tmp_path / "run2"
    assert (
        main(
            cli_args(
                "--out",
                str(out2),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                f"init_from={out / 'bc.zip'}",
                "--set",
                "bc_saturation=true",
                "--set",
                "bc_epochs=1",
                "--set",
                "eval_episodes=1",
                skip=("bc_epochs", "eval_episodes"),
            )
        )
        == 0
    )
    assert require_layout(out2 / "bc.zip")["init_grip_gain"] == 16.0
    assert main(["--grip-gain", str(out2 / "bc.zip"), "2", "--out", str(tmp_path / "g2.zip")]) == 0
    assert read_layout(tmp_path / "g2.zip")["grip_gain"] == 32.0
