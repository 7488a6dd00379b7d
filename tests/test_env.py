"""The grasping environment: API conformance, determinism, reward terms, the expert."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import craneassist  # noqa: F401  (registers the env)
from craneassist.policies import load
from craneassist.sim.config import EnvConfig, ObservationConfig, RewardConfig
from craneassist.sim.env import make_env, observation_layout
from craneassist.sim.registration import ENV_ID
from craneassist.sim.reward import is_success, open_fraction, stage_reward, target_reward

VARIANTS = ["", "+target_angle", "+joint_angles", "-depth", "-grey", "-cameras+target_angle"]
RC = RewardConfig()


@pytest.fixture(scope="module")
def env():
    e = make_env(EnvConfig(pile_library="eval"))
    yield e
    e.close()


def run(env, policy, seed, options, max_steps=None):
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    traj = []
    done = False
    while not done:
        a = env.action_from_command(policy.act(obs, info))
        obs, r, term, trunc, info = env.step(a)
        traj.append((obs, r, info))
        done = term or trunc or (max_steps is not None and len(traj) >= max_steps)
    return traj


@pytest.mark.parametrize("variant", VARIANTS)
def test_check_env_passes_on_every_variant(variant):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    e = gym.make(
        ENV_ID, config=EnvConfig(obs=ObservationConfig.variant(variant), pile_library="eval")
    )
    try:
        check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped, warn=False)
        obs, _ = e.reset(seed=3)
        lay = observation_layout(ObservationConfig.variant(variant))
        assert obs["state"].shape == (lay["state"],)
        if lay["channels"]:
            assert obs["camera"].shape == (len(lay["channels"]), 64, 64)
        else:
            assert "camera" not in obs
    finally:
        e.close()


def test_observation_is_the_papers(env):
    obs, info = env.reset(seed=1, options={"difficulty": 1.0})
    s = obs["state"]
    assert s.shape == (16,) and s.dtype == np.float32
    # the first three scalars are the grapple's position relative to the target
    assert np.allclose(s[:3], np.clip(info["grapple_pos"] - info["target"][:3], -10, 10), atol=1e-5)
    assert np.all(np.abs(s[6:14]) <= 1.0)  # rotator, swing and jaw terms scaled to [-1, 1]
    cam = obs["camera"]
    assert cam.shape == (2, 64, 64) and cam.min() >= 0 and cam.max() <= 1
    assert cam[0].std() > 0  # the pile shows in depth


def test_same_seed_same_trajectory(env):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, 5)).astype(np.float32)

    def roll():
        obs, _ = env.reset(seed=11, options={"difficulty": 0.5})
        out = [obs["state"].copy()]
        for a in actions:
            obs, r, *_ = env.step(a)
            out.append(np.concatenate([obs["state"], [r], obs["camera"].ravel()[::97]]))
        return out

    a, b = roll(), roll()
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_reset_options_are_validated(env):
    with pytest.raises(ValueError, match="difficulty"):
        env.reset(seed=0, options={"difficulty": 1.5})
    with pytest.raises(ValueError, match="n_logs"):
        env.reset(seed=0, options={"n_logs": 7})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"dificulty": 0.5})
    with pytest.raises(ValueError, match="pile index"):
        env.reset(seed=0, options={"pile": 10_000})
    obs, info = env.reset(seed=0, options={"n_logs": 4})
    assert info["n_logs"] == 4
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0, 0, 0, 0]))


@settings(max_examples=100, deadline=None)
@given(st.floats(0, 3), st.integers(1, 5))
def test_target_reward_formula(x, n):
    expected = 25 * math.exp(-0.5 * (x / 0.5) ** 2) + 1.12 * n
    assert target_reward(x, n, RC) == pytest.approx(expected)


def test_success_needs_logs_stage_3_and_the_lift():
    assert is_success(2, 3, 1.1, 1.1)
    assert not is_success(0, 3, 1.2, 1.1)
    assert not is_success(2, 2, 1.2, 1.1)
    assert not is_success(2, 3, 1.0, 1.1)
    assert open_fraction(-0.1, 0.683) == 0.0 and open_fraction(0.8, 0.683) == 1.0
    assert open_fraction(0.3415, 0.683) == pytest.approx(0.5)


def test_stage_reward_rises_through_the_stages():
    s1 = stage_reward(2.0, 0.5, 0.5, 0, 0.0, 1.1, RC)
    s1_better = stage_reward(0.5, 0.0, 1.0, 0, 0.0, 1.1, RC)
    s2 = stage_reward(0.2, 0.0, 0.3, 0, 0.0, 1.1, RC)
    s3 = stage_reward(0.2, 0.0, 0.1, 2, 0.5, 1.1, RC)
    s3_up = stage_reward(0.2, 0.0, 0.1, 2, 1.1, 1.1, RC)
    assert [s[0] for s in (s1, s2, s3)] == [1, 2, 3]
    assert s1[1] < s1_better[1] <= 1.0 < s2[1] <= 2.0 < s3[1] < s3_up[1] == 3.0


def test_scripted_episode_climbs_the_stages_and_succeeds(env):
    traj = run(env, load("scripted"), 5, {"difficulty": 0.0, "pile": 0})
    stages = [info["stage"] for _, _, info in traj]
    guide = [info["r_guide"] for _, _, info in traj]
    assert stages[0] == 1 and max(stages) == 3
    first3 = stages.index(3)
    assert np.mean(guide[first3:]) > np.mean(
        guide[: max(1, stages.index(2) if 2 in stages else first3)]
    )
    last = traj[-1][2]
    assert last["is_success"] and last["r_target"] > 20


def test_energy_term_is_negative_and_grows_with_speed(env):
    def energy(scale):
        env.reset(seed=2, options={"difficulty": 0.0, "pile": 0})
        tot = 0.0
        for k in range(30):
            a = np.array([scale, scale * 0.5 * (-1) ** (k // 10), scale * 0.3, 0, 0], np.float32)
            _, _, _, _, info = env.step(a)
            assert info["r_energy"] <= 0.0
            tot += info["r_energy"]
        return tot

    slow, fast = energy(0.2), energy(0.9)
    assert fast < slow < 0.0


def test_every_registered_policy_emits_finite_in_bounds_commands(env):
    for name in ("zero", "scripted"):
        pol = load(name)
        obs, info = env.reset(seed=7, options={"pile": 3})
        for _ in range(30):
            cmd = pol.act(obs, info)
            a = env.action_from_command(cmd)
            assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
            obs, _, term, trunc, info = env.step(a)
            if term or trunc:
                break


def test_generated_piles_are_cached_without_changing_an_episode(monkeypatch):
    """A fresh pile is generated once per (seed, size); replaying it (the studies do, 145
    times per pile in noise-eval) gives the same episode as generating it again."""
    import craneassist.sim.piles as piles

    calls = []
    real = piles.generate_pile

    def counting(*a, **k):
        calls.append(a[:2])
        return real(*a, **k)

    monkeypatch.setattr(piles, "generate_pile", counting)
    monkeypatch.setattr("craneassist.sim.env.PILE_CACHE_SIZE", 2)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (25, 5)).astype(np.float32)

    def roll(e, seed, n_logs):
        obs, _ = e.reset(seed=seed, options={"n_logs": n_logs})
        out = [obs["state"].copy(), obs["camera"].copy()]
        for a in actions:
            obs, r, *_ = e.step(a)
            out += [obs["state"].copy(), np.float32(r)]
        return out

    cached, fresh = make_env(), make_env()
    try:
        first = roll(cached, 21, 2)
        again = roll(cached, 21, 2)
        assert len(calls) == 1  # the second reset used the cache
        for x, y in zip(first, again):
            assert np.array_equal(x, y)
        other = roll(cached, 22, 3)
        assert len(calls) == 2 and not np.array_equal(other[0], first[0])
        roll(cached, 23, 2)  # a third pile evicts the oldest (seed 21) from a cache of 2
        roll(cached, 21, 2)
        assert len(calls) == 4
        for x, y in zip(first, roll(fresh, 21, 2)):  # a separate env generating it anew
            assert np.array_equal(x, y)
    finally:
        cached.close()
        fresh.close()


def test_the_scripted_expert_grasps_with_the_pile_frozen_until_it_comes_near():
    from dataclasses import replace

    from craneassist.rollout import episode_specs
    from craneassist.sim.config import ShortcutConfig

    cfg = EnvConfig(pile_library="eval")
    cfg = replace(cfg, sim=replace(cfg.sim, shortcuts=ShortcutConfig(freeze_logs=True)))
    env = make_env(cfg)
    policy = load("scripted")
    try:
        specs = episode_specs(9, 1, (2, 5), 1.0)
        wins = 0
        for i in (1, 5, 8):
            obs, info = env.reset(seed=specs[i].pile_seed, options={"pile": i})
            assert env.world._shortcuts.frozen  # asleep from the reset
            policy.reset()
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(env.action_from_command(policy.act(obs, info)))
                done = term or trunc
            assert not env.world._shortcuts.frozen  # woken on the way down
            wins += bool(info["is_success"])
        assert wins >= 2
    finally:
        env.close()
