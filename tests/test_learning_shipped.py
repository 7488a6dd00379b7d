"""The shipped agent: it loads, acts deterministically on every CPU and grasps; ensembles of
learned agents."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from craneassist.learning.checkpoint import grip_gain  # noqa: E402
from craneassist.learning.config import TrainConfig, env_config  # noqa: E402
from craneassist.policies import load  # noqa: E402
from craneassist.policies.ppo import shipped_checkpoint  # noqa: E402
from craneassist.sim.env import make_env  # noqa: E402


def test_shipped_agent_loads_and_is_deterministic():
    assert shipped_checkpoint().is_file(), "the package must ship the trained agent"
    pol = load("ppo")
    env = make_env(env_config(TrainConfig(pile_library="eval")))
    obs, info = env.reset(seed=4, options={"difficulty": 1.0})
    cmds = [pol.act(obs) for _ in range(3)]
    assert cmds[0] == cmds[1] == cmds[2]
    a, _ = pol.predict(obs)
    assert a.shape == (5,) and np.all(np.abs(a) <= 1)
    # the cloned network the studies were measured on ships beside it: same layout, other weights
    clone = load("ppo-clone")
    assert clone.layout["stage"] == "dagger 2"
    # the shipped agent is the ensemble of five learned agents distilled into one
    # network, with its DAgger stage and its evaluation of record inside (what the demo compares
    # against the scripted expert)
    assert pol.layout["teacher"].startswith("ensemble of 5: ppo-g16.zip")
    assert pol.layout["stage"].startswith("dagger 5 (runs/agent24-more)")
    assert pol.layout["record"]["episodes"] == 1000 and 0.9 < pol.layout["record"]["success"] <= 1.0
    # its chain started from a network whose grip output is x16 (train --grip-gain),
    # so that it closes at full speed; bc_saturation kept the gain through every refit
    assert grip_gain(pol.layout) == 16.0 and "grip_gain" not in pol.layout
    # and it is in the weights: far from the pile, jaws open, its grip mean lies far beyond the
    # bound (-22 to -27 at seeds 0-7), where the clone's, grip gain 1, lies at about -1
    assert pol.mean_action(obs)[4] < -4 and abs(clone.mean_action(obs)[4]) < 2
    assert {k: clone.layout[k] for k in ("channels", "state")} == {
        k: pol.layout[k] for k in ("channels", "state")
    }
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
    for mkldnn, extra in (
        ("1", {}),
        ("0", {"ONEDNN_MAX_CPU_ISA": "SSE41", "ATEN_CPU_CAPABILITY": "default"}),
    ):
        out = subprocess.run(
            [sys.executable, "-c", _MEAN_SCRIPT, mkldnn],
            capture_output=True,
            text=True,
            env={**os.environ, **extra},
            check=True,
        ).stdout.split()
        runs.append([np.frombuffer(bytes.fromhex(h), np.float32) for h in out])
    (mean_a, f32_a), (mean_b, f32_b) = runs
    assert np.array_equal(
        mean_a, mean_b
    )  # here SB3's float32 actions differ by up to 4e-8 between the two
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
    # 8 episodes must give at least 5 (a clone that does not work, 2.9 %, fails).
    from craneassist.rollout import episode_specs, run_episode

    env = make_env()
    try:
        recs = [run_episode(env, load("ppo"), s) for s in episode_specs(8, 7, (2, 5), 1.0)]
    finally:
        env.close()
    wins = [r for r in recs if r["success"]]
    assert len(wins) >= 5, [(r["success"], r["n_grasped"], r["steps"]) for r in recs]
    assert all(r["n_grasped"] >= 1 for r in wins)


def test_ensemble_drives_the_clipped_mean_of_its_members_unclipped_actions():
    from craneassist.kinematics.types import action_from_command
    from craneassist.policies.ensemble import EnsemblePolicy

    shipped = load("ppo")
    env = make_env(env_config(TrainConfig(pile_library="eval")))
    obs, _ = env.reset(seed=3)
    env.close()
    # one member: that policy's command, exactly
    assert EnsemblePolicy([shipped]).act(obs) == shipped.act(obs)
    # load("a.zip+b.zip") builds one (what eval --policy takes); an expert has no mean action
    two = load(f"{shipped_checkpoint()}+{shipped_checkpoint('ppo_clone.zip')}")
    assert isinstance(two, EnsemblePolicy) and len(two.members) == 2
    assert np.allclose(
        two.mean_action(obs),
        np.clip(
            (shipped.mean_action(obs).astype(float) + load("ppo-clone").mean_action(obs)) / 2, -1, 1
        ),
    )
    with pytest.raises(ValueError, match="scripted has none"):
        load(f"{shipped_checkpoint()}+scripted")

    class Fixed:  # a member whose mean action is given (the law, not the network, is tested)
        def __init__(self, a, tip_speed=shipped.tip_speed):
            self.a, self.tip_speed = np.asarray(a, np.float32), tip_speed

        def mean_action(self, obs):
            return self.a

    # a x16 grip is a vote of 16: one closing member outvotes two opening ones at +-1
    ens = EnsemblePolicy(
        [
            Fixed([0.3, -0.6, 0.9, 2.0, 16.0]),
            Fixed([0.1, 0.0, 0.9, 2.0, -1.0]),
            Fixed([-0.1, 0.3, 0.9, 2.0, -1.0]),
        ]
    )
    got = action_from_command(ens.act(obs), shipped.tip_speed)
    assert np.allclose(got, [0.1, -0.1, 0.9, 1.0, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="tip velocity"):
        EnsemblePolicy([Fixed([0] * 5), Fixed([0] * 5, tip_speed=2 * shipped.tip_speed)])
    with pytest.raises(ValueError, match="one member"):
        EnsemblePolicy([])
