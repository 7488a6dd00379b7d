"""The observation layout: one owner of the scalars' names, order and scales, and of the info."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("gymnasium")

from craneassist.errors import InvalidInput, UnknownName  # noqa: E402
from craneassist.sim.config import ObservationConfig  # noqa: E402
from craneassist.sim.observation import (  # noqa: E402
    INFO_FIELDS,
    PAPER_LAYOUT,
    RECORDED_INFO,
    ObservationLayout,
)

VARIANTS = ["", "+target_angle", "+joint_angles", "-depth", "-grey", "-cameras+target_angle"]


def test_paper_layout_is_the_shipped_checkpoints():
    from craneassist.policies.ppo import read_layout, shipped_checkpoint

    rec = read_layout(shipped_checkpoint())
    assert PAPER_LAYOUT.record() == {"channels": rec["channels"], "state": rec["state"]}
    assert PAPER_LAYOUT.record() == {"channels": ["depth", "grey"], "state": 16}
    assert PAPER_LAYOUT.camera_shape == (2, 64, 64)


@pytest.mark.parametrize("variant", VARIANTS)
def test_record_round_trip(variant):
    layout = ObservationLayout.from_config(ObservationConfig.variant(variant))
    assert ObservationLayout.from_record(layout.record()) == layout
    assert layout.scalars[:16] == PAPER_LAYOUT.scalars
    assert len(layout.scales) == layout.n_state


def test_variant_sizes_and_names():
    ta = ObservationLayout.from_config(ObservationConfig(target_angle=True, joint_angles=True))
    assert ta.n_state == 21
    assert ta.index("target_angle") == 16
    assert ta.group("joints") == slice(17, 21)
    assert ObservationLayout.from_config(ObservationConfig(depth=False)).channels == ("grey",)
    assert (
        ObservationLayout.from_config(ObservationConfig(depth=False, grey=False)).camera_shape
        is None
    )
    with pytest.raises(UnknownName):
        PAPER_LAYOUT.index("nope")
    with pytest.raises(UnknownName):
        PAPER_LAYOUT.group("nope")
    with pytest.raises(InvalidInput):
        ObservationLayout.from_record({"channels": [], "state": 18})
    with pytest.raises(InvalidInput):
        ObservationLayout(("a", "b"), (1.0,))
    with pytest.raises(InvalidInput):
        ObservationLayout(("a",), (1.0,), channels=("grey", "depth"))


def test_network_and_servo_read_the_layout():
    pytest.importorskip("torch")
    from craneassist.policies import servo
    from craneassist.policies.network import NetworkConfig

    # the fixed input scaling the shipped network was trained with
    assert NetworkConfig().state_scale == (0.2,) * 3 + (1 / 3,) * 4 + (1.0,) * 8 + (1 / 3,)
    assert NetworkConfig().state_scale == PAPER_LAYOUT.scales
    assert (servo.REL, servo.VEL) == (slice(0, 3), slice(3, 6))
    assert (servo.ROTATOR, servo.JAW, servo.JAW_SPEED, servo.LOAD) == (7, 13, 14, 15)


@pytest.fixture(scope="module")
def env_steps():
    from craneassist.sim.env import MultiLogGraspEnv

    env = MultiLogGraspEnv(obs=ObservationConfig(target_angle=True, joint_angles=True))
    obs, info = env.reset(seed=3, options={"n_logs": 2})
    out = [(obs, info)]
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.5, -0.3, -0.4, 0.2, -1.0]))
        out.append((obs, info))
    yield env, out
    env.close()


def test_env_state_follows_the_layout(env_steps):
    env, steps = env_steps
    L = env.obs_layout
    assert env.observation_space["state"].shape == (L.n_state,)
    assert env.observation_space["camera"].shape == L.camera_shape
    for obs, info in steps:
        s = obs["state"].astype(float)
        rel = info["grapple_pos"] - info["target"][:3]
        np.testing.assert_allclose(s[L.group("rel")], rel, atol=1e-5)
        np.testing.assert_allclose(s[L.group("vel")], info["grapple_vel"], atol=1e-5)
        assert s[L.index("speed")] == pytest.approx(np.linalg.norm(info["grapple_vel"]), abs=1e-5)
        assert s[L.index("jaw_opening")] == pytest.approx(info["jaw_open_fraction"], abs=1e-6)
        yaw_err = np.angle(np.exp(2j * (info["grapple_yaw"] - info["target"][3]))) / 2
        assert s[L.index("target_angle")] == pytest.approx(yaw_err / (np.pi / 2), abs=1e-5)
        q = env.world.state().q
        lo, hi = env.world.crane.lower, env.world.crane.upper
        if obs is steps[-1][0]:
            np.testing.assert_allclose(
                s[L.group("joints")], 2 * (q - lo) / (hi - lo) - 1, atol=1e-5
            )


def test_info_fields_describe_the_env_info(env_steps):
    _, steps = env_steps
    for _, info in steps:
        assert set(info) <= set(INFO_FIELDS)
        assert set(INFO_FIELDS) - set(info) == {"is_success"}
        for k, v in info.items():
            f = INFO_FIELDS[k]
            if v is None or f.shape is None:
                continue
            assert np.shape(v) == f.shape, k
    assert RECORDED_INFO[:2] == ("stage", "n_grasped")
    assert "log_poses" not in RECORDED_INFO
