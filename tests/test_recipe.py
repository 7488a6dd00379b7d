"""The training recipe (configs/recipe.json) as one staged run: every stage, going on after an
interruption, the final checkpoint and its record; the learning curve; the checkpoint refusals
and the evaluation sets the recipe's evaluations stand on."""

from __future__ import annotations

import json
import shlex
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from learning_helpers import new_model  # noqa: E402

from craneassist.errors import InvalidInput  # noqa: E402
from craneassist.learning.checkpoint import save_checkpoint  # noqa: E402
from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.config import TrainConfig, apply_overrides, config_from_file  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "configs" / "recipe.json"

#: the recipe on a budget of a few thousand env steps (every stage still runs)
TINY = [
    "train_piles=2",
    "bc_demos=2",
    "bc_epochs=2",
    "dagger=2",
    "dagger_episodes=1",
    "dagger_epochs=1",
    "resume_value_warmup=2",
    "resume_value_epochs=2",
    "ppo_critic_steps=100",
    "ppo_bc_half_life=200",
    "ppo_evals=1",
    "eval_episodes=1",
    "final_eval_episodes=1",
    "ppo.n_envs=1",
    "ppo.n_steps=200",
    "ppo.batch_size=100",
    "curriculum.eval_every=100000",
    "workers=1",
    "difficulty=0.0",
]


def recipe_args(out: Path, ppo_steps: int, *extra: str) -> list[str]:
    sets = [x for kv in [*TINY, f"ppo_steps={ppo_steps}", *extra] for x in ("--set", kv)]
    return ["--config", str(RECIPE), "--out", str(out), *sets]


def stage_names(out: Path) -> list[str]:
    return [r["stage"] for r in json.loads((out / "stages.json").read_text())["stages"]]


def test_the_recipe_is_one_staged_run_of_the_edge_teacher_and_one_paper_sized_network():
    from craneassist.learning.demonstrations import teacher_name
    from craneassist.policies.network import NetworkConfig

    cfg = apply_overrides(TrainConfig(), config_from_file(RECIPE))
    assert cfg.staged and cfg.train_piles > 0 and cfg.clones and cfg.ppo_steps > 0
    assert teacher_name(cfg.expert, cfg.expert_config) == "servo-edge"
    assert cfg.net == NetworkConfig()  # the paper's network
    assert not cfg.teacher_ensemble and not cfg.init_from and not cfg.bc_data
    # PPO fine-tunes the clone gently: a critic warmed up first, a decaying cloning term
    assert cfg.resume_value_warmup > 0 and cfg.ppo_critic_steps > 0
    assert cfg.ppo_bc_weight > 0 and cfg.ppo_bc_half_life > 0
    assert cfg.final_eval_episodes > 0 and cfg.difficulty == 1.0


def test_the_recipe_runs_every_stage_and_goes_on_where_it_stopped(tmp_path, capsys):
    import torch
    from stable_baselines3 import PPO

    from craneassist.policies import load
    from craneassist.policies.ppo import read_layout
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    out = tmp_path / "run"
    assert main(recipe_args(out, 200)) == 0
    stages = ["piles", "demos", "bc", "dagger 1", "dagger 2", "critic", "ppo", "eval"]
    assert stage_names(out) == stages
    rows = json.loads((out / "stages.json").read_text())["stages"]
    for row in rows:
        assert {"env_steps", "wall_s", "success", "env_steps_total", "wall_total_s"} <= set(row)
        assert row["wall_s"] >= 0
    by = {r["stage"]: r for r in rows}
    assert by["demos"]["env_steps"] > 0 and by["ppo"]["env_steps"] >= 200
    assert by["ppo"]["env_steps_per_s"] > 0 and by["eval"]["episodes"] == 1
    steps = [r["env_steps_total"] for r in rows]
    assert steps == sorted(steps) and steps[-1] == sum(r["env_steps"] for r in rows)
    for path in (
        "piles/train.npz",
        "demos/demonstrations.npz",
        "bc/bc.zip",
        "bc/eval/success.png",
        "dagger/dagger_2.zip",
        "dagger/eval_2/summary.json",
        "critic/critic.zip",
        "ppo/last.zip",
        "eval/summary.json",
        "ppo.zip",
        "training.png",
        "curve.png",
        "efficiency.md",
    ):
        assert (out / path).exists(), path
    # the final checkpoint: what it is, where it came from, the stages, settings and command
    rec = read_layout(out / "ppo.zip")
    assert rec["teacher"] == "servo-edge" and rec["stage"] == "ppo (run)"
    assert rec["copy_of"] == by["ppo"]["checkpoint"] == f"ppo/ppo_{by['ppo']['ppo_steps']}.zip"
    assert [r["stage"] for r in rec["stages"]] == stages
    assert rec["config"] == json.loads((out / "config.json").read_text())
    argv = shlex.split(rec["command"])
    assert argv[:4] == ["craneassist", "train", "--config", str(RECIPE)] and "ppo_steps=200" in argv
    assert rec["success"] == by["eval"]["success"]
    policy = load(out / "ppo.zip")
    env = make_env(EnvConfig(pile_library="eval"))
    obs, _ = env.reset(seed=3)
    a1, a2 = policy.act(obs), policy.act(obs)
    assert a1 == a2
    env.close()
    # the learning curve and the efficiency table of the run
    capsys.readouterr()
    assert main(["--report", str(out), "--curve", str(tmp_path / "curve.png")]) == 0
    printed = capsys.readouterr().out
    assert "to 95 %" in printed and (tmp_path / "curve.png").stat().st_size > 0
    with pytest.raises(InvalidInput, match="--curve"):
        main(["--curve", str(tmp_path / "c.png")])

    # the same command again does nothing new; other settings on this folder are refused
    walls = {r["stage"]: r["wall_s"] for r in rows}
    assert main(recipe_args(out, 200)) == 0
    again = json.loads((out / "stages.json").read_text())["stages"]
    assert {r["stage"]: r["wall_s"] for r in again} == walls
    with pytest.raises(InvalidInput, match="holds a run of other settings"):
        main(recipe_args(out, 200, "ppo_bc_weight=3"))
    with pytest.raises(InvalidInput, match="not shrink"):
        main(recipe_args(out, 100))

    # a larger budget: PPO goes on from its last checkpoint, then the evaluation runs again
    dagger2 = PPO.load(out / "dagger" / "dagger_2.zip").policy.state_dict()
    assert main(recipe_args(out, 400)) == 0
    log = (out / "train.log").read_text()
    assert f"resumed from {out / 'ppo' / 'last.zip'} at {by['ppo']['ppo_steps']} PPO steps" in log
    after = {r["stage"]: r for r in json.loads((out / "stages.json").read_text())["stages"]}
    assert after["ppo"]["ppo_steps"] >= 400 and after["dagger 2"] == by["dagger 2"]
    assert after["eval"]["copy_of"] == after["ppo"]["checkpoint"] != by["ppo"]["checkpoint"]
    evals = [json.loads(x) for x in (out / "evals.jsonl").read_text().splitlines()]
    assert [e["stage"] for e in evals].count("final eval") == 1  # the old one is of another net
    assert PPO.load(out / "ppo.zip").num_timesteps >= 400

    # cut off in the second DAgger round: it runs again from the first round's data and
    # checkpoint and gives the same network; the stages after it run again
    keep = stages[: stages.index("dagger 2")]
    record = json.loads((out / "stages.json").read_text())
    record["stages"] = [r for r in record["stages"] if r["stage"] in keep]
    (out / "stages.json").write_text(json.dumps(record))
    for p in ("dagger/dagger_2.zip", "ppo.zip"):
        (out / p).unlink()
    import shutil

    for d in ("critic", "ppo", "eval"):
        shutil.rmtree(out / d)
    assert main(recipe_args(out, 400)) == 0
    assert stage_names(out) == stages
    redone = PPO.load(out / "dagger" / "dagger_2.zip").policy.state_dict()
    assert all(torch.equal(dagger2[k], redone[k]) for k in dagger2)


def test_the_recipe_with_an_asymmetric_critic_runs_and_acts_without_privileged_inputs(tmp_path):
    from stable_baselines3 import PPO

    from craneassist.policies import load
    from craneassist.policies.network import reads_privileged
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    out = tmp_path / "run"
    args = recipe_args(out, 200, "dagger=1", "asymmetric_critic=true")
    assert main(args) == 0
    assert stage_names(out) == ["piles", "demos", "bc", "dagger 1", "critic", "ppo", "eval"]
    # cloning and DAgger fit the plain network; the critic stage widens its value head
    assert not reads_privileged(PPO.load(out / "dagger" / "dagger_1.zip").policy)
    for ckpt in ("critic/critic.zip", "ppo/last.zip", "ppo.zip"):
        assert reads_privileged(PPO.load(out / ckpt).policy), ckpt
    assert "privileged yaw inputs, with zero weights" in (out / "train.log").read_text()
    # PPO goes on from its own asymmetric checkpoint
    assert main(recipe_args(out, 400, "dagger=1", "asymmetric_critic=true")) == 0
    assert PPO.load(out / "ppo.zip").num_timesteps >= 400
    policy = load(out / "ppo.zip")
    env = make_env(EnvConfig(pile_library="eval"))
    obs, _ = env.reset(seed=3)
    assert policy.act(obs) == policy.act(obs)
    env.close()


def test_a_staged_run_is_refused_what_it_cannot_do(tmp_path):
    (tmp_path / "x.zip").write_bytes(b"")
    with pytest.raises(InvalidInput, match="goes on by itself"):
        main([*recipe_args(tmp_path / "a", 200), "--resume", str(tmp_path / "x.zip")])
    base = ["--out", str(tmp_path / "b"), "--bc-demos", "1"]
    with pytest.raises(InvalidInput, match="train_piles is a stage of a staged run"):
        main([*base, "--set", "train_piles=3"])
    with pytest.raises(InvalidInput, match="final_eval_episodes is a stage of a staged run"):
        main([*base, "--set", "final_eval_episodes=3"])
    with pytest.raises(InvalidInput, match="ppo_bc_weight adds the cloning loss"):
        main(["--out", str(tmp_path / "c"), "--ppo-steps", "10", "--set", "ppo_bc_weight=1"])
    with pytest.raises(InvalidInput, match="ppo_bc_weight must be"):
        main([*base, "--set", "ppo_bc_weight=-1"])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_checkpoint_whose_record_disagrees_with_its_weights_is_refused(tmp_path):
    from craneassist.policies import load
    from craneassist.policies.ppo import PPOPolicy, read_layout, replace_layout

    model, cfg = new_model()
    path = save_checkpoint(model, tmp_path / "ok.zip", cfg)
    assert PPOPolicy.from_checkpoint(path).layout["state"] == 16
    for field, value, expect in (
        ("state", 17, {"channels": ["depth", "grey"], "state": 17}),
        ("channels", ["depth"], {"channels": ["depth"], "state": 16}),
    ):
        bad = tmp_path / f"bad_{field}.zip"
        bad.write_bytes(path.read_bytes())
        replace_layout(bad, {**read_layout(path), field: value})
        with pytest.raises(InvalidInput, match="does not describe its weights"):
            PPOPolicy.from_checkpoint(bad, expect_layout=expect)
        with pytest.raises(InvalidInput):
            load(bad)
    assert load("ppo").layout["state"] == 16  # the shipped agent loads as before


def test_the_decaying_cloning_term_and_the_critic_only_start():
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from craneassist.learning.anchor import UpdateHooks, bc_weight, value_parameters
    from craneassist.learning.config import env_config
    from craneassist.learning.demonstrations import rollouts, stack
    from craneassist.learning.imitation import imitation_loss
    from craneassist.learning.ppo import build_model
    from craneassist.sim.env import make_env

    cfg = apply_overrides(
        TrainConfig(),
        [
            "pile_library=eval",
            "difficulty=0.0",
            "ppo.n_envs=1",
            "ppo.n_steps=100",
            "ppo.batch_size=50",
            "ppo.learning_rate=1e-3",
            "ppo_bc_weight=2",
            "ppo_bc_half_life=1000",
            "ppo_critic_steps=100",
        ],
    )
    assert bc_weight(cfg, 100) == 0.0 and bc_weight(cfg, 1100) == pytest.approx(1.0)
    assert bc_weight(cfg, 101) == pytest.approx(2.0, rel=1e-3)
    data = stack(rollouts(env_config(cfg), [5], 0.0, 0.99, 1, desc="t"))

    def model_after(steps: int, cfg: TrainConfig):
        model = build_model(cfg, DummyVecEnv([lambda: make_env(env_config(cfg))]))
        before = {k: v.clone() for k, v in model.policy.state_dict().items()}
        model.learn(steps, callback=UpdateHooks(cfg, data if cfg.ppo_bc_weight else None))
        return model, before

    model, before = model_after(100, cfg)  # only the critic learns
    value = {id(p) for p in value_parameters(model.policy)}
    names = {id(p): n for n, p in model.policy.named_parameters()}
    for p in model.policy.parameters():
        same = torch.equal(p.detach(), before[names[id(p)]])
        assert same != (id(p) in value), names[id(p)]
    # after it the cloning term pulls the policy mean toward the teacher's labels
    anchored, _ = model_after(300, replace_critic(cfg, 0))
    plain, _ = model_after(300, replace_critic(cfg, 0, bc=0.0))
    assert imitation_loss(anchored, data) < imitation_loss(plain, data)
    assert np.isfinite(imitation_loss(anchored, data))


def replace_critic(cfg: TrainConfig, critic: int, bc: float | None = None) -> TrainConfig:
    from dataclasses import replace

    return replace(
        cfg, ppo_critic_steps=critic, ppo_bc_weight=cfg.ppo_bc_weight if bc is None else bc
    )


def test_library_evaluations_draw_placements_from_the_seed_and_the_library():
    from craneassist.rollout import episode_specs
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    fresh = episode_specs(4, 1, (2, 5), 1.0)
    assert fresh == episode_specs(4, 1, (2, 5), 1.0) and all(s.pile is None for s in fresh)
    targets = {}
    for lib in ("train", "eval"):
        specs = episode_specs(3, 1, (2, 5), 1.0, library=lib, library_placements=True)
        assert specs == episode_specs(3, 1, (2, 5), 1.0, library=lib, library_placements=True)
        assert [s.pile for s in specs] == [0, 1, 2]
        env = make_env(EnvConfig(pile_library=lib))
        targets[lib] = []
        for s in specs:
            _, info = env.reset(seed=s.pile_seed, options={"difficulty": 1.0, "pile": s.pile})
            assert info["n_logs"] == s.n_logs
            targets[lib].append(tuple(np.round(info["target"][:2], 6)))
        env.close()
    assert not set(targets["train"]) & set(targets["eval"])
    assert {
        s.pile_seed
        for s in episode_specs(3, 1, (2, 5), 1.0, library="train", library_placements=True)
    }.isdisjoint(
        s.pile_seed
        for s in episode_specs(3, 1, (2, 5), 1.0, library="eval", library_placements=True)
    )
    with pytest.raises(InvalidInput, match="exceeds the 40 piles"):
        episode_specs(41, 1, (2, 5), 1.0, library="eval")


def test_a_run_recorded_before_a_setting_existed_goes_on_at_its_default(tmp_path):
    from craneassist.learning.stages import check_same_run, jsonable

    cfg = apply_overrides(TrainConfig(), config_from_file(RECIPE))
    record = jsonable(cfg)
    del record["bc_grip_margin"]  # a run begun before the setting existed
    (tmp_path / "config.json").write_text(json.dumps(record))
    check_same_run(cfg, tmp_path)  # the default: the same run
    check_same_run(replace(cfg, ppo_steps=cfg.ppo_steps + 1, workers=1), tmp_path)
    for changed in (replace(cfg, bc_grip_margin=2.0), replace(cfg, dagger=cfg.dagger + 1)):
        with pytest.raises(InvalidInput, match="holds a run of other settings"):
            check_same_run(changed, tmp_path)
