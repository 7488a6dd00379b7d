"""Checkpoints: averaged weights, a scaled grip, the evaluation of record inside."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from learning_helpers import new_model  # noqa: E402

from craneassist.learning.checkpoint import save_checkpoint  # noqa: E402
from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.config import TrainConfig, env_config  # noqa: E402
from craneassist.policies import load  # noqa: E402
from craneassist.policies.ppo import PPOPolicy, read_layout  # noqa: E402
from craneassist.sim.env import make_env  # noqa: E402


def test_averaged_checkpoint_is_the_mean_of_the_weights(tmp_path):
    import torch
    from stable_baselines3 import PPO

    model, cfg = new_model()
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
    assert lay["channels"] == ["depth", "grey"] and lay["averaged"] == [
        f"{tmp_path.name}/a.zip",
        f"{tmp_path.name}/b.zip",
    ]
    pol = load(tmp_path / "soup.zip")
    obs, _ = make_env(env_config(cfg)).reset(seed=0)
    assert pol.act(obs) == pol.act(obs)
    # refused: one checkpoint, a missing one, another observation layout
    with pytest.raises(ValueError, match="2 or more"):
        main(["--average", str(a), "--out", str(tmp_path / "x.zip")])
    with pytest.raises(ValueError, match="not found"):
        main(["--average", str(a), str(tmp_path / "nope.zip"), "--out", str(tmp_path / "x.zip")])
    other, ocfg = new_model(TrainConfig(pile_library="eval", obs_variant="-depth"))
    c = save_checkpoint(other, tmp_path / "c.zip", ocfg)
    with pytest.raises(ValueError, match="trained on observations"):
        main(["--average", str(a), str(c), "--out", str(tmp_path / "x.zip")])
    assert not (tmp_path / "x.zip").exists()
    assert (
        "success" not in lay and "stage" not in lay
    )  # the last one's evaluations are not the soup's


def test_grip_gain_scales_only_the_grip_output(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from craneassist.learning.imitation import GRIP

    model, cfg = new_model()
    a = save_checkpoint(model, tmp_path / "a.zip", cfg, {"stage": "dagger 4", "success": 0.9})
    assert main(["--grip-gain", str(a), "10", "--out", str(tmp_path / "g.zip")]) == 0
    wa, wg = (PPO.load(x).policy.state_dict() for x in (a, tmp_path / "g.zip"))
    for k in wa:
        if k.startswith("action_net."):  # the grip is the last of the 5 actions (GRIP)
            assert GRIP == 4
            assert torch.allclose(wg[k][GRIP], 10 * wa[k][GRIP]) and torch.equal(
                wg[k][:GRIP], wa[k][:GRIP]
            ), k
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
    assert (
        main(["--grip-gain", str(tmp_path / "g.zip"), "0.5", "--out", str(tmp_path / "h.zip")]) == 0
    )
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
    from craneassist.policies.ppo import recorded_success, replace_layout
    from craneassist.rollout.evaluate import main as eval_main

    model, cfg = new_model()
    ckpt = save_checkpoint(model, tmp_path / "agent.zip", cfg, {"stage": "bc", "success": 0.5})
    before = PPOPolicy.from_checkpoint(ckpt).model.policy.state_dict()
    with pytest.raises(ValueError, match="--record needs --policy to be a checkpoint"):
        eval_main(
            ["--policy", "scripted", "--episodes", "1", "--record", "--out", str(tmp_path / "e0")]
        )
    assert (
        eval_main(
            [
                "--policy",
                str(ckpt),
                "--episodes",
                "2",
                "--library",
                "eval",
                "--workers",
                "1",
                "--no-progress",
                "--record",
                "--out",
                str(tmp_path / "e"),
            ]
        )
        == 0
    )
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


def test_stage_evaluation_is_craneassist_eval_on_the_same_piles(tmp_path):
    from craneassist.learning.callbacks import evaluate_success
    from craneassist.rollout.evaluate import evaluate

    model, cfg = new_model()
    ckpt = save_checkpoint(model, tmp_path / "a.zip", cfg)
    cfg = TrainConfig(pile_library="eval", eval_episodes=2, eval_seed=5, difficulty=0.0)
    stage = evaluate_success(ckpt, cfg, workers=1)
    # the stage evaluation's env: the run's, on the held-out library
    env_kwargs = {"config": env_config(cfg, library=cfg.eval_library)}
    ev = evaluate(
        str(ckpt), 2, 5, tmp_path / "e", difficulty=0.0, progress=False, env_kwargs=env_kwargs
    )
    for k in ("episodes", "success_rate", "mean_return", "mean_steps", "by_pile_size"):
        assert stage[k] == ev[k], k
