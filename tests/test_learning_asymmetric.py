"""The asymmetric critic: the value head alone reads the privileged yaw inputs; the actor, its
actions and the checkpoints an agent acts with are those of the plain network."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from craneassist.errors import InvalidInput  # noqa: E402
from craneassist.learning.config import TrainConfig, env_config  # noqa: E402
from craneassist.sim.observation import (  # noqa: E402
    PRIVILEGED_KEY,
    privileged_inputs,
    yaw_error,
)

CFG = TrainConfig(pile_library="eval", asymmetric_critic=True)
PLAIN = replace(CFG, asymmetric_critic=False)


def vec_env(cfg: TrainConfig):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from craneassist.learning.ppo import ppo_env

    return DummyVecEnv([lambda: ppo_env(env_config(cfg), cfg.asymmetric_critic)])


@functools.cache
def model(asymmetric: bool = True, seed: int = 0):
    from craneassist.learning.ppo import build_model

    cfg = replace(CFG if asymmetric else PLAIN, seed=seed)
    return build_model(cfg, vec_env(cfg))


def random_obs(rng: np.random.Generator, n: int, critic: bool = True) -> dict:
    obs = {
        "camera": rng.uniform(0, 1, (n, 2, 64, 64)).astype(np.float32),
        "state": rng.normal(0, 1, (n, 16)).astype(np.float32),
    }
    if critic:
        obs[PRIVILEGED_KEY] = privileged_inputs(rng.uniform(-math.pi, math.pi, n))
    return obs


def actions_and_values(m, obs: dict):
    import torch

    t = {k: torch.as_tensor(v) for k, v in obs.items()}
    with torch.no_grad():
        f = m.policy.extract_features(t)
        latent_pi, latent_vf = m.policy.mlp_extractor(f)
        return (
            m.policy.action_net(latent_pi).numpy(),
            m.policy.value_net(latent_vf).squeeze(-1).numpy(),
        )


def test_the_wrapper_adds_the_yaw_error_the_info_gives():
    from craneassist.sim.env import CriticObservation, make_env

    env = CriticObservation(make_env(env_config(CFG)))
    plain = make_env(env_config(CFG))
    try:
        obs, info = env.reset(seed=5)
        ref, _ = plain.reset(seed=5)
        rng = np.random.default_rng(0)
        for _ in range(6):
            assert env.observation_space.contains(obs)
            np.testing.assert_array_equal(obs["state"], ref["state"])
            np.testing.assert_allclose(
                obs[PRIVILEGED_KEY], privileged_inputs([yaw_error(info)])[0], atol=1e-7
            )
            a = rng.uniform(-1, 1, 5).astype(np.float32)
            obs, *_, info = env.step(a)
            ref, *_ = plain.step(a)
    finally:
        env.close()
        plain.close()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_actor_never_reads_the_privileged_inputs_and_the_critic_does(seed):
    import torch

    rng = np.random.default_rng(seed)
    obs = random_obs(rng, 4)
    other = {**obs, PRIVILEGED_KEY: privileged_inputs(rng.uniform(-math.pi, math.pi, 4))}
    m = model()
    a1, v1 = actions_and_values(m, obs)
    a2, v2 = actions_and_values(m, other)
    np.testing.assert_array_equal(a1, a2)
    assert not np.allclose(v1, v2)
    # acting needs no privileged key: the actor's features are the same without it
    bare = {k: torch.as_tensor(v) for k, v in obs.items() if k != PRIVILEGED_KEY}
    with torch.no_grad():
        a3 = m.policy.action_net(
            m.policy.mlp_extractor.forward_actor(m.policy.extract_features(bare))
        )
    np.testing.assert_array_equal(a1, a3.numpy())


def test_a_plain_clone_goes_into_an_asymmetric_critic_with_its_actions_and_values(tmp_path):
    import torch

    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.learning.ppo import resume_model
    from craneassist.policies.network import reads_privileged

    plain = model(asymmetric=False, seed=3)
    with torch.no_grad():  # a trained-looking clone: no zero weights anywhere
        for p in plain.policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    plain.num_timesteps = 1234
    path = save_checkpoint(plain, tmp_path / "clone.zip", PLAIN)

    class Counter:
        env_steps, round_success = 0, 0.0

    notes: list[str] = []
    cfg = replace(CFG, resume_learning_rate=3e-5)
    asym = resume_model(path, vec_env(cfg), cfg, Counter(), 1, notes.append)
    assert reads_privileged(asym.policy) and asym.num_timesteps == 1234
    assert asym.learning_rate == pytest.approx(3e-5)
    assert any("zero weights" in n for n in notes)
    rng = np.random.default_rng(1)
    obs = random_obs(rng, 8)
    a_plain, v_plain = actions_and_values(
        plain, {k: v for k, v in obs.items() if k != PRIVILEGED_KEY}
    )
    a_asym, v_asym = actions_and_values(asym, obs)
    np.testing.assert_array_equal(a_asym, a_plain)
    np.testing.assert_allclose(v_asym, v_plain, rtol=0, atol=1e-6)

    # an asymmetric checkpoint goes on only as one; a plain run refuses it
    apath = save_checkpoint(asym, tmp_path / "asym.zip", cfg)
    again = resume_model(apath, vec_env(cfg), cfg, Counter(), 1, notes.append)
    np.testing.assert_array_equal(actions_and_values(again, obs)[1], v_asym)
    with pytest.raises(InvalidInput, match="asymmetric_critic=true"):
        resume_model(apath, vec_env(PLAIN), PLAIN, Counter(), 1, notes.append)


def test_an_asymmetric_checkpoint_acts_as_its_actor_without_the_privileged_key(tmp_path):
    from craneassist.learning.checkpoint import save_checkpoint
    from craneassist.policies.ppo import PPOPolicy

    m = model()
    path = save_checkpoint(m, tmp_path / "asym.zip", CFG)
    agent = PPOPolicy.from_checkpoint(path)
    rng = np.random.default_rng(2)
    obs = random_obs(rng, 3, critic=False)
    want, _ = actions_and_values(m, {**obs, PRIVILEGED_KEY: privileged_inputs([0.0, 1.0, 2.0])})
    np.testing.assert_allclose(agent.mean_action(obs), want, atol=1e-5)
    single = {k: v[0] for k, v in obs.items()}
    np.testing.assert_allclose(agent.mean_action(single), want[0], atol=1e-5)
    # SB3's own predict (the curriculum's and the studies' path) fills the key it never reads
    sb3, _ = agent.model.predict(obs, deterministic=True)
    np.testing.assert_allclose(sb3, np.clip(want, -1, 1), atol=1e-5)
    agent.act(single)  # the Policy interface on the env's own observation


def test_the_critic_warm_up_reads_what_the_actor_cannot_see():
    """Returns that depend on the yaw error alone: the asymmetric critic's warm-up explains
    them; the plain critic, on the same random camera and scalars, cannot."""
    from craneassist.learning.imitation import fit_value

    rng = np.random.default_rng(4)
    n = 900
    yaw = rng.uniform(-math.pi, math.pi, n)
    data = {
        "camera": rng.integers(0, 256, (n, 2, 64, 64), dtype=np.uint8),
        "state": rng.normal(0, 1, (n, 16)).astype(np.float32),
        "yaw_err": yaw.astype(np.float32),
        "return": (10.0 + 5.0 * np.cos(2 * yaw)).astype(np.float32),
        "action": np.zeros((n, 5), np.float32),
    }
    fit = {k: v[:700] for k, v in data.items()}
    held = {k: v[700:] for k, v in data.items()}
    explained = {}
    for asymmetric in (True, False):
        m = model(asymmetric, seed=11)
        logs: list[str] = []
        before, after = fit_value(m, fit, held, 30, 64, 3e-3, 0, logs.append)
        assert after <= before
        explained[asymmetric] = 1.0 - after / np.var(held["return"])
    assert explained[True] > 0.8
    assert explained[False] < 0.3


def test_an_asymmetric_critic_needs_the_states_yaw_errors():
    from craneassist.learning.imitation import features

    rng = np.random.default_rng(5)
    data = {
        "camera": rng.integers(0, 256, (3, 2, 64, 64), dtype=np.uint8),
        "state": rng.normal(0, 1, (3, 16)).astype(np.float32),
    }
    assert features(model(False).policy, data).shape == (3, 80)
    with pytest.raises(InvalidInput, match="yaw_err"):
        features(model().policy, data)
    data["yaw_err"] = np.zeros(3, np.float32)
    assert features(model().policy, data).shape == (3, 82)


def test_weights_of_another_network_are_refused_and_nothing_is_loaded():
    import torch

    from craneassist.learning.ppo import build_model, load_policy_weights
    from craneassist.policies.network import NetworkConfig

    target = model(False, seed=7).policy
    before = {k: v.clone() for k, v in target.state_dict().items()}
    cfg = replace(PLAIN, net=NetworkConfig(head=(32, 32)))
    small = build_model(cfg, vec_env(cfg)).policy.state_dict()
    with pytest.raises(InvalidInput, match="another network"):
        load_policy_weights(target, small, "small.zip")
    # an asymmetric critic's wider value layer does not go into a plain network
    with pytest.raises(InvalidInput, match="another network"):
        load_policy_weights(target, model().policy.state_dict(), "asym.zip")
    assert all(torch.equal(before[k], v) for k, v in target.state_dict().items())
