"""``import craneassist``: light, lists its public names, registers the env with gymnasium."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import warnings

import pytest

import craneassist
from craneassist.sim.config import EpisodeConfig
from craneassist.sim.registration import ENV_ID, MAX_EPISODE_STEPS

HEAVY = ("gymnasium", "pybullet", "torch", "pinocchio", "zenoh", "matplotlib", "stable_baselines3")


def _python(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return out.stdout.strip()


def test_import_is_light():
    code = f"import sys, craneassist; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    assert _python(code) == ""


@pytest.mark.parametrize("gym_first", [False, True])
def test_gym_make_works_after_import_craneassist(gym_first):
    pytest.importorskip("gymnasium")
    imports = (
        "import gymnasium as gym; import craneassist"
        if gym_first
        else ("import craneassist; import gymnasium as gym")
    )
    code = f"{imports}; s = gym.spec({ENV_ID!r}); print(s.entry_point, s.max_episode_steps)"
    assert _python(code) == f"craneassist.sim.env:MultiLogGraspEnv {MAX_EPISODE_STEPS}"


def test_time_limit_is_the_episode_length():
    assert MAX_EPISODE_STEPS == EpisodeConfig().steps == 200


def test_env_passes_gymnasiums_checker():
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("pybullet")
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, pile_library="eval")
    try:
        assert env.spec.max_episode_steps == 200
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        assert not caught, [str(w.message) for w in caught]
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_dir_lists_the_public_names_and_subpackages():
    names = dir(craneassist)
    assert set(craneassist.__all__) <= set(names)
    for sub in ("kinematics", "sim", "policies", "vcam", "bridge"):
        assert sub in names
        assert importlib.util.find_spec(f"craneassist.{sub}") is not None
    assert not [n for n in names if n.startswith("_") and n != "__version__"]
    for name in craneassist.__all__:
        assert getattr(craneassist, name) is not None
    assert craneassist.sim.ENV_ID == ENV_ID
    with pytest.raises(AttributeError):
        craneassist.no_such_name  # noqa: B018
