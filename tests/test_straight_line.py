"""The straight-line study: a 3 m tip move at full demand in PyBullet, coordinated under the
hydraulic model and with per-joint clipping."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

import craneassist as ca
from craneassist.errors import InvalidInput
from craneassist.kinematics.hydraulics import HydraulicModel
from craneassist.studies import straight_line as sl

HYD = HydraulicModel.default()


@pytest.fixture(scope="module")
def study():
    return sl.run_study()


@pytest.mark.parametrize("name", sorted(sl.MOVES))
def test_the_coordinated_move_stays_within_2_cm_of_the_line(study, name):
    res = study[name]
    c, p = res["coordinated"], res["per_joint"]
    assert c["completed"] and c["max_cross"] < 0.02
    assert max(c["along"]) >= res["move"]["length"]
    # at full demand the pump is used to its limit, never beyond
    assert max(c["flow"]) == pytest.approx(HYD.pump_max_flow, rel=1e-6)
    assert max(c["flow"]) <= HYD.pump_max_flow + 1e-9
    assert min(c["scale"]) < 0.6  # the demand is far beyond what the pump feeds
    assert c["held_back"]["pump_flow"] == 1.0  # every tick slowed, the pump among the reasons
    # the uncoordinated crane bends off the line, by far more
    assert p["max_cross"] > 5 * c["max_cross"] and p["max_cross"] > 0.1
    assert max(f for f in p["flow"]) <= HYD.pump_max_flow + 1e-9


def test_in_the_lift_the_pump_alone_holds_the_command_back(study):
    assert study["lift"]["coordinated"]["held_back"] == {"pump_flow": 1.0}


def test_per_joint_clipping_saturates_each_cylinder_on_its_own():
    crane = ca.CraneModel.default()
    plain = ca.CartesianResolver(crane)
    clip = sl.PerJointClipping(crane, HYD)
    rng = np.random.default_rng(0)
    stalled = 0
    for _ in range(300):
        q = rng.uniform(crane.lower, crane.upper)
        v = rng.normal(size=3) * 2.0
        ref, res = plain.solve(q, v), clip.solve(q, v)
        vmax = np.array(HYD.joint_speed_limits(q))
        assert np.all(np.abs(res.qdot) <= vmax + 1e-12)
        assert res.flow == pytest.approx(HYD.flow(q, res.qdot.tolist()))
        assert res.flow <= HYD.pump_max_flow + 1e-9
        np.testing.assert_allclose(res.v_tip, crane.tip_jacobian(q) @ res.qdot, atol=1e-12)
        # each joint only slows down (or stays), in its own direction
        assert np.all(res.qdot * ref.qdot >= 0.0) and np.all(np.abs(res.qdot) <= np.abs(ref.qdot))
        # where the pump is short, the main boom, fed last, gets less than its cylinder allows
        if res.flow >= HYD.pump_max_flow - 1e-9:
            stalled += abs(res.qdot[1]) < abs(np.clip(ref.qdot, -vmax, vmax)[1])
    assert stalled > 10
    with pytest.raises(InvalidInput, match="order"):
        sl.PerJointClipping(crane, HYD, order=(0, 1, 2))


def _args(tmp_path, *argv):
    parser = argparse.ArgumentParser()
    sl.configure(parser)
    return parser.parse_args(["--out", str(tmp_path), *argv])


def test_the_command_writes_its_figures_and_plot(tmp_path, capsys):
    assert sl.run(_args(tmp_path, "--move", "lift", "--length", "1.0")) == 0
    data = json.loads((tmp_path / "straight_line.json").read_text())
    assert list(data) == ["lift"] and data["lift"]["move"]["length"] == 1.0
    assert (tmp_path / "straight_line.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "lift, coordinated" in out and "per-joint clipping" in out


def test_a_move_of_ones_own_and_bad_ones(tmp_path):
    args = _args(tmp_path, "--start-q", "0", "0.7", "-1.5", "1.2", "--direction", "0", "0", "1")
    args.length = 0.5
    assert sl.run(args) == 0
    assert list(json.loads((tmp_path / "straight_line.json").read_text())) == ["custom"]
    with pytest.raises(InvalidInput, match="--direction"):
        sl.run(_args(tmp_path, "--start-q", "0", "0.7", "-1.5", "1.2"))
    with pytest.raises(InvalidInput, match="non-zero"):
        sl.run(_args(tmp_path, "--direction", "0", "0", "0"))
    with pytest.raises(InvalidInput, match="finite"):
        sl.run(_args(tmp_path, "--direction", "nan", "0", "1"))
    with pytest.raises(InvalidInput, match="--move"):
        sl.run(_args(tmp_path, "--move", "lift", "--direction", "0", "0", "1"))
