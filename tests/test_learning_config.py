"""A run's settings: typed overrides, checked values, the command line."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")

from craneassist.learning.config import TrainConfig, apply_overrides  # noqa: E402


def test_overrides_are_typed_and_checked():
    cfg = apply_overrides(
        TrainConfig(), ["ppo.learning_rate=1e-4", "bc_demos=5", "obs_variant=-depth"]
    )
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
    assert (
        apply_overrides(TrainConfig(bc_saturation=True), ["bc_saturation=no"]).bc_saturation
        is False
    )
    for bad in ("ture", "on?", "", "2"):
        with pytest.raises(ValueError, match="bad value for bc_saturation"):
            apply_overrides(TrainConfig(), [f"bc_saturation={bad}"])


def test_settings_are_checked_when_made_and_the_error_names_the_setting():
    from dataclasses import replace

    from craneassist.learning.config import CurriculumConfig, PPOConfig

    for kwargs, match in (
        ({"bc_demos": -1}, "bc_demos must be a whole number >= 0"),
        ({"dagger_episodes": 0}, "dagger_episodes must be a whole number >= 1"),
        ({"workers": 1.5}, "workers must be a whole number"),
        ({"difficulty": 1.5}, r"difficulty must be a number in \[0, 1\]"),
        ({"bc_lr": 0.0}, "bc_lr must be a number"),
        ({"dagger_beta": -0.1}, "dagger_beta must be a number"),
        ({"bc_hard_weight": float("nan")}, "bc_hard_weight must be a finite number >= 0"),
        ({"post_bc_log_std": float("inf")}, "post_bc_log_std must be a finite number"),
        ({"bc_action_weights": (1, 1)}, "bc_action_weights must be 5 finite numbers"),
        ({"resume_log_std": 7.0}, "resume_log_std must be a number in"),
        ({"resume_learning_rate": 0.0}, "resume_learning_rate must be a number in"),
        ({"resume_value_epochs": 0}, "resume_value_epochs must be a whole number >= 1"),
        ({"ensemble_drives": 1.5}, "ensemble_drives must be a share in"),
        ({"ensemble_drives": 0.5}, "needs teacher_ensemble"),
        ({"teacher_ensemble": (3,)}, "teacher_ensemble takes checkpoint paths"),
        ({"pile_library": 3}, "pile_library must be a text or null"),
        ({"bc_saturation": "yes"}, "bc_saturation must be true or false"),
        ({"expert": "servoo"}, "unknown expert 'servoo'"),
    ):
        with pytest.raises(ValueError, match=match):
            TrainConfig(**kwargs)
    with pytest.raises(ValueError, match="ppo.target_kl must be a positive number"):
        PPOConfig(target_kl=0.0)
    with pytest.raises(ValueError, match=r"ppo.gamma must be a number in \(0, 1\]"):
        replace(TrainConfig().ppo, gamma=1.5)
    with pytest.raises(ValueError, match="ppo.n_envs must be a whole number >= 1"):
        apply_overrides(TrainConfig(), ["ppo.n_envs=0"])
    with pytest.raises(ValueError, match="curriculum.start"):
        CurriculumConfig(start=2.0)
    # a section is not a value; a value has no settings
    with pytest.raises(ValueError, match="whole section"):
        apply_overrides(TrainConfig(), ["ppo=1"])
    with pytest.raises(ValueError, match="no settings of its own"):
        apply_overrides(TrainConfig(), ["seed.x=1"])
    # the result is checked once, after every override: their order does not matter
    pairs = ["ensemble_drives=0.5", 'teacher_ensemble=["a.zip"]']
    for order in (pairs, pairs[::-1]):
        cfg = apply_overrides(TrainConfig(), order)
        assert cfg.ensemble_drives == 0.5 and cfg.teacher_ensemble == ("a.zip",)


def test_the_shipped_config_files_parse_into_settings():
    from pathlib import Path

    from craneassist.learning.config import config_from_file

    files = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.json"))
    assert len(files) >= 5
    for path in files:
        cfg = apply_overrides(TrainConfig(), config_from_file(path))
        assert cfg.expert == "servo", path
        if path.name.startswith("agent"):  # the lineage's runs train on its 300 piles
            assert cfg.pile_library == "runs/piles_train300.npz", path
        else:  # the recipe and its baseline make their own training piles
            assert path.name in ("recipe.json", "ppo_scratch.json"), path
            assert cfg.staged and cfg.train_piles > 0, path
    # the baseline is the paper's method on the recipe's piles and seed: PPO from scratch with
    # the paper's hyperparameters and curriculum, no teacher in it
    recipe, scratch = (
        apply_overrides(TrainConfig(), config_from_file(files[0].with_name(name)))
        for name in ("recipe.json", "ppo_scratch.json")
    )
    assert not scratch.clones and scratch.ppo_steps > 0 and scratch.ppo_bc_weight == 0
    assert scratch.ppo == type(scratch.ppo)() and scratch.curriculum == type(scratch.curriculum)()
    same = (
        "seed",
        "train_piles",
        "train_piles_seed",
        "difficulty",
        "eval_library",
        "eval_episodes",
    )
    assert all(getattr(scratch, k) == getattr(recipe, k) for k in same)
    with pytest.raises(ValueError, match="cannot read training config"):
        config_from_file(Path(files[0]).with_name("none.json"))


def test_train_help_is_fast_truthful_and_every_option_explains_itself():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from craneassist.cli import main\n"
        "try:\n    main(['train', '--help'])\nexcept SystemExit:\n    pass\n"
        "print('HEAVY', sorted(m for m in ('torch', 'stable_baselines3', 'pybullet', 'matplotlib')"
        " if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "HEAVY []" in out, out
    assert "behaviour cloning, DAgger and PPO" in " ".join(out.split())
    for flag in (
        "--bc-demos",
        "--dagger",
        "--ppo-steps",
        "--config",
        "--set",
        "--resume",
        "--report",
        "--average",
        "--grip-gain",
        "--workers",
        "--seed",
        "--out",
    ):
        assert flag in out, flag
    from craneassist.learning.cli import build_parser

    actions = [a for a in build_parser()._actions if a.dest != "help"]
    assert actions and all(a.help for a in actions), [a.dest for a in actions if not a.help]


@pytest.mark.parametrize("flag", ["--bc-demos", "--dagger", "--ppo-steps", "--workers", "--seed"])
def test_a_negative_count_exits_2_naming_the_option(flag, capsys):
    from craneassist.cli import main as cli_main

    with pytest.raises(SystemExit) as exc:
        cli_main(["train", flag, "-5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "-5" in err


def test_nothing_to_train_is_refused(tmp_path):
    from craneassist.learning.cli import main

    with pytest.raises(ValueError, match="nothing to train"):
        main(["--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()
