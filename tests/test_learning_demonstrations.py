"""Teacher-labelled episodes: relabelling, other teachers, ensembles that teach and drive."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from learning_helpers import cli_args, new_model  # noqa: E402

from craneassist.learning.checkpoint import save_checkpoint  # noqa: E402
from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.config import TrainConfig, apply_overrides, env_config  # noqa: E402
from craneassist.learning.demonstrations import make_expert, relabel, rollouts, stack  # noqa: E402
from craneassist.learning.imitation import behaviour_clone  # noqa: E402
from craneassist.policies import load  # noqa: E402
from craneassist.policies.servo import PHASES  # noqa: E402
from craneassist.sim.env import make_env  # noqa: E402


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


def test_teacher_ensemble_distils_its_members_into_one_network(tmp_path):
    from stable_baselines3 import PPO

    from craneassist.learning.demonstrations import (
        ensemble_labels,
        load_demonstrations,
        save_demonstrations,
    )
    from craneassist.learning.imitation import mean_actions
    from craneassist.policies.ensemble import ensemble_mean
    from craneassist.policies.ppo import require_layout

    cfg = TrainConfig(pile_library="eval")
    data = stack(rollouts(env_config(cfg), [3, 4], 0.0, 0.99, workers=1))
    save_demonstrations(tmp_path / "d.npz", data, 100)
    members = []
    for seed in (0, 1):  # two members fitted apart: their means differ
        model, _ = new_model(cfg)
        behaviour_clone(model, data, epochs=2, batch=64, lr=1e-3, value_weight=0.0, seed=seed)
        members.append(save_checkpoint(model, tmp_path / f"m{seed}.zip", cfg))
    each = [mean_actions(PPO.load(m), data) for m in members]
    labels = ensemble_labels(members, data)
    assert np.allclose(labels, ensemble_mean(each), atol=1e-6) and np.abs(labels).max() <= 1.0
    assert not np.allclose(each[0], each[1], atol=1e-3)
    out = tmp_path / "run"
    assert (
        main(
            cli_args(
                "--out",
                str(out),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                "bc_epochs=15",
                "--set",
                f"teacher_ensemble={json.dumps([str(m) for m in members])}",
                "--set",
                "eval_episodes=1",
                "--set",
                "dagger=1",
                "--set",
                "dagger_episodes=2",
                "--set",
                "ensemble_drives=0.5",
                skip=("bc_epochs", "eval_episodes", "dagger_episodes"),
            )
        )
        == 0
    )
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
        main(
            cli_args(
                "--out",
                str(tmp_path / "bad"),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                f"teacher_ensemble={json.dumps([str(tmp_path / 'none.zip')])}",
            )
        )
    assert not (tmp_path / "bad" / "bc.zip").exists()
    with pytest.raises(ValueError, match="checkpoint paths"):
        main(
            cli_args(
                "--out",
                str(tmp_path / "bad"),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                "teacher_ensemble=[3]",
            )
        )
    with pytest.raises(ValueError, match="needs bc_data"):
        main(
            cli_args(
                "--out",
                str(tmp_path / "bad2"),
                "--ppo-steps",
                "500",
                "--set",
                f"teacher_ensemble={json.dumps([str(members[0])])}",
            )
        )
    # ensemble_drives: a share in [0, 1], and only of an ensemble's rounds
    with pytest.raises(ValueError, match="share in"):
        main(
            cli_args(
                "--out",
                str(tmp_path / "bad3"),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                f"teacher_ensemble={json.dumps([str(members[0])])}",
                "--set",
                "ensemble_drives=1.5",
            )
        )
    with pytest.raises(ValueError, match="needs teacher_ensemble"):
        main(
            cli_args(
                "--out",
                str(tmp_path / "bad4"),
                "--set",
                f"bc_data={tmp_path / 'd.npz'}",
                "--set",
                "ensemble_drives=0.5",
            )
        )
    assert not (tmp_path / "bad3").exists() or not list((tmp_path / "bad3").glob("*.zip"))

    # an episode the driver drives follows it: its mean action, state for state
    ecfg = env_config(cfg)
    driven = rollouts(
        ecfg, [5], 0.0, 0.99, 1, str(members[1]), expert_drives=[True], driver=str(members[0])
    )[0]
    env, policy, states = make_env(ecfg), load(str(members[0])), []
    obs, _ = env.reset(seed=5, options={"difficulty": 0.0})
    done = False
    while not done:
        states.append(obs["state"])
        obs, _, term, trunc, _ = env.step(np.clip(policy.mean_action(obs), -1, 1))
        done = term or trunc
    env.close()
    assert np.array_equal(driven["state"], np.stack(states).astype(np.float32))
    by_two = rollouts(
        ecfg,
        [5],
        0.0,
        0.99,
        1,
        str(members[0]),
        expert_drives=[True],
        driver=f"{members[0]}+{members[1]}",
    )[0]
    m = min(len(driven["state"]), len(by_two["state"]))
    assert not np.allclose(by_two["state"][:m], driven["state"][:m], atol=0.05)
    assert len(by_two["action"]) == len(by_two["state"]) and np.abs(by_two["action"]).max() <= 1.0
    with pytest.raises(ValueError):
        rollouts(ecfg, [5], 0.0, 0.99, 1, driver=str(tmp_path / "none.zip"))


def test_labelled_episodes_do_not_depend_on_the_number_of_workers():
    ecfg = env_config(TrainConfig(pile_library="eval"))
    one = rollouts(ecfg, [3, 4, 5], 0.0, 0.99, workers=1)
    two = rollouts(ecfg, [3, 4, 5], 0.0, 0.99, workers=2)
    assert [e["steps"] for e in one] == [e["steps"] for e in two]
    for a, b in zip(one, two):
        for k in ("camera", "state", "action", "return", "yaw_err"):
            assert np.array_equal(a[k], b[k]), k
        assert a["success"] == b["success"] and a["steps"] == len(a["state"])
    # the returns are the rewards discounted at gamma: each one the reward plus gamma times the next
    env = make_env(ecfg)
    obs, info = env.reset(seed=3, options={"difficulty": 0.0})
    teacher, rewards, done = make_expert("servo"), [], False
    while not done:
        obs, r, term, trunc, info = env.step(env.action_from_command(teacher.act(obs, info)))
        rewards.append(r)
        done = term or trunc
    env.close()
    ret = one[0]["return"]
    assert len(rewards) == len(ret)
    assert np.allclose(ret[:-1], np.float32(rewards[:-1]) + 0.99 * ret[1:], atol=1e-4)
    assert np.isclose(ret[-1], rewards[-1])
