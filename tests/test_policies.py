"""Policy registry and plugins: names, entry points, bounded commands."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import craneassist as ca
from craneassist.kinematics.types import action_from_command, command_from_action
from craneassist.policies import Policy, available, load, register


def test_unknown_policy_suggests_the_nearest_name():
    with pytest.raises(ValueError, match="Did you mean 'scripted'"):
        load("scriptd")


def test_missing_checkpoint_path_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="checkpoint not found"):
        load(tmp_path / "nope.zip")


def test_register_and_load_a_plugin():
    class Forward(Policy):
        def act(self, obs, info=None):
            return ca.TipCommand(v_tip=(0.3, 0.0, 0.0))

    register("test-forward", Forward, overwrite=True)
    pol = load("test-forward")
    assert pol.name == "test-forward"
    assert np.allclose(pol.act(None).v_tip, (0.3, 0.0, 0.0))
    action, state = pol.predict(None)
    assert state is None and action.shape == (5,) and action[0] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="already registered"):
        register("test-forward", Forward)
    assert "test-forward" in available()


def test_factory_must_return_a_policy():
    register("test-bad", lambda: object(), overwrite=True)
    with pytest.raises(ValueError, match="not a Policy"):
        load("test-bad")


def test_entry_point_group_is_read_when_a_name_is_missing(monkeypatch):
    from importlib import metadata

    from craneassist.policies import registry

    class EP:
        name = "test-ep"
        value = "craneassist.policies.base:ZeroPolicy"

    def fake_entry_points(group=None):
        return [EP()] if group == registry.ENTRY_POINT_GROUP else []

    monkeypatch.setattr(metadata, "entry_points", fake_entry_points)
    pol = load("test-ep")
    assert pol.name == "test-ep" and pol.act(None) == ca.TipCommand.zero()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=5, max_size=5), st.floats(0.1, 3.0))
def test_action_command_round_trip(a, speed):
    cmd = command_from_action(a, speed)
    assert np.all(np.abs(cmd.v_tip) <= speed + 1e-12)
    assert np.allclose(action_from_command(cmd, speed), a, atol=1e-6)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [np.nan, 0, 0, 0, 0], [2, 0, 0, 0, 0]])
def test_bad_actions_raise(bad):
    with pytest.raises(ValueError):
        command_from_action(bad)


def test_tip_command_validates():
    with pytest.raises(ValueError, match="rotate"):
        ca.TipCommand(rotate=1.5)
    with pytest.raises(ValueError, match="shape"):
        ca.TipCommand(v_tip=(0, 0))
    with pytest.raises(ValueError, match="finite"):
        ca.TipCommand(v_tip=(0, np.inf, 0))


def test_the_documented_policy_names_are_registered():
    # the README's policy table: what a user may pass to load() or --policy by name
    assert {"zero", "scripted", "servo", "ppo", "ppo-clone"} <= set(available())
    assert load("zero").act(None) == ca.TipCommand.zero()
