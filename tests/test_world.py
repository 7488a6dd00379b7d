"""The World step API: resolver-driven tip motion, swing damping, determinism, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import TipCommand
from craneassist.sim.config import ShortcutConfig, SimConfig
from craneassist.sim.world import World

#: the physics shortcuts on
FAST = ShortcutConfig(freeze_logs=True)


@pytest.fixture(scope="module")
def world():
    with World(seed=0) as w:
        yield w


def test_tip_moves_in_commanded_direction(world):
    rng = np.random.default_rng(1)
    for _ in range(8):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        world.reset()
        world.apply(TipCommand(v_tip=0.3 * d))
        world.step()  # the drives take up the command
        p0 = world.state().tip.copy()
        for _ in range(6):
            world.apply(TipCommand(v_tip=0.3 * d))
            s = world.step()
        move = s.tip - p0
        cos = float(move @ d / np.linalg.norm(move))
        assert cos > 0.95, (d, move)
        assert 0.5 < np.linalg.norm(move) / (0.3 * 6 * world.dt) < 1.2


def _peak(x: np.ndarray) -> float:
    return float(np.max(np.abs(x - x.mean())))


@pytest.mark.parametrize("shortcuts", [False, True])
def test_swing_decays_after_sudden_stop(world, shortcuts):
    if shortcuts:
        world = World(SimConfig(shortcuts=FAST))
    s = world.reset()
    assert s.grapple_tilt < 0.01  # starts hanging plumb
    for _ in range(30):  # 1.5 s sideways at 0.5 m/s, then a sudden stop
        world.apply(TipCommand(v_tip=(0.0, 0.5, 0.0)))
        world.step()
    world.apply(TipCommand.zero())
    tilt = np.array([world.step().grapple_tilt for _ in range(120)])
    first, later = _peak(tilt[:20]), _peak(tilt[60:80])
    assert first > 0.03, first  # it did swing
    assert later < 0.5 * first, (first, later)  # halved within 3 s
    assert tilt[-1] < 0.05  # and not frozen at a tilt
    if shortcuts:
        world.close()


def test_same_actions_same_states():
    def run():
        with World(seed=3) as w:
            w.reset()
            w.add_logs([[6.2, 0.0, 0.1, 0, 0, 0, 1], [6.2, 0.2, 0.1, 0, 0, 0, 1]])
            out = []
            for k in range(40):
                w.apply(
                    TipCommand(v_tip=(0.1, 0.05, -0.4), rotate=0.3, grip=-1.0 if k < 20 else 1.0)
                )
                s = w.step()
                out.append(np.concatenate([s.q, s.tip, s.log_poses.ravel(), [s.load]]))
            return np.array(out)

    assert np.array_equal(run(), run())


def test_bad_input_raises(world):
    world.reset()
    with pytest.raises(InvalidInput):
        world.apply((0.0, 0.0, 0.0))
    with pytest.raises(InvalidInput):
        world.add_logs([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="main_boom"):
        world.reset(q0=[0.0, 5.0, 0.0, 0.0])


def test_render_png(world, tmp_path):
    world.reset()
    path = world.render_png(tmp_path / "w.png", size=(64, 48))
    import imageio.v3 as iio

    img = iio.imread(path)
    assert img.shape == (48, 64, 3) and img.std() > 5  # a picture, not a blank frame


def test_joint_targets_stay_within_the_machine_speed(world):
    """The resolver bounds |qdot| by max_joint_speed; the world passes its answer unchanged."""
    vmax = world.config.machine.max_joint_speed
    rng = np.random.default_rng(5)
    world.reset()
    for _ in range(30):
        v = rng.normal(size=3) * rng.choice([0.1, 2.0, 20.0])
        res = world.apply(TipCommand(v_tip=v, rotate=rng.uniform(-1, 1), grip=rng.uniform(-1, 1)))
        assert np.all(np.abs(res.qdot) <= vmax)
        assert np.all(np.abs(world._cmd) <= vmax)
        np.testing.assert_array_equal(world._cmd[:4], res.qdot)
        world.step()


def test_crane_and_resolver_come_from_the_config():
    from dataclasses import replace

    from craneassist.errors import UnknownName
    from craneassist.kinematics.crane_model import bundled_urdf
    from craneassist.kinematics.resolver import ResolverConfig
    from craneassist.sim.config import CraneConfig, SimConfig

    cfg = SimConfig(crane=CraneConfig(urdf=str(bundled_urdf()), solver="daqp"))
    with World(cfg) as w:
        assert w.crane.urdf_path == bundled_urdf()
        assert w.resolver.solver == "daqp"
        assert w.resolver.config.dt == pytest.approx(w.dt)
    slow = SimConfig(machine=replace(SimConfig().machine, max_joint_speed=0.5))
    with World(slow) as w:
        assert w.resolver.config.max_joint_speed == 0.5
        w.reset()
        assert np.max(np.abs(w.apply(TipCommand(v_tip=(0.0, 5.0, 0.0))).qdot)) <= 0.5
    with pytest.raises(InvalidInput, match="max_joint_speed"):
        World(SimConfig(crane=CraneConfig(resolver=ResolverConfig(max_joint_speed=2.0))))
    with pytest.raises(InvalidInput, match="dt"):
        World(SimConfig(crane=CraneConfig(resolver=ResolverConfig(dt=0.01))))
    with pytest.raises(UnknownName):
        World(SimConfig(crane=CraneConfig(solver="nope")))


def test_pybullet_imports_without_its_banner():
    import subprocess
    import sys

    def output(code: str) -> str:
        run = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
        )
        assert run.returncode == 0, run.stderr
        return run.stdout + run.stderr

    if "pybullet build time" not in output("import pybullet"):
        pytest.skip("this pybullet prints no banner")
    quiet = "from craneassist.sim.bullet import import_pybullet; import_pybullet(); print('after')"
    assert output(quiet) == "after\n"
    world = "from craneassist.sim.world import World; World().close(); print('after')"
    assert output(world) == "after\n"


def test_a_frozen_pile_stays_put_until_the_grapple_comes_near():
    from craneassist.sim.library import load_library
    from craneassist.sim.placement import pile_pose

    pile = load_library("eval")[3]
    moved = {}
    for sc in (ShortcutConfig(), FAST):
        with World(SimConfig(shortcuts=sc)) as w:
            pose = pile_pose(
                0.0, np.random.default_rng(0), w.start_tip_xy, w.config, target_xy=pile.target[:2]
            )
            w.reset(pile=pile, pile_pose=pose)
            w.apply(TipCommand.zero())
            first = w.step().log_poses
            for _ in range(20):
                w.apply(TipCommand.zero())
                s = w.step()
            moved[sc.freeze_logs] = float(np.abs(s.log_poses - first).max())
            if not sc.freeze_logs:
                continue
            assert w._shortcuts.frozen == tuple(w.log_ids)
            for _ in range(80):  # down onto the pile
                w.apply(TipCommand(v_tip=(0.0, 0.0, -0.5), grip=-1.0))
                s = w.step()
                if not w._shortcuts.frozen:
                    break
            assert not w._shortcuts.frozen and s.grapple_pos[2] > pose[2] + 0.5  # woken early
    assert moved[True] == 0.0 < moved[False]  # the reference physics creeps, a frozen pile not


def test_shortcut_settings_are_checked():
    with pytest.raises(InvalidInput):
        World(SimConfig(shortcuts=ShortcutConfig(freeze_logs=True, freeze_clearance=-1.0)))


def test_the_crane_can_run_under_its_hydraulic_model():
    from dataclasses import replace

    from craneassist.kinematics.hydraulics import HydraulicModel
    from craneassist.sim.config import CraneConfig, SimConfig
    from craneassist.sim.world import make_crane

    plain = SimConfig()
    _, resolver = make_crane(plain)
    assert resolver.hydraulics is None
    _, resolver = make_crane(replace(plain, crane=CraneConfig(hydraulics="default")))
    assert isinstance(resolver.hydraulics, HydraulicModel)
    crane = resolver.crane
    q = crane.neutral()
    res = resolver.solve(q, np.array([4.0, -3.0, 2.0]))  # far more than the pump gives
    assert res.flow <= resolver.hydraulics.pump_max_flow + 1e-9
    with pytest.raises(InvalidInput, match="bundled crane"):
        make_crane(replace(plain, crane=CraneConfig(urdf=crane.urdf_path, hydraulics="default")))


@pytest.mark.parametrize("physics_hz, substeps", [(40.0, 2), (60.0, 3)])
def test_the_machine_config_sets_the_physics(physics_hz, substeps):
    from dataclasses import replace

    cfg = SimConfig()
    machine = replace(cfg.machine, physics_hz=physics_hz, solver_iterations=37)
    with World(replace(cfg, machine=machine), seed=0) as w:
        w.reset()
        params = w.bullet.getPhysicsEngineParameters(physicsClientId=w.client)
        assert params["fixedTimeStep"] == pytest.approx(1.0 / physics_hz)
        assert params["numSolverIterations"] == 37 and params["numSubSteps"] == 0
        assert w.substeps == substeps
        t0 = w.t
        w.step()
        assert w.t - t0 == pytest.approx(1.0 / machine.control_hz)


def test_physics_rate_must_be_a_multiple_of_the_control_rate():
    from dataclasses import replace

    cfg = SimConfig()
    with pytest.raises(InvalidInput, match="physics_hz"):
        World(replace(cfg, machine=replace(cfg.machine, physics_hz=50.0)))
