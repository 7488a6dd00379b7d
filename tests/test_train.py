"""The learned agent's network, cloning, training, resuming and checkpoint checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("stable_baselines3")

from craneassist.policies import load  # noqa: E402
from craneassist.policies.network import NetworkConfig  # noqa: E402
from craneassist.policies.ppo import PPOPolicy, read_layout, shipped_checkpoint  # noqa: E402
from craneassist.policies.servo import PHASES  # noqa: E402
from craneassist.policies.train import (  # noqa: E402
    TrainConfig,
    _batch_obs,
    apply_overrides,
    behaviour_clone,
    build_model,
    chained_evals,
    env_config,
    first_reaching,
    fit_value,
    grip_disagreement,
    grip_gain,
    imitation_loss,
    load_demonstrations,
    main,
    make_expert,
    read_evals,
    relabel,
    rollouts,
    save_checkpoint,
    stack,
)
from craneassist.sim.env import make_env  # noqa: E402

TINY = [
    "bc_epochs=3", "eval_episodes=1", "dagger_episodes=1", "ppo.n_envs=2", "ppo.n_steps=250",
    "ppo.batch_size=250", "curriculum.eval_every=500", "curriculum.eval_episodes=1",
    "difficulty=0.0", "ppo_evals=1", "workers=1", "pile_library=eval",
]


def _cli(*args, skip: tuple[str, ...] = ()) -> list[str]:
    """``craneassist train`` arguments: ``args`` then every TINY setting not starting with ``skip``."""
    return [*args, *[x for kv in TINY if not kv.startswith(skip) for x in ("--set", kv)]]


def _model(cfg=None):
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = cfg or TrainConfig(pile_library="eval")
    return build_model(cfg, DummyVecEnv([lambda: make_env(env_config(cfg))])), cfg


def test_network_matches_the_paper():
    import torch

    model, _ = _model()
    ex = model.policy.features_extractor
    convs = [m for m in ex.cnn if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (2, 8, (8, 8), (4, 4)), (8, 8, (4, 4), (2, 2)), (8, 8, (3, 3), (1, 1))]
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
    model, cfg = _model()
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

    model, cfg = _model()
    eps = rollouts(env_config(cfg), [1, 2, 3, 4, 5], 0.0, 0.999, workers=1)
    data, held = stack(eps[1:]), stack(eps[:1])
    obs = _batch_obs(data, np.arange(0, len(data["state"]), 7))
    with torch.no_grad():
        mean_before = model.policy.get_distribution(obs).distribution.mean.clone()
    feats_before = [p.detach().clone() for p in model.policy.features_extractor.parameters()]
    before, after = fit_value(model, data, held, epochs=60, batch=64, lr=3e-3, seed=0)
    assert after < 0.2 * before, (before, after)  # on the episode it did not see
    # and a fit that cannot help is not kept: a head fitted to other returns keeps its weights
    state = {k: v.clone() for k, v in model.policy.value_net.state_dict().items()}
    wrong = {**data, "return": -data["return"]}
    b2, a2 = fit_value(model, wrong, held, epochs=5, batch=64, lr=3e-3, seed=0)
    assert a2 == b2 and all(torch.equal(v, model.policy.value_net.state_dict()[k]) for k, v in state.items())
    with torch.no_grad():
        mean_after = model.policy.get_distribution(obs).distribution.mean
    assert torch.equal(mean_before, mean_after)  # the policy's actions are exactly as they were
    for a, b in zip(feats_before, model.policy.features_extractor.parameters()):
        assert torch.equal(a, b)


def test_hard_weight_fits_the_states_whose_grip_the_model_gets_wrong():
    eps = rollouts(env_config(TrainConfig(pile_library="eval")), [3], 0.0, 0.99, workers=1)
    data = stack(eps)
    model, _ = _model()
    behaviour_clone(model, data, epochs=2, batch=64, lr=1e-3, value_weight=0.0, seed=0)
    wrong = grip_disagreement(model, data)
    # the law: 1 exactly where the model's grip and the label's lie on opposite sides of 0
    from craneassist.policies.train import mean_actions

    pred = mean_actions(model, data)[:, -1]
    assert np.array_equal(wrong == 1.0, (pred > 0) != (data["action"][:, -1] > 0))
    assert 0 < wrong.sum() < len(wrong)  # a short fit leaves some grip decisions wrong
    state = {k: v.clone() for k, v in model.policy.state_dict().items()}

    def still_wrong(hard):
        model.policy.load_state_dict(state)
        behaviour_clone(model, data, epochs=3, batch=64, lr=1e-3, value_weight=0.0, seed=1, hard_weight=hard)
        return float(np.sum(grip_disagreement(model, data) * wrong))

    # weighting those states 20x puts more of them right than the unweighted fit does
    assert still_wrong(20.0) < still_wrong(0.0)
    with pytest.raises(ValueError, match="bc_hard_weight must be a finite number >= 0"):
        main(["--out", "/nonexistent/x", "--bc-demos", "1", "--set", "bc_hard_weight=-1"])


def test_action_weights_steer_what_cloning_fits():
    eps = rollouts(env_config(TrainConfig(pile_library="eval")), [3], 0.0, 0.99, workers=1)
    data = stack(eps)

    def grip_error(weights):
        model, _ = _model()
        behaviour_clone(model, data, epochs=8, batch=64, lr=1e-3, value_weight=0.0, seed=0,
                        action_weights=weights)
        import torch

        with torch.no_grad():
            pol = model.policy
            latent, _ = pol.mlp_extractor(pol.extract_features(_batch_obs(data, np.arange(len(data["action"])))))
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


def test_servo_labels_can_be_redone_from_the_stored_data():
    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3], 1.0, 0.99, 1, expert="servo"))
    assert data["yaw_err"].shape == (len(data["action"]),)
    labels = data["action"].copy()
    assert relabel(data, "servo", env_config(cfg).tip_speed) == 0  # the same law, the same labels
    np.testing.assert_allclose(data["action"], labels, atol=1e-6)
    data["action"][::2] = 0.0  # stale labels (an earlier teacher) are all redone
    changed = relabel(data, "servo", env_config(cfg).tip_speed)
    assert changed == int(np.sum(np.any(labels[::2] != 0.0, axis=1)))
    np.testing.assert_allclose(data["action"], labels, atol=1e-6)
    assert relabel(data, "scripted", 4.0) == 0  # a teacher with memory cannot relabel
    with pytest.raises(ValueError, match="servo"):
        make_expert("servoo")


def test_a_teacher_config_relabels_the_same_states():
    eps = rollouts(env_config(TrainConfig(pile_library="eval")), [5], 1.0, 0.99, workers=1)
    data = stack(eps)
    data["yaw_err"] = data["yaw_err"] + 0.5  # the same states with the grapple misaligned
    relabel(data, "servo", 4.0)
    base, base_phase = data["action"].copy(), data["phase"].copy()
    wide = '{"yaw_tolerance": 3.0, "yaw_tolerance_low": 3.0}'  # descend whatever the yaw error
    relabel(data, "servo", 4.0, wide)
    # the same states, another law: where the default teacher hovers to turn first, the
    # looser one already goes down
    descend = PHASES.index("descend")
    assert np.sum(data["phase"] == descend) > np.sum(base_phase == descend)
    went_down = data["phase"] != base_phase
    assert np.all(data["action"][went_down, 2] < base[went_down, 2])
    assert make_expert("servo", wide).config.yaw_tolerance == 3.0
    with pytest.raises(ValueError, match="ServoConfig field"):
        make_expert("servo", '{"yaw_tolerence": 0.3}')
    with pytest.raises(ValueError, match="for the servo expert"):
        make_expert("scripted", wide)
    with pytest.raises(ValueError, match="JSON object"):
        apply_overrides(TrainConfig(), ["expert_config={yaw"]) and make_expert("servo", "{yaw")


def test_learning_efficiency_is_the_first_evaluation_at_each_level(tmp_path, capsys):
    evals = [{"stage": "bc", "env_steps": 100, "wall_s": 60.0, "success": 0.55},
             {"stage": "dagger 1", "env_steps": 200, "wall_s": 120.0, "success": 0.45},
             {"stage": "dagger 2", "env_steps": 300, "wall_s": 180.0, "success": 0.85}]
    hits = first_reaching(evals)
    assert hits[0.5]["env_steps"] == 100 and hits[0.8]["stage"] == "dagger 2" and hits[0.9] is None
    import json

    (tmp_path / "evals.jsonl").write_text("\n".join(json.dumps(e) for e in evals))
    assert main(["--report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "85.0%" in out and "not reached" in out and "300 steps" in out
    with pytest.raises(ValueError, match="evals.jsonl"):
        main(["--report", str(tmp_path / "nope")])


def test_a_resumed_run_is_reported_counting_on_from_the_run_it_resumed(tmp_path, capsys):
    import json

    first, second = tmp_path / "a", tmp_path / "b"
    for d, evals in ((first, [{"stage": "ppo 100", "env_steps": 100, "wall_s": 50.0, "success": 0.0},
                              {"stage": "final", "env_steps": 120, "wall_s": 60.0, "success": 0.1}]),
                     (second, [{"stage": "ppo 200", "env_steps": 80, "wall_s": 40.0, "success": 0.6}])):
        d.mkdir()
        (d / "evals.jsonl").write_text("\n".join(json.dumps(e) for e in evals))
    chain = chained_evals([first, second])
    assert [e["env_steps"] for e in chain] == [100, 120, 200]
    assert chain[-1]["wall_s"] == 100.0 and chain[-1]["stage"] == "ppo 200"
    assert main(["--report", f"{first}+{second}"]) == 0
    assert "200 steps, 2 min (ppo 200)" in capsys.readouterr().out


def test_overrides_are_typed_and_checked():
    cfg = apply_overrides(TrainConfig(), ["ppo.learning_rate=1e-4", "bc_demos=5", "obs_variant=-depth"])
    assert cfg.ppo.learning_rate == 1e-4 and cfg.bc_demos == 5 and cfg.obs_variant == "-depth"
    with pytest.raises(ValueError, match="unknown setting"):
        apply_overrides(TrainConfig(), ["ppo.learnig_rate=1"])
    with pytest.raises(ValueError, match="bad value"):
        apply_overrides(TrainConfig(), ["bc_demos=many"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        apply_overrides(TrainConfig(), ["bc_demos"])
    # an optional setting can be set and unset again; a required one cannot be null
    cfg = apply_overrides(TrainConfig(), ["resume_log_std=-3"])
    assert cfg.resume_log_std == -3.0
    assert apply_overrides(cfg, ["resume_log_std=null"]).resume_log_std is None
    # an optional setting whose default is set (the training piles) can be unset too: fresh piles
    assert TrainConfig().pile_library is not None
    assert apply_overrides(TrainConfig(), ["pile_library=null"]).pile_library is None
    assert apply_overrides(TrainConfig(), ["pile_library=runs/x.npz"]).pile_library == "runs/x.npz"
    with pytest.raises(ValueError, match="bad value for bc_demos"):
        apply_overrides(TrainConfig(), ["bc_demos=null"])
    with pytest.raises(ValueError, match="bad value for bc_lr"):
        apply_overrides(TrainConfig(), ["bc_lr=null"])
    # a switch takes a yes or a no; a misspelt one is refused, not read as "off"
    assert apply_overrides(TrainConfig(), ["bc_saturation=True"]).bc_saturation is True
    assert apply_overrides(TrainConfig(bc_saturation=True), ["bc_saturation=no"]).bc_saturation is False
    for bad in ("ture", "on?", "", "2"):
        with pytest.raises(ValueError, match="bad value for bc_saturation"):
            apply_overrides(TrainConfig(), [f"bc_saturation={bad}"])


def test_short_training_run_and_resume(tmp_path):
    out = tmp_path / "run"
    assert main(_cli("--out", str(out), "--bc-demos", "2", "--ppo-steps", "500")) == 0
    for name in ("bc.zip", "best.zip", "last.zip", "evals.jsonl", "training.png", "config.json"):
        assert (out / name).exists(), name
    lay = read_layout(out / "last.zip")
    assert lay["channels"] == ["depth", "grey"] and lay["state"] == 16
    from stable_baselines3 import PPO

    steps = PPO.load(out / "last.zip").num_timesteps
    assert steps >= 500
    # refused settings: (message, resumed?, setting)
    for match, resumed, kv in (
        ("resume_log_std must be a number", True, "resume_log_std=7"),
        ("applies to --resume", False, "resume_log_std=-3"),
        ("resume_learning_rate must be a number", True, "resume_learning_rate=0"),
        ("applies to --resume", False, "resume_learning_rate=1e-5"),
        ("resume_value_warmup applies to --resume", False, "resume_value_warmup=5"),
        ("resume_value_warmup must be a whole number >= 0", True, "resume_value_warmup=-1"),
        ("ppo.target_kl must be a positive number", True, "ppo.target_kl=0"),
    ):
        where = ["--out", str(out), "--resume", str(out / "last.zip")] if resumed else ["--out", str(tmp_path / "other")]
        with pytest.raises(ValueError, match=match):
            main(_cli(*where, "--ppo-steps", "500", "--set", kv))
    n_evals = len((out / "evals.jsonl").read_text().splitlines())
    # the resumed run takes its rollout size and learning rate from the config, not the checkpoint
    assert main(_cli("--out", str(out), "--ppo-steps", "500", "--resume", str(out / "last.zip"),
                     "--set", "resume_log_std=-3", "--set", "ppo.n_steps=125",
                     "--set", "resume_learning_rate=2e-5", "--set", "ppo.gamma=0.999",
                     "--set", "ppo.gae_lambda=0.98", "--set", "resume_value_warmup=1",
                     "--set", "resume_value_epochs=2", "--set", "ppo.target_kl=0.05",
                     skip=("ppo.n_steps",))) == 0
    assert "value warm-up on" in (out / "train.log").read_text()
    # ppo_evals=1: one stage evaluation of the resumed 500 steps (+ "final"), not one at every
    # step until the step count passes the checkpoint's
    new = [json.loads(x)["stage"] for x in (out / "evals.jsonl").read_text().splitlines()[n_evals:]]
    assert sorted(new) == ["final", f"ppo {steps + 500}"], new
    # the stage keeps its own checkpoint, named in its evaluation line
    line = [json.loads(x) for x in (out / "evals.jsonl").read_text().splitlines()[n_evals:]
            if json.loads(x)["stage"] != "final"][0]
    stage_ckpt = out / line["checkpoint"]
    assert stage_ckpt.name.startswith("ppo_") and PPO.load(stage_ckpt).num_timesteps >= steps + 500
    resumed = PPO.load(out / "last.zip")
    assert resumed.num_timesteps >= steps + 500
    assert resumed.n_steps == 125 and resumed.batch_size == 250 and resumed.learning_rate == 2e-5
    assert resumed.gamma == 0.999 and resumed.gae_lambda == 0.98 and resumed.target_kl == 0.05
    assert resumed.rollout_buffer.gamma == 0.999  # the advantages use it, not the checkpoint's 0.99
    # the action noise was set to exp(-3) before PPO went on (an update moves it by ~ lr only)
    assert np.allclose(resumed.policy.log_std.detach().numpy(), -3.0, atol=0.05)
    pol = load(out / "best.zip")
    env = make_env(env_config(TrainConfig(pile_library="eval")))
    obs, info = env.reset(seed=0)
    a1, a2 = pol.act(obs), pol.act(obs)
    assert a1 == a2
    env.close()


def test_dagger_keeps_its_data_and_can_start_from_a_checkpoint(tmp_path):
    import torch
    from stable_baselines3 import PPO

    out = tmp_path / "run"
    assert main(_cli("--out", str(out), "--bc-demos", "2", "--set", "dagger=1")) == 0
    demos, steps = load_demonstrations(out / "demonstrations.npz")
    bc, dagger = read_evals(out)
    # the saved data are the aggregate: the expert's demos and the DAgger round's states
    assert steps == dagger["env_steps"]
    assert len(demos["action"]) > dagger["env_steps"] - bc["env_steps"]  # more than the round
    assert len(demos["action"]) == len(demos["state"]) == len(demos["camera"])
    # each cloned checkpoint names its teacher and stage
    from craneassist.policies.ppo import require_layout

    assert require_layout(out / "dagger_1.zip")["stage"] == f"dagger 1 ({tmp_path.name}/run)"
    assert require_layout(out / "bc.zip")["teacher"] == require_layout(out / "dagger_1.zip")["teacher"] == "servo"
    # starting from dagger_1.zip with no cloning epochs keeps its weights exactly
    out2 = tmp_path / "again"
    args2 = _cli("--out", str(out2), "--set", f"bc_data={out / 'demonstrations.npz'}",
                 "--set", f"init_from={out / 'dagger_1.zip'}", "--set", "bc_epochs=0",
                 skip=("bc_epochs",))
    assert main(args2) == 0
    a = PPO.load(out / "dagger_1.zip").policy.state_dict()
    b = PPO.load(out2 / "bc.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    again, _ = load_demonstrations(out2 / "demonstrations.npz")
    assert len(again["action"]) == len(demos["action"])  # a copy of what it cloned from
    with pytest.raises(ValueError, match="this run's own demonstrations.npz"):
        main(["--out", str(out2), "--set", f"bc_data={out2 / 'demonstrations.npz'}", "--set", "dagger=1"])
    model, cfg = _model(TrainConfig(pile_library="eval", obs_variant="-grey"))
    other = save_checkpoint(model, tmp_path / "nogrey.zip", cfg)
    with pytest.raises(ValueError, match="trained on observations"):
        main(_cli("--out", str(tmp_path / "bad"), "--bc-demos", "1", "--set", f"init_from={other}"))


def test_checkpoint_of_another_layout_is_refused(tmp_path):
    model, cfg = _model(TrainConfig(pile_library="eval", obs_variant="-depth"))
    path = save_checkpoint(model, tmp_path / "nodepth.zip", cfg)
    with pytest.raises(ValueError, match="trained on observations"):
        PPOPolicy.from_checkpoint(path)
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a craneassist"):
        load(tmp_path / "junk.zip")


def test_shipped_agent_loads_and_is_deterministic():
    assert shipped_checkpoint().is_file(), "the package must ship the trained agent"
    pol = load("ppo")
    env = make_env(env_config(TrainConfig(pile_library="eval")))
    obs, info = env.reset(seed=4, options={"difficulty": 1.0})
    cmds = [pol.act(obs) for _ in range(3)]
    assert cmds[0] == cmds[1] == cmds[2]
    a, _ = pol.predict(obs)
    assert a.shape == (5,) and np.all(np.abs(a) <= 1)
    # session 3's clone ships beside it (the studies were measured on it): same layout, other weights
    clone = load("ppo-clone")
    assert clone.layout["stage"] == "dagger 2"
    # the shipped agent (session 19) is the ensemble of five learned agents distilled into one
    # network, with its DAgger stage and its evaluation of record inside (what the demo compares
    # against the scripted expert)
    assert pol.layout["teacher"].startswith("ensemble of 5: ppo-g16.zip")
    assert pol.layout["stage"].startswith("dagger 5 (runs/agent24-more)")
    assert pol.layout["record"]["episodes"] == 1000 and 0.9 < pol.layout["record"]["success"] <= 1.0
    # its chain started from session 14's network, whose grip output is x16 (train --grip-gain),
    # so that it closes at full speed; bc_saturation kept the gain through every refit
    assert grip_gain(pol.layout) == 16.0 and "grip_gain" not in pol.layout
    # and it is in the weights: far from the pile, jaws open, its grip mean lies far beyond the
    # bound (-22 to -27 at seeds 0-7), where the clone's, grip gain 1, lies at about -1
    assert pol.mean_action(obs)[4] < -4 and abs(clone.mean_action(obs)[4]) < 2
    assert {k: clone.layout[k] for k in ("channels", "state")} == {k: pol.layout[k] for k in ("channels", "state")}
    ca, _ = clone.predict(obs)
    assert not np.allclose(a, ca)
    env.close()


_MEAN_SCRIPT = """
import sys, numpy as np, torch
torch.backends.mkldnn.enabled = sys.argv[1] == "1"
from craneassist.policies import load
from craneassist.sim.env import make_env
env = make_env()
obs, _ = env.reset(seed=4, options={"difficulty": 1.0})
pol = load("ppo")
sys.stdout.write(pol.mean_action(obs).tobytes().hex() + " ")
sys.stdout.write(np.asarray(pol.model.predict(obs, deterministic=True)[0], np.float32).tobytes().hex())
"""


def test_shipped_agent_actions_do_not_depend_on_the_cpu_kernels():
    # The float32 convolutions' kernels differ by CPU (oneDNN picks them by instruction set), and
    # their actions with them; the float64 mean is rounded to the same float32 actions whatever
    # the kernels. Two processes: oneDNN at its widest instruction set, and oneDNN off (ATen's
    # own convolution) with the widest set capped at SSE4.1.
    import os
    import subprocess
    import sys

    runs = []
    for mkldnn, extra in (("1", {}), ("0", {"ONEDNN_MAX_CPU_ISA": "SSE41", "ATEN_CPU_CAPABILITY": "default"})):
        out = subprocess.run([sys.executable, "-c", _MEAN_SCRIPT, mkldnn], capture_output=True, text=True,
                             env={**os.environ, **extra}, check=True).stdout.split()
        runs.append([np.frombuffer(bytes.fromhex(h), np.float32) for h in out])
    (mean_a, f32_a), (mean_b, f32_b) = runs
    assert np.array_equal(mean_a, mean_b)  # here SB3's float32 actions differ by up to 4e-8 between the two
    # the float64 mean is SB3's float32 action up to float32 kernel rounding (SB3 clips to the box)
    assert np.allclose(np.clip(mean_a, -1, 1), f32_a, atol=1e-2)
    assert np.allclose(f32_a, f32_b, atol=1e-2)


def test_float64_mean_action_batches_and_samples_stay_stochastic():
    pol = load("ppo")
    env = make_env()
    try:
        obs = [env.reset(seed=s, options={"difficulty": 1.0})[0] for s in (4, 5, 6)]
    finally:
        env.close()
    batch = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    one = np.stack([pol.mean_action(o) for o in obs])
    assert np.array_equal(pol.mean_action(batch), one) and one.dtype == np.float32
    a, _ = pol.predict(obs[0])
    assert np.array_equal(a, np.clip(one[0], -1, 1))
    samples = np.stack([pol.predict(obs[0], deterministic=False)[0] for _ in range(4)])
    assert not np.allclose(samples[0], samples[1:])  # the Gaussian, not the mean


def test_shipped_agent_grasps_from_its_own_observation():
    # The real checkpoint on the evaluation's first fresh d = 1 piles (seed 7, the same episodes
    # as the experts' tests): it succeeds on 96 % of the 1000 piles of record (README), so
    # 8 episodes must give at least 5 (a clone that does not work, 2.9 % in session 1, fails).
    from craneassist.policies.evaluate import episode_specs, run_episode

    env = make_env()
    try:
        recs = [run_episode(env, load("ppo"), s) for s in episode_specs(8, 7, (2, 5), 1.0)]
    finally:
        env.close()
    wins = [r for r in recs if r["success"]]
    assert len(wins) >= 5, [(r["success"], r["n_grasped"], r["steps"]) for r in recs]
    assert all(r["n_grasped"] >= 1 for r in wins)


def test_averaged_checkpoint_is_the_mean_of_the_weights(tmp_path):
    import torch
    from stable_baselines3 import PPO

    model, cfg = _model()
    a = save_checkpoint(model, tmp_path / "a.zip", cfg)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(torch.randn_like(p))
    b = save_checkpoint(model, tmp_path / "b.zip", cfg, {"stage": "ppo 1", "success": 0.9})
    assert main(["--average", str(a), str(b), "--out", str(tmp_path / "soup.zip")]) == 0
    wa, wb, ws = (PPO.load(x).policy.state_dict() for x in (a, b, tmp_path / "soup.zip"))
    for k in ws:
        assert torch.allclose(ws[k], (wa[k] + wb[k]) / 2, atol=1e-6), k
    assert not all(torch.allclose(ws[k], wb[k]) for k in ws)  # not just the last one's weights
    # the soup is a checkpoint like any other: layout recorded, loadable, deterministic
    lay = read_layout(tmp_path / "soup.zip")
    assert lay["channels"] == ["depth", "grey"] and lay["averaged"] == [f"{tmp_path.name}/a.zip", f"{tmp_path.name}/b.zip"]
    pol = load(tmp_path / "soup.zip")
    obs, _ = make_env(env_config(cfg)).reset(seed=0)
    assert pol.act(obs) == pol.act(obs)
    # refused: one checkpoint, a missing one, another observation layout
    with pytest.raises(ValueError, match="2 or more"):
        main(["--average", str(a), "--out", str(tmp_path / "x.zip")])
    with pytest.raises(ValueError, match="not found"):
        main(["--average", str(a), str(tmp_path / "nope.zip"), "--out", str(tmp_path / "x.zip")])
    other, ocfg = _model(TrainConfig(pile_library="eval", obs_variant="-depth"))
    c = save_checkpoint(other, tmp_path / "c.zip", ocfg)
    with pytest.raises(ValueError, match="trained on observations"):
        main(["--average", str(a), str(c), "--out", str(tmp_path / "x.zip")])
    assert not (tmp_path / "x.zip").exists()
    assert "success" not in lay and "stage" not in lay  # the last one's evaluations are not the soup's


def test_grip_gain_scales_only_the_grip_output(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from craneassist.policies.train import GRIP

    model, cfg = _model()
    a = save_checkpoint(model, tmp_path / "a.zip", cfg, {"stage": "dagger 4", "success": 0.9})
    assert main(["--grip-gain", str(a), "10", "--out", str(tmp_path / "g.zip")]) == 0
    wa, wg = (PPO.load(x).policy.state_dict() for x in (a, tmp_path / "g.zip"))
    for k in wa:
        if k.startswith("action_net."):  # the grip is the last of the 5 actions (GRIP)
            assert GRIP == 4
            assert torch.allclose(wg[k][GRIP], 10 * wa[k][GRIP]) and torch.equal(wg[k][:GRIP], wa[k][:GRIP]), k
        else:
            assert torch.equal(wg[k], wa[k]), k  # features, value head and std untouched
    pa, pg = load(a), load(tmp_path / "g.zip")
    env = make_env(env_config(cfg))
    obs = [env.reset(seed=s)[0] for s in range(5)]
    env.close()
    ma, mg = (np.stack([p.mean_action(o) for o in obs]) for p in (pa, pg))
    assert np.allclose(mg[:, 4], 10 * ma[:, 4], rtol=1e-5, atol=1e-6)
    assert np.array_equal(mg[:, :4], ma[:, :4])
    assert all(-1.0 <= pg.act(o).grip <= 1.0 for o in obs)  # still clipped to a valid action
    lay = read_layout(tmp_path / "g.zip")
    assert lay["grip_gain"] == 10.0 and lay["stage"] == "dagger 4" and "success" not in lay
    # gains compose, and the layout says the total
    assert main(["--grip-gain", str(tmp_path / "g.zip"), "0.5", "--out", str(tmp_path / "h.zip")]) == 0
    assert read_layout(tmp_path / "h.zip")["grip_gain"] == 5.0
    with pytest.raises(ValueError, match="grip gain"):  # a soup of scaled and unscaled weights
        main(["--average", str(a), str(tmp_path / "g.zip"), "--out", str(tmp_path / "x.zip")])
    # refused: a gain that is not a positive number, a missing checkpoint, overwriting the input
    for bad in ("0", "-2", "nan", "ten"):
        with pytest.raises(ValueError, match="grip-gain"):
            main(["--grip-gain", str(a), bad, "--out", str(tmp_path / "x.zip")])
    with pytest.raises(ValueError, match="not found"):
        main(["--grip-gain", str(tmp_path / "nope.zip"), "2", "--out", str(tmp_path / "x.zip")])
    with pytest.raises(ValueError, match="overwrite"):
        main(["--grip-gain", str(a), "2", "--out", str(a)])
    assert not (tmp_path / "x.zip").exists()


def test_eval_record_writes_the_success_into_the_checkpoint(tmp_path):
    from craneassist.demo import SCRIPTED_SUCCESS
    from craneassist.policies.evaluate import main as eval_main
    from craneassist.policies.ppo import recorded_success, replace_layout

    model, cfg = _model()
    ckpt = save_checkpoint(model, tmp_path / "agent.zip", cfg, {"stage": "bc", "success": 0.5})
    before = PPOPolicy.from_checkpoint(ckpt).model.policy.state_dict()
    with pytest.raises(ValueError, match="--record needs --policy to be a checkpoint"):
        eval_main(["--policy", "scripted", "--episodes", "1", "--record", "--out", str(tmp_path / "e0")])
    assert eval_main(["--policy", str(ckpt), "--episodes", "2", "--library", "eval", "--workers", "1",
                      "--no-progress", "--record", "--out", str(tmp_path / "e")]) == 0
    summary = json.loads((tmp_path / "e" / "summary.json").read_text())
    lay = read_layout(ckpt)
    assert lay["record"]["success"] == summary["success_rate"] and lay["record"]["episodes"] == 2
    assert lay["stage"] == "bc" and lay["channels"] == ["depth", "grey"]  # the rest kept
    # the record outranks the stage evaluation; the weights are untouched
    assert recorded_success(lay) == summary["success_rate"]
    assert recorded_success({"success": 0.5}) == 0.5 and recorded_success(None) == 0.0
    after = PPOPolicy.from_checkpoint(ckpt).model.policy.state_dict()
    assert all(np.array_equal(before[k].numpy(), after[k].numpy()) for k in before)
    replace_layout(ckpt, {**lay, "record": {"success": SCRIPTED_SUCCESS + 0.01}})
    assert recorded_success(read_layout(ckpt)) > SCRIPTED_SUCCESS
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a craneassist"):
        replace_layout(tmp_path / "junk.zip", lay)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-20, 20), st.sampled_from([-1.0, -0.5, 0.0, 0.3, 1.0])), min_size=1, max_size=30))
def test_saturated_error_forgives_only_a_mean_beyond_a_bound_label(pairs):
    import torch

    from craneassist.policies.train import action_error

    mean = torch.tensor([m for m, _ in pairs], dtype=torch.float64)
    target = torch.tensor([t for _, t in pairs], dtype=torch.float64)
    plain, sat = action_error(mean, target), action_error(mean, target, saturation=True)
    assert torch.equal(plain, mean - target)
    beyond = ((target == 1.0) & (mean > 1.0)) | ((target == -1.0) & (mean < -1.0))
    assert torch.equal(sat[beyond], torch.zeros_like(sat[beyond]))
    assert torch.equal(sat[~beyond], plain[~beyond])
    # what the env does with the action (clip to [-1, 1]) is the label wherever it is forgiven
    assert torch.equal(torch.clamp(mean, -1, 1)[beyond], target[beyond])


def test_saturation_keeps_the_grip_gain_of_the_network_a_fit_starts_from(tmp_path):
    from stable_baselines3 import PPO

    from craneassist.policies.ppo import require_layout
    from craneassist.policies.train import GRIP, mean_actions, save_demonstrations

    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3, 4], 0.0, 0.99, workers=1))
    model, _ = _model(cfg)
    behaviour_clone(model, data, epochs=30, batch=64, lr=1e-3, value_weight=0.0, seed=0)
    a = save_checkpoint(model, tmp_path / "a.zip", cfg)
    assert main(["--grip-gain", str(a), "16", "--out", str(tmp_path / "g.zip")]) == 0
    scaled = PPO.load(tmp_path / "g.zip").policy.state_dict()
    grip0 = mean_actions(PPO.load(tmp_path / "g.zip"), data)[:, GRIP]

    def refit(saturation):
        model.policy.load_state_dict(scaled)
        behaviour_clone(model, data, epochs=3, batch=64, lr=1e-3, value_weight=0.0, seed=1, saturation=saturation)
        return mean_actions(model, data)[:, GRIP]

    sharp0 = np.mean(np.abs(grip0) >= 1)
    kept, plain = refit(True), refit(False)
    # the plain fit pulls the x16 grip back toward the labels' +-1; the saturated one keeps it
    assert sharp0 > 0.9 and np.mean(np.abs(kept) >= 1) > 0.9 * sharp0
    assert np.median(np.abs(plain)) < 0.5 * np.median(np.abs(kept))
    assert np.mean(np.sign(kept) == data["action"][:, GRIP]) >= np.mean(np.sign(grip0) == data["action"][:, GRIP]) - 0.02
    # a run started from the scaled network records the gain it started from
    save_demonstrations(tmp_path / "d.npz", data, 100)
    out = tmp_path / "run"
    assert main(_cli("--out", str(out), "--set", f"bc_data={tmp_path / 'd.npz'}", "--set",
                     f"init_from={tmp_path / 'g.zip'}", "--set", "bc_saturation=true", "--set", "bc_epochs=1",
                     "--set", "eval_episodes=1", skip=("bc_epochs", "eval_episodes"))) == 0
    assert require_layout(out / "bc.zip")["init_grip_gain"] == 16.0
    # best.zip is that stage's checkpoint with its record: the gain and the teacher too
    best = require_layout(out / "best.zip")
    assert best["init_grip_gain"] == 16.0 and best["teacher"] == require_layout(out / "bc.zip")["teacher"]
    assert best["stage"] == "bc" and 0.0 <= best["success"] <= 1.0
    assert PPO.load(out / "best.zip").policy.state_dict()["action_net.weight"].equal(
        PPO.load(out / "bc.zip").policy.state_dict()["action_net.weight"])
    # and so does a run started from that one's checkpoint; scaling it again multiplies the gain
    out2 = tmp_path / "run2"
    assert main(_cli("--out", str(out2), "--set", f"bc_data={tmp_path / 'd.npz'}", "--set",
                     f"init_from={out / 'bc.zip'}", "--set", "bc_saturation=true", "--set", "bc_epochs=1",
                     "--set", "eval_episodes=1", skip=("bc_epochs", "eval_episodes"))) == 0
    assert require_layout(out2 / "bc.zip")["init_grip_gain"] == 16.0
    assert main(["--grip-gain", str(out2 / "bc.zip"), "2", "--out", str(tmp_path / "g2.zip")]) == 0
    assert read_layout(tmp_path / "g2.zip")["grip_gain"] == 32.0


def test_swap_parts_takes_exactly_the_named_part_from_each_policy():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("swap_parts", Path(__file__).parents[1] / "tools" / "swap_parts.py")
    sp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sp)
    clone, teacher = np.array([0.1, 0.2, 3.0, -0.4, 0.5]), np.array([-0.6, -0.7, -0.8, 0.9, -1.0])
    a = dict(clone=np.clip(clone, -1, 1), teacher=teacher)
    assert np.array_equal(sp.mixed_action("t_none", clone, teacher, "approach"), teacher)
    assert np.array_equal(sp.mixed_action("none", clone, teacher, "close"), a["clone"])
    for swap, part in (("t_xy", [0, 1]), ("t_z", [2]), ("t_yaw", [3]), ("t_grip", [4])):
        got = sp.mixed_action(swap, clone, teacher, "approach")
        want = np.array([a["clone" if i in part else "teacher"][i] for i in range(5)])
        assert np.array_equal(got, want), swap
    assert np.array_equal(sp.mixed_action("yaw", clone, teacher, "close"), [0.1, 0.2, 1.0, 0.9, 0.5])
    assert np.array_equal(sp.mixed_action("xy", clone, teacher, "close"), [-0.6, -0.7, 1.0, -0.4, 0.5])
    # the whole close is the teacher's, every other phase the (clipped) clone's
    assert np.array_equal(sp.mixed_action("close_all", clone, teacher, "close"), teacher)
    assert np.array_equal(sp.mixed_action("close_all", clone, teacher, "descend"), a["clone"])


def test_ensemble_drives_the_clipped_mean_of_its_members_unclipped_actions():
    from craneassist.kinematics.types import action_from_command
    from craneassist.policies.ensemble import EnsemblePolicy

    shipped = load("ppo")
    env = make_env(env_config(TrainConfig(pile_library="eval")))
    obs, _ = env.reset(seed=3)
    env.close()
    # one member: that policy's command, exactly
    assert EnsemblePolicy([shipped]).act(obs) == shipped.act(obs)
    # load("a.zip+b.zip") builds one (what craneassist eval --policy takes); a servo has no mean action
    two = load(f"{shipped_checkpoint()}+{shipped_checkpoint('ppo_clone.zip')}")
    assert isinstance(two, EnsemblePolicy) and len(two.members) == 2
    assert np.allclose(two.mean_action(obs), np.clip((shipped.mean_action(obs).astype(float)
                       + load("ppo-clone").mean_action(obs)) / 2, -1, 1))
    with pytest.raises(ValueError, match="servo-press has none"):
        load(f"{shipped_checkpoint()}+servo-press")

    class Fixed:  # a member whose mean action is given (the law, not the network, is tested)
        def __init__(self, a, tip_speed=shipped.tip_speed):
            self.a, self.tip_speed = np.asarray(a, np.float32), tip_speed

        def mean_action(self, obs):
            return self.a

    # a x16 grip is a vote of 16: one closing member outvotes two opening ones at +-1
    ens = EnsemblePolicy([Fixed([0.3, -0.6, 0.9, 2.0, 16.0]), Fixed([0.1, 0.0, 0.9, 2.0, -1.0]),
                          Fixed([-0.1, 0.3, 0.9, 2.0, -1.0])])
    got = action_from_command(ens.act(obs), shipped.tip_speed)
    assert np.allclose(got, [0.1, -0.1, 0.9, 1.0, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="tip velocity"):
        EnsemblePolicy([Fixed([0] * 5), Fixed([0] * 5, tip_speed=2 * shipped.tip_speed)])
    with pytest.raises(ValueError, match="one member"):
        EnsemblePolicy([])


def test_teacher_ensemble_distils_its_members_into_one_network(tmp_path):
    from stable_baselines3 import PPO

    from craneassist.policies.ensemble import ensemble_mean
    from craneassist.policies.ppo import require_layout
    from craneassist.policies.train import (
        ensemble_labels,
        load_demonstrations,
        mean_actions,
        save_demonstrations,
    )

    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3, 4], 0.0, 0.99, workers=1))
    save_demonstrations(tmp_path / "d.npz", data, 100)
    members = []
    for seed in (0, 1):  # two members fitted apart: their means differ
        model, _ = _model(cfg)
        behaviour_clone(model, data, epochs=2, batch=64, lr=1e-3, value_weight=0.0, seed=seed)
        members.append(save_checkpoint(model, tmp_path / f"m{seed}.zip", cfg))
    each = [mean_actions(PPO.load(m), data) for m in members]
    labels = ensemble_labels(members, data)
    assert np.allclose(labels, ensemble_mean(each), atol=1e-6) and np.abs(labels).max() <= 1.0
    assert not np.allclose(each[0], each[1], atol=1e-3)
    out = tmp_path / "run"
    assert main(_cli("--out", str(out), "--set", f"bc_data={tmp_path / 'd.npz'}", "--set", "bc_epochs=15",
                     "--set", f"teacher_ensemble={json.dumps([str(m) for m in members])}",
                     "--set", "eval_episodes=1", "--set", "dagger=1", "--set", "dagger_episodes=2",
                     "--set", "ensemble_drives=0.5", skip=("bc_epochs", "eval_episodes", "dagger_episodes"))) == 0
    # the DAgger round's states (one episode the ensemble drove, one the learner) are the
    # ensemble's to label too
    agg, _ = load_demonstrations(out / "demonstrations.npz")
    assert len(agg["action"]) > len(data["action"])
    assert np.allclose(agg["action"], ensemble_labels(members, agg), atol=1e-6)
    student = mean_actions(PPO.load(out / "bc.zip"), data)
    servo = data["action"]
    # the student learned the ensemble's labels, not the servo's
    assert np.mean((student - labels) ** 2) < 0.5 * np.mean((student - servo) ** 2)
    assert require_layout(out / "bc.zip")["teacher"] == "ensemble of 2: m0.zip, m1.zip"
    # a missing member, or a member of another observation layout, is refused before any work
    with pytest.raises(ValueError, match="checkpoint not found"):
        main(_cli("--out", str(tmp_path / "bad"), "--set", f"bc_data={tmp_path / 'd.npz'}",
                  "--set", f"teacher_ensemble={json.dumps([str(tmp_path / 'none.zip')])}"))
    assert not (tmp_path / "bad" / "bc.zip").exists()
    with pytest.raises(ValueError, match="checkpoint paths"):
        main(_cli("--out", str(tmp_path / "bad"), "--set", f"bc_data={tmp_path / 'd.npz'}",
                  "--set", "teacher_ensemble=[3]"))
    with pytest.raises(ValueError, match="needs bc_data"):
        main(_cli("--out", str(tmp_path / "bad2"), "--ppo-steps", "500",
                  "--set", f"teacher_ensemble={json.dumps([str(members[0])])}"))
    # ensemble_drives: a share in [0, 1], and only of an ensemble's rounds
    with pytest.raises(ValueError, match="share in"):
        main(_cli("--out", str(tmp_path / "bad3"), "--set", f"bc_data={tmp_path / 'd.npz'}",
                  "--set", f"teacher_ensemble={json.dumps([str(members[0])])}", "--set", "ensemble_drives=1.5"))
    with pytest.raises(ValueError, match="needs teacher_ensemble"):
        main(_cli("--out", str(tmp_path / "bad4"), "--set", f"bc_data={tmp_path / 'd.npz'}",
                  "--set", "ensemble_drives=0.5"))
    assert not (tmp_path / "bad3").exists() or not list((tmp_path / "bad3").glob("*.zip"))

    # an episode the driver drives follows it: its mean action, state for state
    ecfg = env_config(cfg)
    driven = rollouts(ecfg, [5], 0.0, 0.99, 1, str(members[1]), expert_drives=[True],
                      driver=str(members[0]))[0]
    env, policy, states = make_env(ecfg), load(str(members[0])), []
    obs, _ = env.reset(seed=5, options={"difficulty": 0.0})
    done = False
    while not done:
        states.append(obs["state"])
        obs, _, term, trunc, _ = env.step(np.clip(policy.mean_action(obs), -1, 1))
        done = term or trunc
    env.close()
    assert np.array_equal(driven["state"], np.stack(states).astype(np.float32))
    by_two = rollouts(ecfg, [5], 0.0, 0.99, 1, str(members[0]), expert_drives=[True],
                      driver=f"{members[0]}+{members[1]}")[0]
    m = min(len(driven["state"]), len(by_two["state"]))
    assert not np.allclose(by_two["state"][:m], driven["state"][:m], atol=0.05)
    assert len(by_two["action"]) == len(by_two["state"]) and np.abs(by_two["action"]).max() <= 1.0
    with pytest.raises(ValueError):
        rollouts(ecfg, [5], 0.0, 0.99, 1, driver=str(tmp_path / "none.zip"))
