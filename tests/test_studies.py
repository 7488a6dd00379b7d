"""The paper's studies end to end on tiny budgets (real PyBullet, real policies, no mocks)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from craneassist.errors import InvalidInput
from craneassist.studies import noise_eval, observations, perturb, recording, retrain, sensitivity

# difficulty 0 and library piles that the scripted expert grasps: fast, robust episodes
LIB = "eval"


# -- env: the target offset ------------------------------------------------------------
def test_target_offset_shifts_target_and_relative_position():
    from craneassist.sim.env import make_env

    env = make_env(pile_library=LIB)
    try:
        o0, i0 = env.reset(seed=3, options={"difficulty": 0.0, "pile": 0})
        o1, i1 = env.reset(
            seed=3, options={"difficulty": 0.0, "pile": 0, "target_offset": (0.3, -0.2)}
        )
        assert np.allclose(i1["target"][:2] - i0["target"][:2], [0.3, -0.2])
        assert i1["target"][2:] == pytest.approx(i0["target"][2:])
        # same placement, so the grapple is where it was: rel = grapple - target moves by -offset
        assert np.allclose(o1["state"][:2] - o0["state"][:2], [-0.3, 0.2], atol=1e-5)
        assert np.allclose(
            o1["camera"], o0["camera"]
        )  # the camera follows the pile, not the target
        for bad in ((0.1,), (np.nan, 0.0), "ab"):
            with pytest.raises(InvalidInput, match="target_offset"):
                env.reset(seed=3, options={"pile": 0, "target_offset": bad})
    finally:
        env.close()


def test_grid_offsets_even_and_centred():
    g = perturb.grid_offsets(25, 1.0)
    assert g.shape == (625, 2)
    assert np.allclose(g.mean(0), 0.0)
    assert np.abs(g).max() < 0.5
    assert len(np.unique(g[:, 0])) == 25 and np.allclose(np.diff(np.unique(g[:, 0])), 0.04)
    with pytest.raises(InvalidInput):
        perturb.grid_offsets(0, 1.0)


# -- perturb ----------------------------------------------------------------------------
def test_perturb_3x3_grasps_follow_the_offsets(tmp_path):
    kw = dict(pile=0, grid=3, size=1.0, difficulty=0.0, library=LIB, progress=False)
    s1 = perturb.run_study("scripted", tmp_path / "w1", workers=1, **kw)
    assert (tmp_path / "w1" / "perturb.png").stat().st_size > 0
    js = json.loads((tmp_path / "w1" / "perturb.json").read_text())
    assert js["attempts"] == 9 and js["grasp_minus_target"]["n"] == s1["grasp_minus_target"]["n"]
    att = [json.loads(x) for x in (tmp_path / "w1" / "attempts.jsonl").read_text().splitlines()]
    assert sorted(a["key"] for a in att) == list(range(9))
    ok = [a for a in att if a["grasp_xy"] is not None]
    assert len(ok) >= 7
    # the target moved by the offset; the expert follows it, so the grasps spread like the grid
    for a in att:
        assert np.allclose(np.subtract(a["target_xy"], a["base_target_xy"]), a["offset"], atol=2e-4)
    g = np.array([a["grasp_xy"] for a in ok])
    off = np.array([a["offset"] for a in ok])
    assert np.corrcoef(g[:, 0], off[:, 0])[0, 1] > 0.5
    assert np.corrcoef(g[:, 1], off[:, 1])[0, 1] > 0.5
    assert s1["grasp_minus_target"]["within_0.5m_each_axis"] > 0.8


def _attempts(folder: Path) -> dict:
    lines = (folder / "attempts.jsonl").read_text().splitlines()
    return {json.loads(x)["key"]: json.loads(x) for x in lines}


def test_perturb_resume_runs_only_missing_attempts_and_workers_agree(tmp_path):
    kw = dict(pile=2, grid=2, size=0.4, difficulty=0.0, library=LIB, progress=False)
    perturb.run_study("scripted", tmp_path / "w2", workers=2, **kw)
    tmp_path = tmp_path / "w1"
    perturb.run_study("scripted", tmp_path, **kw)
    assert _attempts(tmp_path) == _attempts(tmp_path.parent / "w2")  # same as one worker
    path = tmp_path / "attempts.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])  # torn line
    with pytest.raises(InvalidInput, match="--resume"):
        perturb.run_study("scripted", tmp_path, **kw)
    with pytest.raises(InvalidInput, match="settings"):
        perturb.run_study("scripted", tmp_path, resume=True, **{**kw, "grid": 3})
    perturb.run_study("scripted", tmp_path, resume=True, **kw)
    again = path.read_text().splitlines()
    assert len(again) == 4 and [json.loads(x) for x in again[:2]] == [
        json.loads(x) for x in lines[:2]
    ]
    assert sorted(json.loads(x)["key"] for x in again) == [0, 1, 2, 3]


# -- recording format ---------------------------------------------------------------------
def test_recording_round_trip_with_numpy(tmp_path):
    from craneassist.rollout import episode_specs

    specs = episode_specs(2, 5, (2, 3), 0.0)
    index = recording.record("scripted", tmp_path, specs, {"pile_library": LIB}, show=False)
    assert [r["episode"] for r in index] == [0, 1]
    lines = [json.loads(x) for x in (tmp_path / "index.jsonl").read_text().splitlines()]
    for rec in lines:
        with np.load(tmp_path / "episodes" / f"{rec['key']}.npz") as ep:
            T = rec["T"]
            assert T == rec["steps"]
            assert ep["state"].shape == (T, 16) and ep["action"].shape == (T, 5)
            assert ep["camera"].shape == (T, 2, 64, 64) and list(ep["channels"]) == [
                "depth",
                "grey",
            ]
            assert ep["info_target"].shape == (T, 4) and set(np.unique(ep["info_stage"])) <= {
                1,
                2,
                3,
            }
            assert np.allclose(ep["state"].min(0), rec["state_min"])
            # rel position is grapple - target, as the info says
            assert np.allclose(
                ep["state"][:, :3], ep["info_grapple_pos"] - ep["info_target"][:, :3], atol=1e-4
            )
            assert np.all(np.abs(ep["action"]) <= 1.0)
    with pytest.raises(InvalidInput, match="--resume"):
        recording.record("scripted", tmp_path, specs, {"pile_library": LIB}, show=False)
    assert recording.state_names(16) == list(recording.STATE_NAMES)
    assert recording.state_names(21)[-5:] == [
        "target_angle",
        "joint_a",
        "joint_b",
        "joint_c",
        "joint_d",
    ]


# -- noise-eval ---------------------------------------------------------------------------
def test_noise_eval_large_noise_on_relative_position_costs_return(tmp_path):
    s = noise_eval.run_study(
        "scripted",
        tmp_path,
        episodes=2,
        sigma_episodes=2,
        levels=(-4, 3),
        groups=["rel_pos", "depth"],
        difficulty=0.0,
        logs=(2, 3),
        library=LIB,
        progress=False,
    )
    m = np.array(s["mean_return"])
    assert m.shape == (2, 2)
    sig = json.loads((tmp_path / "sigma.json").read_text())
    assert len(sig["state"]) == 16 and len(sig["camera"]) == 2 and sig["steps"] > 100
    assert all(v > 0 for v in sig["state"][:3])
    # 2^3 sigma on the relative position wrecks the grasp; 2^-4 sigma hardly matters
    assert m[0, 1] < m[0, 0] - 5.0
    assert m[0, 0] > 0.8 * s["baseline"]["mean_return"]
    # the privileged expert never sees the camera: no effect at all
    assert m[1] == pytest.approx([s["baseline"]["mean_return"]] * 2, abs=1e-4)
    assert (tmp_path / "noise_eval.png").stat().st_size > 0
    n_lines = len((tmp_path / "results.jsonl").read_text().splitlines())
    assert n_lines == 2 * (1 + 2 * 2)
    # the table ranks rel_pos (the expert's input) above the camera it never reads
    assert [g for g, _ in noise_eval.ranking(s)] == ["rel_pos", "depth"]
    md = (tmp_path / "noise_eval.md").read_text().splitlines()
    assert md[3].startswith("| rel_pos |") and md[4].startswith("| depth | 0.00 |")
    assert np.isfinite(s["return_se"][0][1])  # 2 episodes: a standard error


def test_noise_eval_resumes_into_a_noisy_episode_on_a_fresh_env(tmp_path):
    kw = dict(
        episodes=1,
        sigma_episodes=1,
        levels=(3,),
        groups=["rotator_angle"],
        difficulty=0.0,
        logs=(2, 2),
        library=LIB,
        progress=False,
        workers=1,
    )
    first = noise_eval.run_study("scripted", tmp_path, **kw)
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # keep only the noise-free baseline: the resumed run's first task is a noisy episode on
    # a fresh env (the noise reads the world's limits, known only after a reset)
    (tmp_path / "results.jsonl").write_text(
        "".join(x + "\n" for x in lines if json.loads(x)["group"] is None)
    )
    again = noise_eval.run_study("scripted", tmp_path, resume=True, **kw)
    assert again["mean_return"] == first["mean_return"]  # the same episode, the same noise
    from craneassist.sim.world import World

    world = World()
    try:
        with pytest.raises(InvalidInput, match="call reset"):
            world.limits  # noqa: B018
    finally:
        world.close()


def test_noisy_policy_noises_only_its_group_and_mirrors_the_target():
    from craneassist.policies.base import Policy

    seen = []

    class Echo(Policy):
        def act(self, obs, info=None):
            seen.append((obs, info))
            from craneassist.kinematics.types import TipCommand

            return TipCommand.zero()

    obs = {"state": np.zeros(16, np.float32), "camera": np.zeros((2, 64, 64), np.float32)}
    info = {"target": np.array([1.0, 2.0, 3.0, 0.0])}
    p = observations.NoisyPolicy(Echo(), {0: 0.5, 1: 0.5}, {1: 0.1}, np.random.default_rng(0))
    p.act(obs, info)
    o, i = seen[-1]
    assert o["state"][0] != 0 and o["state"][1] != 0 and np.all(o["state"][2:] == 0)
    assert np.all(o["camera"][0] == 0) and o["camera"][1].std() == pytest.approx(0.1, rel=0.1)
    assert np.allclose(i["target"][:2], [1.0 - o["state"][0], 2.0 - o["state"][1]])
    assert np.all(obs["state"] == 0) and info["target"][0] == 1.0  # inputs untouched
    with pytest.raises(ValueError, match="unknown observation group"):
        observations.resolve_group("elbow", 16, ["depth", "grey"])


# -- sensitivity --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def random_checkpoint(tmp_path_factory) -> Path:
    """An untrained paper network with a unit-gain action head (so actions vary with the
    observations), saved as a craneassist checkpoint."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.config import TrainConfig, env_config
    from craneassist.learning.ppo import build_model
    from craneassist.sim.env import make_env

    cfg = TrainConfig(pile_library=LIB)
    env = DummyVecEnv([lambda: make_env(env_config(cfg))])
    model = build_model(cfg, env)
    with torch.no_grad():
        torch.nn.init.orthogonal_(model.policy.action_net.weight, gain=1.0)
    path = save_checkpoint(model, tmp_path_factory.mktemp("ckpt") / "random.zip", cfg)
    env.close()
    return path


def test_sensitivity_shapes_zero_noise_and_refusal(tmp_path, random_checkpoint):
    groups = ["rel_x", "load", "grey"]
    kw = dict(episodes=2, groups=groups, difficulty=0.0, logs=(2, 3), library=LIB, progress=False)
    s = sensitivity.run_study(str(random_checkpoint), tmp_path / "a", noise=0.2, **kw)
    m = np.array(s["mean_abs_change"])
    assert m.shape == (3, 5) and np.all(m >= 0)
    assert np.all(m.sum(1) > 1e-4)  # a network that reads its observations moves with them
    assert set(s["by_stage"]) == {"1", "2", "3"} and s["steps"] == sum(s["steps_by_stage"].values())
    assert len(s["range"]["state"]) == 16 and len(s["range"]["camera"]) == 2
    # reuse of the recording: zero noise changes nothing, and more noise changes more
    import shutil

    for name in ("zero", "big"):
        shutil.copytree(tmp_path / "a" / "recording", tmp_path / name / "recording")
    z = sensitivity.run_study(
        str(random_checkpoint), tmp_path / "zero", noise=0.0, resume=True, **kw
    )
    assert np.all(np.array(z["mean_abs_change"]) == 0.0)
    b = sensitivity.run_study(
        str(random_checkpoint), tmp_path / "big", noise=0.8, resume=True, **kw
    )
    assert np.array(b["mean_abs_change"]).sum() > m.sum()
    assert (tmp_path / "a" / "sensitivity.png").stat().st_size > 0
    rows = (tmp_path / "a" / "sensitivity.md").read_text().splitlines()[2:]
    totals = [float(r.split("|")[-3]) for r in rows]  # observations ranked by their sum
    assert len(rows) == 3 and totals == sorted(totals, reverse=True)
    assert totals[0] == pytest.approx(m.sum(1).max(), abs=1e-3)
    with pytest.raises(InvalidInput, match="observation alone"):
        sensitivity.run_study("scripted", tmp_path / "s", **kw)


# -- retrain ------------------------------------------------------------------------------
def test_lessons_passed_counts_advances_and_final_repeats():
    log = [
        {"difficulty": 0.0, "reward": 25},
        {"difficulty": 0.1, "reward": 5},
        {"difficulty": 0.1, "reward": 30},
        {"difficulty": 0.2, "reward": 22},
        {"difficulty": 1.0, "reward": 22},
        {"difficulty": 1.0, "reward": 22},
        {"difficulty": 1.0, "reward": 10},
    ]
    assert retrain.lessons_passed(log, 21.0, window=1) == 5
    assert retrain.lessons_passed(log, 21.0, window=2) == 1  # 1.0: 22, 22 pass once
    assert retrain.lessons_passed([], 21.0, window=1) == 0


def test_retrain_tiny_run_table_and_resume(tmp_path, capsys):
    tiny = [
        "ppo.n_envs=1",
        "ppo.n_steps=100",
        "ppo.batch_size=100",
        "curriculum.eval_every=100",
        "curriculum.eval_episodes=1",
        "curriculum.window=1",
        "curriculum.threshold=-1000",
        "eval_episodes=1",
        "pile_library=eval",
        "difficulty=0.0",
    ]
    s = retrain.run_study(tmp_path, ["-grey"], seeds=1, steps=100, overrides=tiny, progress=False)
    assert [r["variant"] for r in s["rows"]] == ["-grey"]
    assert s["rows"][0]["mean"] == 1.0 and s["rows"][0]["std"] == 0.0  # every evaluation passes
    assert s["rows"][0]["paper_mean"] == 47.0
    assert "| 0 | -grey | 1.0 (0.0) | 1 | 47.0 (30.9) |" in (tmp_path / "retrain.md").read_text()
    assert (tmp_path / "minus_grey" / "seed_0" / "last.zip").exists()
    again = retrain.run_study(
        tmp_path, ["-grey"], seeds=1, steps=100, overrides=tiny, resume=True, progress=False
    )
    assert again["runs"] == s["runs"]  # finished: not trained again
    with pytest.raises(ValueError, match="unknown observation variant"):
        retrain.run_study(tmp_path / "x", ["+elbow"], steps=100)


def test_retrain_by_cloning_scores_success_with_the_variants_observations(tmp_path):
    from craneassist.policies.ppo import read_layout

    tiny = [
        "bc_epochs=2",
        "dagger_episodes=1",
        "dagger_epochs=1",
        "eval_episodes=2",
        "pile_library=eval",
        "difficulty=0.0",
    ]
    kw = dict(seeds=1, overrides=tiny, progress=False, method="clone", demos=2, dagger=1)
    s = retrain.run_study(tmp_path, ["-cameras+target_angle"], **kw)
    (run,) = s["runs"]
    assert run["method"] == "clone" and run["lessons"] == 0  # no curriculum when cloning
    assert run["best_stage"] in ("bc", "dagger 1") and 0.0 <= run["best_success"] <= 1.0
    assert run["steps"] > 0  # env steps the cloning used (demos + DAgger rollouts)
    row = s["rows"][0]
    assert row["success_mean"] == 100.0 * run["final_success"] and row["paper_mean"] == 1.8
    assert run["best_success"] >= run["final_success"]
    md = (tmp_path / "retrain.md").read_text()
    assert "success at d = 0 after cloning" in md and "| 0 | -cameras+target_angle |" in md
    layout = read_layout(tmp_path / retrain.folder_name(run["variant"]) / "seed_0" / "best.zip")
    assert layout["variant"] == "-cameras+target_angle"
    assert layout["channels"] == [] and layout["state"] == 17  # 16 scalars + target angle
    assert (
        retrain.run_study(tmp_path, ["-cameras+target_angle"], resume=True, **kw)["runs"]
        == s["runs"]
    )
    with pytest.raises(ValueError, match="does not go with --method clone"):
        retrain.run_study(tmp_path / "p", ["-grey"], paper=True, method="clone")
    with pytest.raises(ValueError, match="--method must be one of"):
        retrain.run_study(tmp_path / "m", ["-grey"], method="sac")


# -- CLI and Ray --------------------------------------------------------------------------
def exit_code(argv: list[str]) -> int:
    """``craneassist.cli.main(argv)``'s exit code (argparse's refusals exit by SystemExit)."""
    from craneassist.cli import main as cli

    try:
        return cli(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_study_cli_lists_the_studies_and_refuses_bad_input(capsys):
    exit_code(["study"])
    shown = capsys.readouterr()
    for name in ("perturb", "noise-eval", "sensitivity", "retrain"):
        assert name in shown.out + shown.err
    assert exit_code(["study", "perturbb"]) == 2
    assert "perturbb" in capsys.readouterr().err
    assert exit_code(["study", "perturb", "--help"]) == 0
    assert "--ray" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["perturb", "--grid", "0"],
        ["perturb", "--size", "-1"],
        ["perturb", "--workers", "-1"],
        ["noise-eval", "--levels", "x"],
        ["noise-eval", "--episodes", "0"],
        ["sensitivity", "--noise", "-0.1"],
        ["sensitivity", "--logs", "1-9"],
        ["retrain", "--seeds", "0"],
    ],
)
def test_study_options_are_checked_before_any_work(tmp_path, capsys, argv):
    assert exit_code(["study", *argv, "--out", str(tmp_path / "o")]) == 2
    assert argv[1] in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_bad_policy_ends_a_study_at_once_with_one_line(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "craneassist.cli",
        "study",
        "perturb",
        "--policy",
        "nosuch",
        "--grid",
        "2",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        str(tmp_path / "o"),
    ]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 20.0
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("craneassist study perturb: error: unknown policy 'nosuch'"), proc.stderr
    assert "Traceback" not in proc.stderr
    with pytest.raises(InvalidInput, match="checkpoint not found"):
        perturb.run_study(str(tmp_path / "none.zip"), tmp_path / "p", grid=2, workers=2)


def test_workers_0_needs_ray(tmp_path):
    with pytest.raises(InvalidInput, match="--workers must be >= 1 without --ray"):
        perturb.run_study("scripted", tmp_path / "p", grid=1, workers=0, progress=False)


def test_ray_runs_the_same_attempts(tmp_path):
    ray = pytest.importorskip("ray")
    kw = dict(pile=0, grid=2, size=0.6, difficulty=0.0, library=LIB, progress=False)
    perturb.run_study("scripted", tmp_path / "local", workers=1, **kw)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        perturb.run_study("scripted", tmp_path / "ray", workers=2, ray_address="auto", **kw)
    finally:
        ray.shutdown()

    assert _attempts(tmp_path / "local") == _attempts(tmp_path / "ray")
