"""Whole training runs: cloning, DAgger, PPO, resuming, and what each leaves in its folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from learning_helpers import cli_args, new_model  # noqa: E402

from craneassist.learning.checkpoint import save_checkpoint  # noqa: E402
from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.config import TrainConfig, env_config  # noqa: E402
from craneassist.learning.demonstrations import load_demonstrations  # noqa: E402
from craneassist.learning.report import read_evals  # noqa: E402
from craneassist.policies import load  # noqa: E402
from craneassist.policies.ppo import PPOPolicy, read_layout  # noqa: E402
from craneassist.sim.env import make_env  # noqa: E402


def test_short_training_run_and_resume(tmp_path):
    out = tmp_path / "run"
    assert main(cli_args("--out", str(out), "--bc-demos", "2", "--ppo-steps", "500")) == 0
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
        where = (
            ["--out", str(out), "--resume", str(out / "last.zip")]
            if resumed
            else ["--out", str(tmp_path / "other")]
        )
        with pytest.raises(ValueError, match=match):
            main(cli_args(*where, "--ppo-steps", "500", "--set", kv))
    n_evals = len((out / "evals.jsonl").read_text().splitlines())
    # the resumed run takes its rollout size and learning rate from the config, not the checkpoint
    assert (
        main(
            cli_args(
                "--out",
                str(out),
                "--ppo-steps",
                "500",
                "--resume",
                str(out / "last.zip"),
                "--set",
                "resume_log_std=-3",
                "--set",
                "ppo.n_steps=125",
                "--set",
                "resume_learning_rate=2e-5",
                "--set",
                "ppo.gamma=0.999",
                "--set",
                "ppo.gae_lambda=0.98",
                "--set",
                "resume_value_warmup=1",
                "--set",
                "resume_value_epochs=2",
                "--set",
                "ppo.target_kl=0.05",
                skip=("ppo.n_steps",),
            )
        )
        == 0
    )
    assert "value warm-up on" in (out / "train.log").read_text()
    # ppo_evals=1: one stage evaluation of the resumed 500 steps (+ "final"), not one at every
    # step until the step count passes the checkpoint's
    new = [json.loads(x)["stage"] for x in (out / "evals.jsonl").read_text().splitlines()[n_evals:]]
    assert sorted(new) == ["final", f"ppo {steps + 500}"], new
    # the stage keeps its own checkpoint, named in its evaluation line
    line = [
        json.loads(x)
        for x in (out / "evals.jsonl").read_text().splitlines()[n_evals:]
        if json.loads(x)["stage"] != "final"
    ][0]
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
    assert main(cli_args("--out", str(out), "--bc-demos", "2", "--set", "dagger=1")) == 0
    demos, steps = load_demonstrations(out / "demonstrations.npz")
    bc, dagger = read_evals(out)
    # the saved data are the aggregate: the expert's demos and the DAgger round's states
    assert steps == dagger["env_steps"]
    assert len(demos["action"]) > dagger["env_steps"] - bc["env_steps"]  # more than the round
    assert len(demos["action"]) == len(demos["state"]) == len(demos["camera"])
    # each cloned checkpoint names its teacher and stage
    from craneassist.policies.ppo import require_layout

    assert require_layout(out / "dagger_1.zip")["stage"] == f"dagger 1 ({tmp_path.name}/run)"
    assert (
        require_layout(out / "bc.zip")["teacher"]
        == require_layout(out / "dagger_1.zip")["teacher"]
        == "servo"
    )
    # starting from dagger_1.zip with no cloning epochs keeps its weights exactly
    out2 = tmp_path / "again"
    args2 = cli_args(
        "--out",
        str(out2),
        "--set",
        f"bc_data={out / 'demonstrations.npz'}",
        "--set",
        f"init_from={out / 'dagger_1.zip'}",
        "--set",
        "bc_epochs=0",
        skip=("bc_epochs",),
    )
    assert main(args2) == 0
    a = PPO.load(out / "dagger_1.zip").policy.state_dict()
    b = PPO.load(out2 / "bc.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    again, _ = load_demonstrations(out2 / "demonstrations.npz")
    assert len(again["action"]) == len(demos["action"])  # a copy of what it cloned from
    with pytest.raises(ValueError, match="this run's own demonstrations.npz"):
        main(
            [
                "--out",
                str(out2),
                "--set",
                f"bc_data={out2 / 'demonstrations.npz'}",
                "--set",
                "dagger=1",
            ]
        )
    model, cfg = new_model(TrainConfig(pile_library="eval", obs_variant="-grey"))
    other = save_checkpoint(model, tmp_path / "nogrey.zip", cfg)
    with pytest.raises(ValueError, match="trained on observations"):
        main(
            cli_args(
                "--out", str(tmp_path / "bad"), "--bc-demos", "1", "--set", f"init_from={other}"
            )
        )


def test_checkpoint_of_another_layout_is_refused(tmp_path):
    model, cfg = new_model(TrainConfig(pile_library="eval", obs_variant="-depth"))
    path = save_checkpoint(model, tmp_path / "nodepth.zip", cfg)
    with pytest.raises(ValueError, match="trained on observations"):
        PPOPolicy.from_checkpoint(path)
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a craneassist"):
        load(tmp_path / "junk.zip")
