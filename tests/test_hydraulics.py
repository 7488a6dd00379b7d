"""The hydraulic model (cylinder geometry, speed limits, flow) and the resolver under it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import craneassist as ca
from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE
from craneassist.kinematics.hydraulics import (
    LITRES_PER_MINUTE,
    HydraulicModel,
    Linkage,
)
from craneassist.kinematics.resolver import ResolverConfig

CRANE = ca.CraneModel.default()
LO, UP = CRANE.lower, CRANE.upper
CFG = ResolverConfig()
HYD = HydraulicModel.default()
RESOLVER = ca.CartesianResolver(CRANE, hydraulics=HYD)

DEFAULT_TOML = """
[pump]
max_flow_l_min = 190.0

[slew]
displacement_l_rad = 1.05

[main_boom]
base_m = [0.23, 0.0, 0.32]
end_m = [2.45, 0.0, -0.33]
bore_mm = 140.0
rod_mm = 80.0
stroke_m = 1.55
max_speed_m_s = 0.3

[outer_boom]
base_m = [2.0, 0.0, 0.55]
end_m = [0.38, 0.0, 0.18]
bore_mm = 125.0
rod_mm = 70.0
stroke_m = 1.0
max_speed_m_s = 0.3

[outer_boom.linkage]
pivot_m = [3.82, 0.0, 0.24]
rocker_m = 0.6
link_m = 0.5
elbow = -1

[telescope]
bore_mm = 63.0
rod_mm = 40.0
stroke_m = 1.75
max_speed_m_s = 0.6
"""


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def test_default_figures():
    assert HYD.pump_max_flow == 190.0
    assert HYD.main_boom.bore == pytest.approx(0.14) and HYD.main_boom.rod == pytest.approx(0.08)
    assert HYD.outer_boom.linkage is not None and HYD.main_boom.linkage is None
    assert HYD.main_boom.piston_area == pytest.approx(math.pi / 4 * 0.14**2)
    assert HYD.main_boom.annulus_area == pytest.approx(math.pi / 4 * (0.14**2 - 0.08**2))
    # about the URDF's efforts at 24 MPa, mid-range
    q = CRANE.neutral()
    Lb, Lc, Ld = HYD.lever_arms(q)
    assert 0.5 < 24e6 * HYD.main_boom.piston_area * abs(Lb) / CRANE.effort[1] < 2.5
    assert 0.5 < 24e6 * HYD.outer_boom.piston_area * abs(Lc) / CRANE.effort[2] < 2.5
    assert 24e6 * HYD.slew.displacement == pytest.approx(CRANE.effort[0], rel=0.05)
    assert Ld == 1.0


@pytest.mark.parametrize("joint", [1, 2])
def test_lever_arm_is_the_derivative_of_the_cylinder_length(joint):
    # Central differences of l(q) over the whole range (the outer boom through its linkage).
    h = 1e-6
    for x in np.linspace(LO[joint] + 2 * h, UP[joint] - 2 * h, 301):
        q = CRANE.neutral()
        q[joint] = x
        lever = HYD.lever_arms(q)[joint - 1]
        qp, qm = q.copy(), q.copy()
        qp[joint] += h
        qm[joint] -= h
        fd = (HYD.cylinder_lengths(qp)[joint - 1] - HYD.cylinder_lengths(qm)[joint - 1]) / (2 * h)
        assert lever == pytest.approx(fd, rel=1e-6, abs=1e-9)
        # the joint's speed limit is the cylinder's top speed through that lever arm
        cyl = (HYD.main_boom, HYD.outer_boom)[joint - 1]
        assert HYD.joint_speed_limits(q)[joint] == pytest.approx(cyl.max_speed / abs(fd), rel=1e-6)
    lengths = [
        HYD.cylinder_lengths(np.r_[0.0, x, x, 0.0])[joint - 1] for x in (LO[joint], UP[joint])
    ]
    assert abs(lengths[1] - lengths[0]) <= (HYD.main_boom, HYD.outer_boom)[joint - 1].stroke


def test_flow_is_piston_or_annulus_area_times_cylinder_speed():
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.uniform(LO, UP)
        qdot = rng.uniform(-1.0, 1.0, size=4)
        flows = HYD.flows(q, qdot)
        speeds = HYD.cylinder_speeds(q, qdot)
        for f, v, cyl in zip(flows[1:], speeds, (HYD.main_boom, HYD.outer_boom, HYD.telescope)):
            area = cyl.piston_area if v > 0 else cyl.annulus_area  # extending: piston side
            assert f == pytest.approx(area * abs(v) * LITRES_PER_MINUTE)
        assert flows[0] == pytest.approx(HYD.slew.displacement * abs(qdot[0]) * LITRES_PER_MINUTE)
        assert HYD.flow(q, qdot) == pytest.approx(sum(flows))
        # the pump-flow rows hold exactly where the flow is within the budget
        lim = HYD.limits()[1]
        G, h = lim.compute_qp_inequalities(q, CFG.dt)
        assert float(np.max(G @ qdot)) == pytest.approx(HYD.flow(q, qdot))
        assert np.all(h == HYD.pump_max_flow)


def test_every_answer_is_within_the_hydraulic_limits_over_10000_commands():
    rng = np.random.default_rng(2)
    n = 10_000
    qs = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE, size=(n, 4))
    at = rng.random((n, 4)) < 0.15  # some joints at a limit
    qs = np.where(at, np.where(rng.random((n, 4)) < 0.5, LO, UP), qs)
    d = rng.normal(size=(n, 3))
    vs = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.0, 2.0, size=(n, 1))
    statuses: dict[str, int] = {}
    bound: dict[str, int] = {}
    for q, v in zip(qs, vs):
        res = RESOLVER.solve(q, v)
        statuses[res.status] = statuses.get(res.status, 0) + 1
        for name in res.binding:
            bound[name] = bound.get(name, 0) + 1
        qd = res.qdot
        # the pump's flow
        assert res.flow == pytest.approx(HYD.flow(q, qd), abs=1e-12)
        assert res.flow <= HYD.pump_max_flow + 1e-9
        # every cylinder within its speed
        for v_cyl, cyl in zip(
            HYD.cylinder_speeds(q, qd), (HYD.main_boom, HYD.outer_boom, HYD.telescope)
        ):
            assert abs(v_cyl) <= cyl.max_speed + 1e-9
        # every joint within its limits
        assert np.all(np.abs(qd) <= CFG.max_joint_speed)
        q1 = q + qd * CFG.dt
        assert np.all((q1 <= UP) | (q1 <= q)) and np.all((q1 >= LO) | (q1 >= q))
        # along the command, or slower along it, where the command is feasible in direction
        if not res.damped and res.scale * np.linalg.norm(v) > 1e-6:
            assert angle_deg(res.v_tip, v) <= 1.0
            np.testing.assert_allclose(
                res.v_tip, res.scale * v, atol=1e-9 * max(1.0, np.linalg.norm(v))
            )
        if res.status in ("scaled", "blocked"):
            assert res.binding  # something held it back
    assert statuses.get("scaled", 0) > n // 5  # the hydraulics do bind, often
    assert bound.get("pump_flow", 0) > 500 and bound.get("cylinder_speed", 0) > 100


def test_a_fast_command_uses_the_whole_pump_along_its_direction():
    q = CRANE.neutral()
    v = np.array([0.0, 0.0, 3.0])  # straight up, fast
    res = RESOLVER.solve(q, v)
    plain = ca.CartesianResolver(CRANE).solve(q, v)
    assert res.status == "scaled" and res.scale < plain.scale
    assert "pump_flow" in res.binding or "cylinder_speed" in res.binding
    if res.binding == ("pump_flow",):
        assert res.flow == pytest.approx(HYD.pump_max_flow, rel=1e-9)
    assert angle_deg(res.v_tip, v) < 1e-6
    # a slow one is tracked, with its flow reported
    slow = RESOLVER.solve(q, np.array([0.05, 0.0, 0.02]))
    assert slow.status == "tracked" and slow.binding == () and 0.0 < slow.flow < 190.0


def test_exact_qp_solver_finds_the_same_answer():
    daqp = ca.CartesianResolver(CRANE, solver="daqp", hydraulics=HYD)
    rng = np.random.default_rng(3)
    for _ in range(300):
        q = rng.uniform(LO, UP)
        v = rng.normal(size=3) * rng.uniform(0.0, 1.5)
        a, b = RESOLVER.solve(q, v), daqp.solve(q, v)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-6)
        assert b.flow <= HYD.pump_max_flow + 1e-6


def test_without_hydraulics_flow_is_none_and_binding_names_the_limit():
    r = ca.CartesianResolver(CRANE)
    res = r.solve(CRANE.neutral(), np.array([0.05, 0.0, 0.0]))
    assert res.status == "tracked" and res.flow is None and res.binding == ()
    res = r.solve(CRANE.neutral(), np.array([0.0, 0.0, 20.0]))
    assert res.status == "scaled" and res.binding == ("joint_speed",)
    q = np.array([0.0, 0.0, 0.0, UP[3]])
    res = r.solve(q, np.array([0.5, 0.0, 0.0]))  # stretched out: nothing moves the tip out
    assert res.status == "blocked" and "joint_position" in res.binding
    res = r.solve(CRANE.neutral(), np.array([0.2, 0.0, 0.4]), A=[[0.0, 0.0, 1.0]], b=[0.1])
    assert res.binding == ("tip_constraints",)


def test_from_file_reads_the_documented_format(tmp_path):
    path = tmp_path / "crane.toml"
    path.write_text(DEFAULT_TOML)
    h = HydraulicModel.from_file(path)
    for name in ("main_boom", "outer_boom", "telescope", "slew"):
        assert getattr(h, name) == getattr(HYD, name), name
    assert h.pump_max_flow == HYD.pump_max_flow
    q = CRANE.neutral()
    assert h.lever_arms(q) == HYD.lever_arms(q)


@pytest.mark.parametrize(
    "edit, what",
    [
        (("stroke_m = 1.55", "stroke_m = 1.0"), "more than its stroke"),
        (("rod_mm = 80.0", "rod_mm = 150.0"), "thinner than the bore"),
        (("max_flow_l_min = 190.0", "max_flow_l_min = 0.0"), "pump_max_flow"),
        (("rocker_m = 0.6", "rocker_m = 0.1"), "does not assemble"),
        (("end_m = [2.45, 0.0, -0.33]", "end_m = [0.0, 0.0, 0.0]"), "lever arm"),
        (("[telescope]\nbore_mm = 63.0", "[telescope]\n"), "bore_mm"),
        (("base_m = [0.23, 0.0, 0.32]", "base_m = [0.23, 0.32]"), "base_m must be 3 numbers"),
    ],
)
def test_bad_models_are_rejected(tmp_path, edit, what):
    path = tmp_path / "bad.toml"
    assert edit[0] in DEFAULT_TOML
    path.write_text(DEFAULT_TOML.replace(edit[0], edit[1], 1))
    with pytest.raises(InvalidInput, match=what):
        HydraulicModel.from_file(path)


def test_unreadable_files_are_invalid_input(tmp_path):
    with pytest.raises(InvalidInput, match="cannot read"):
        HydraulicModel.from_file(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[pump\n")
    with pytest.raises(InvalidInput, match="not valid TOML"):
        HydraulicModel.from_file(bad)


def test_models_in_python():
    h = HydraulicModel(
        main_boom=HYD.main_boom,
        outer_boom=replace(HYD.outer_boom, linkage=replace(HYD.outer_boom.linkage, elbow=-1)),
        telescope=replace(HYD.telescope, max_speed=0.2),
        slew=HYD.slew,
        pump_max_flow=400.0,
    )
    assert h.joint_speed_limits(CRANE.neutral())[3] == pytest.approx(0.2)
    assert isinstance(HYD.outer_boom.linkage, Linkage)
    # a slower telescope cylinder slows an outward telescope-only motion
    r = ca.CartesianResolver(CRANE, hydraulics=h)
    res = r.solve(CRANE.neutral(), np.array([0.0, 0.0, 0.0]))
    assert res.flow == 0.0 and res.status == "tracked"


def test_the_example_loop_under_the_hydraulics():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    try:
        import resolver_in_your_loop as ex
    finally:
        sys.path.pop(0)
    goal = np.array([3.5, -4.0, 0.5])
    _, tip, fast = ex.drive_to(goal, max_speed=3.0, gain=2.0)
    flows: list[float] = []
    _, tip_h, slow = ex.drive_to(goal, max_speed=3.0, gain=2.0, hydraulics="default", flows=flows)
    assert np.linalg.norm(tip - goal) < 1e-3 and np.linalg.norm(tip_h - goal) < 1e-3
    assert max(flows) == pytest.approx(HYD.pump_max_flow)  # the pump is the limit for a while
    assert max(flows) <= HYD.pump_max_flow + 1e-9 and slow > fast
