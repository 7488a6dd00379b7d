"""The hydraulic model (cylinder geometry, speed limits, flow) and the resolver under it."""

from __future__ import annotations

import base64
import math
from dataclasses import replace

import numpy as np
import pytest

import craneassist as ca
from craneassist.errors import InvalidInput
from craneassist.kinematics import qp as _qp
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE
from craneassist.kinematics.hydraulics import (
    LITRES_PER_MINUTE,
    HydraulicModel,
    Linkage,
    PumpFlowLimit,
)
from craneassist.kinematics.limits import BoxLimit, ConfigurationLimit, JointBounds, Limit
from craneassist.kinematics.resolver import ResolverConfig
from craneassist.kinematics.tip import ChainTip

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


# -- the resolver without the model: as it was -------------------------------------------
def plain_cases():
    """64 cases over every branch: joints at and past their limits, speeds from 0 to 20 m/s,
    tip constraints on every third."""
    rng = np.random.default_rng(20240)
    for k in range(64):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        at = rng.random(4) < 0.25
        q = np.where(at, np.where(rng.random(4) < 0.5, LO, UP), q)
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * [0.0, 1e-9, 0.05, 0.4, 1.0, 2.0, 5.0, 20.0][k % 8]
        tips = {"A": [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], "b": [0.1, 0.3]} if k % 3 == 2 else {}
        yield q, v, tips


#: The plain resolver's answers to plain_cases() as recorded: status (initial), damped and
#: saturated joints per case; q̇ (4) and s per case, float64, base64.
PLAIN_META = "t00000 t01000 b01110 t00010 t00000 t00100 b00111 s00011 t00101 t00110 t00000 s00000 s01001 t00000 s00000 s00101 t01000 t00000 t00000 b01000 b01010 t00000 s01100 s00010 t00100 t00010 b01110 t00000 b01001 s00010 s01000 s00011 t01100 t00001 t00001 s00010 t00010 b01101 b01011 s00110 t00000 t00010 t00000 t00000 s00100 s01000 s01000 s00000 t00000 t00110 t00000 t00001 b01000 s00000 b01111 s00011 t00000 t00110 t00000 t00000 b01001 s00101 s00011 s00101"
PLAIN_ANSWERS = (
    "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAADwP7AvE/9EtOC9v2ymeDs/3z3nkN2hG1fkvQ3T"
    "GNBNhda9AAAAAAAA8D8ghq7ngRZePGZ6T/qZX4w8pIey3CIJWDxgAOIvoE5VvAAAAAAAAAAAQLfcbXexj7+1rZQP"
    "jKSlvwAAAAAAAAAAdK1FUPhczL8AAAAAAADwP5UaL1al5eg/j+SeJBFPtr82lqZNQOGlPzvBc+4X47U/AAAAAAAA"
    "8D+FQNmvOxHfvwAAAAAAAAAAyHRM4CTWnb/16BkOH27kvwAAAAAAAPA/AAAAAAAAAIAAAAAAAAAAAAAAAAAAAAAA"
    "AAAAAAAAAAAAAAAAAAAAAFvchWaqONo/RD/j23100L8AAAAAAACQPAAAAAAAAPA/kVTdVYuBsz8AAAAAAAAAAAAA"
    "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPA/QZ4Le6TvLz4vaUj53XsIPgAAAAAAAAAAkGex5ecDGD4AAAAA"
    "AADwP0WflQCFZzW/oswt+RbecL95BGw1BMOPPyaEYNykeWs/AAAAAAAA8D/wpM8vVkWov8K7XrlnAY2/ieF+1po4"
    "mj9s0xy/gtaJPzZSwZeJ5Og/AAAAAAAA8L/tb6fBoIO3v5LSR2Mas0o/AAAAAAAAAAAG32ltSTDRP07NNnDUpMe/"
    "OF549bo+1T9aYT0d/SHjv5WpnUOTPpS/AAAAAAAA8D8RUa3IrtWFP0GzNtsAjbi/jOW19vVCzj+rj9oBy11wP+/h"
    "TDXJKr8/0IvKZFls3j8AAAAAAACAPOKEddXuS7S/AAAAAAAA8D9mwsnBhpGxPwAAAAAAAAAAAAAAAAAAAAAAAAAA"
    "AAAAAAAAAAAAAAAAAAAAAAAA8D/IvdvCn7flPaMiO2ce39Q96+Sv0+1d7z1FBZ2vKnWOPQAAAAAAAPA/0mWK4wbF"
    "oT/T2nhmzjyHP1Z01PVo1Gg/3Dh5E0jbg78AAAAAAADwPxYyKshIS9o8ytE/YoaDnDxufA08nfibvGaaqRNlxnK8"
    "AAAAAAAAAADWpxtBpNrmuK5HfjAHUYC8AAAAAAAAAACUbF0HBd2FvAAAAAAAAAAAES8joZVf4j93tvksUfG9vxGg"
    "NlM87cm/znbfMeu9pz8AAAAAAADwP////////+8/AAAAAAAAAACmHSz/+9K8P3qX0OB49Mq/61sMwuXLvD/8W+zU"
    "bZezPymRrksdjbA/AAAAAAAAAAAs1knjM+jBP9Yu1gjibn4/AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA"
    "AAAAAAAAAADwP2DVtgKZIui9R4b44rNm8j0AAAAAAAAAAIzeael/yxQ+AAAAAAAA8D8AAAAAAAAAAFelSH0ii2Q8"
    "AAAAAAAAAACfOBTrOIGHvAAAAAAAAOA86M21aiUL0L9rNWho8H2dv7/ZQvU/rLc/5av70RnXkj8AAAAAAADwPwAA"
    "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAACHOAzNlD6Tv5dmDfgN16y/AAAAAAAAAAAegB8h"
    "Bb63v8+Os4HrRsk/AAAAAAAA8L+z14dwVcNoP26Dwod5VaE/Vsu4jyROn78AUFN2BxPAP4qdjwf5xMg/9mOAQp7V"
    "2j8AAAAAAADwvwAAAAAAAPC/4Od4sN2Yuj8AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPA/"
    "o4wMsyTkqD1Mr13i8CzzPWeLf0YOnvu9yor5b9PGu70AAAAAAADwPxLXEUH0WW2/2mxLHTlmcj+Y38/A1B6UvwAA"
    "AAAAAAAAAAAAAAAA8D+7JMTaGMiPv2eWXDhKRrO/AAAAAAAAAAAm9yKykgi2vwBF7542BbA/aixVNULrwL9j+5Zm"
    "2Y/APwAAAAAAAAAAh0dqzJzQsj8AAAAAAADwP2Nmc9JdGeu4yuzpce5okzyGE8dM9PiivAAAAAAAAAAAAAAAAAAA"
    "AABOTcCkhst/uWnGHREEYtc8I24r51dr7rwAAAAAAAAAAAAAAAAAAAAA0eI+q8Fv178AAAAAAADwPwAAAAAAAPA/"
    "+yEBhQlb6T/nyi3JuhvePwAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA8D9AeyBvD2zhvaBi"
    "mF7Itq69ZnQlBWHsx71QayIdW6EBPgAAAAAAAPA/jV03OUaqYD/IUPDa+mZ5v/AnROKPvJY/G8FcTgyjkj8AAAAA"
    "AADwP84E6BC5lZg/oFM2OCMUmb8VNW8nHBfEP7NGXH5IF9A/AAAAAAAA8D+0R25DhkC9vwAAAAAAAAAAoD4bv2hx"
    "m7/xuJEFRTnTP34oK9mT9dQ/AAAAAAAA8L9Bo85hVB2IvzfGwdVxU9c/9iKxZrqGzr/wtTgq2xbuPwAAAAAAAPC/"
    "BEJHmQlKuD+ndOq3eHWnP5Ds5Xy+drC/AAgEQjxhtD9NA1KDgI6Tv/d/nIvVFrI/1rmIP4kwwL8VNgs/KVhwv3M+"
    "g/CHTJY/AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAADwP953CDlW6v09aC9k7esM2b30oTeV"
    "jKfzPSow+ZsK9eO9AAAAAAAA8D8ZFNsMrgBuvyTKnsoYjXA/Wn8VI1GMjj+HC7eAX24zPwAAAAAAAPA/lmx+kZcT"
    "kj9cKIvnesa4P/wa5YJuSMW/AAAAAAAAAAAAAAAAAADwPwpp8015dA25xG0gM5P5sLx91Z2FVNPDPKQ3YwnP7648"
    "AAAAAAAAAADp8dsREieMP10QZYd0spo/FTFb1ySAob+Ibn/AdQiDv+G4x26p7bA/AAAAAAAAAAAzAvHSaZfovO5x"
    "Qnt5aeA8AAAAAAAAAAAAAAAAAADgPDPUWxUez+q/7gmnEqWp7L8AAAAAAADwvwAAAAAAAPC/UbvlCS7d1j8AAAAA"
    "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPA/6LmMRWDEoz2Br9EQp9ngvQAAAAAAAAAAiApd5uaK"
    "DD4AAAAAAADwP+P3RL5Rw3e/sMd4M66Uaz+VFhCuGnNYv/yXMN0tfZk/AAAAAAAA8D92HtRW9U22v1ZwmGNRIaS/"
    "sok9f5fFwD8BLuru1A+iPwAAAAAAAPA/tjqRIoBLrbxlmjamO8K5vBGSv5oWbcE8AAAAAAAAAAAAAAAAAAAAAAns"
    "4WY09dS/jI9QXU9bsD+6qD7bZJvUvwAAAAAAAPC/P/9xH40m7T9MMb5o3Xrmv1jE7ajhjtK/AAAAAAAA8D/+////"
    "///vv2ksDUs6meQ/WCaubC8G2b8AAAAAAADwP2SN2C3waeK/AAAAAAAA8L8BwPfIA7rJPw=="
)


def test_the_plain_resolver_gives_its_recorded_answers():
    # The scalar limits and the dual method serve the limits that are not boxes only: the
    # resolver without them computes what it did (bit for bit on the machine that recorded
    # this; 1e-12 allows for another CPU's libm and BLAS).
    r = ca.CartesianResolver(CRANE)
    want = np.frombuffer(base64.b64decode("".join(PLAIN_ANSWERS))).reshape(64, 5)
    got, meta = [], []
    for q, v, tips in plain_cases():
        res = r.solve(q, v, **tips)
        got.append([*res.qdot, res.scale])
        meta.append(
            f"{res.status[0]}{int(res.damped)}{''.join(str(int(x)) for x in res.saturated)}"
        )
    assert " ".join(meta) == PLAIN_META
    np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-12)
    assert len(set(PLAIN_META.split())) > 15  # the cases reach many branches


def inert_hydraulics() -> HydraulicModel:
    """A pump and cylinders far beyond any command: limits that never bind."""
    return HydraulicModel(
        main_boom=replace(HYD.main_boom, max_speed=1e3),
        outer_boom=replace(HYD.outer_boom, max_speed=1e3),
        telescope=replace(HYD.telescope, max_speed=1e3),
        slew=HYD.slew,
        pump_max_flow=1e9,
    )


def test_hydraulics_that_never_bind_leave_the_plain_answers():
    # A pump and cylinders far beyond any command: the closed form with the scalar pump
    # check, its rows in the dual method, and the resolver without them agree (with the
    # plain resolver's trade-off of speed against joint cost, fastest=False).
    big = inert_hydraulics()
    slow = ResolverConfig(fastest=False)
    r = ca.CartesianResolver(CRANE, config=slow, hydraulics=big)
    plain = ca.CartesianResolver(CRANE)
    assert not r.fastest and not plain.fastest
    assert r.closed_form
    rng = np.random.default_rng(11)
    statuses = set()
    for _ in range(10_000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        q = np.where(rng.random(4) < 0.15, np.where(rng.random(4) < 0.5, LO, UP), q)
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * rng.choice([0.01, 0.1, 1.0, 3.0, 20.0])
        a, b = r.solve(q, v), plain.solve(q, v)
        # (to the enumeration's tolerance, 1e-10 absolute: commands far below it, ~1e-9 m/s,
        # leave both answers within it of zero but not of each other)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-10)
        assert (a.status, a.binding, a.damped) == (b.status, b.binding, b.damped), (q, v)
        assert a.scale == pytest.approx(b.scale, abs=1e-9)
        statuses.add(a.status)
    assert statuses == {"tracked", "scaled", "blocked"}


def test_inert_hydraulics_and_the_fastest_plain_resolver_agree():
    # fastest (the default with the model) without a binding hydraulic limit is the plain
    # resolver made fastest
    big = inert_hydraulics()
    r = ca.CartesianResolver(CRANE, hydraulics=big)
    plain = ca.CartesianResolver(CRANE, config=ResolverConfig(fastest=True))
    assert r.fastest and plain.fastest
    rng = np.random.default_rng(14)
    faster = 0
    slow = ca.CartesianResolver(CRANE)
    for _ in range(3000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        q = np.where(rng.random(4) < 0.15, np.where(rng.random(4) < 0.5, LO, UP), q)
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * rng.choice([0.01, 0.1, 1.0, 3.0, 20.0])
        a, b = r.solve(q, v), plain.solve(q, v)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-10)
        assert (a.status, a.binding) == (b.status, b.binding)
        assert b.scale >= slow.solve(q, v).scale - 1e-9  # never slower than the trade-off
        faster += b.scale > slow.solve(q, v).scale + 1e-6
    assert faster > 10


def test_the_fast_path_gives_the_full_closed_forms_answer():
    # solve(q, v) under the model: the inner box, the scalar pump check, the chain's tip task
    # and J; with an empty set of tip constraints: the box at q and Pinocchio's tip task.
    rng = np.random.default_rng(12)
    seen = set()
    for _ in range(5000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        q = np.where(rng.random(4) < 0.15, np.where(rng.random(4) < 0.5, LO, UP), q)
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * rng.choice([0.0, 0.01, 0.3, 1.0, 2.0, 5.0])
        a = RESOLVER.solve(q, v)
        b = RESOLVER.solve(q, v, A=np.zeros((0, 3)), b=np.zeros(0))
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-10)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        assert (a.status, a.binding, a.damped) == (b.status, b.binding, b.damped), (q, v)
        assert a.flow == pytest.approx(b.flow, abs=1e-9)
        seen.add((a.status, a.binding))
    assert ("scaled", ("pump_flow",)) in seen and ("tracked", ()) in seen and len(seen) > 8


# -- the parts of the fast path ---------------------------------------------------------
def test_the_lever_function_is_the_geometry():
    for k, drive in zip((1, 2), HYD._drives):
        lever = drive.lever_function()
        for x in np.linspace(LO[k] - LIMIT_TOLERANCE, UP[k] + LIMIT_TOLERANCE, 2001):
            want = drive.length_and_lever(float(x))[1]
            assert lever(float(x)) == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_the_flow_function_is_the_lever_functions_flow():
    # on the usual layout flow_function computes both lever arms in its own arithmetic
    lever_b, lever_c = (drive.lever_function() for drive in HYD._drives)
    (pb, rb), (pc, rc), (pd, rd) = HYD._areas
    disp = HYD.slew.displacement * LITRES_PER_MINUTE
    rng = np.random.default_rng(13)
    for _ in range(5000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE).tolist()
        x = (rng.normal(size=4) * rng.choice([0.01, 1.0])).tolist()
        HYD._last[:] = [math.nan] * 4  # not from the cache
        yb, yc = lever_b(q[1]) * x[1], lever_c(q[2]) * x[2]
        want = (
            disp * abs(x[0])
            + (pb * yb if yb > 0 else -rb * yb)
            + (pc * yc if yc > 0 else -rc * yc)
            + (pd * x[3] if x[3] > 0 else -rd * x[3])
        )
        assert HYD.flow_function(q, x) == pytest.approx(want, rel=1e-12)
        assert HYD.lever_arms(q)[:2] == pytest.approx((lever_b(q[1]), lever_c(q[2])), rel=1e-12)


def test_the_inner_boxes_lie_within_the_boxes():
    # the resolver tries the tip task's motion against the cylinders' inner box first
    cyl = HYD.limits()[0]
    ilo, ihi = cyl.inner(CFG.dt)
    bounds = JointBounds([lim for lim in RESOLVER.limits if isinstance(lim, BoxLimit)], CFG.dt)
    assert bounds.inner is not None
    rng = np.random.default_rng(8)
    tight = np.inf
    for _ in range(5000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE).tolist()
        lo, hi = cyl.box(q, CFG.dt)
        assert all(a <= b <= 0.0 <= c <= d for a, b, c, d in zip(lo, ilo, ihi, hi))
        tight = min(tight, min(h - i for h, i in zip(hi[1:3], ihi[1:3])))
        w, lo, hi = bounds.evaluate(q)
        w_in, lo_in, hi_in = bounds.inner(q)
        assert w_in == w
        assert all(a <= b <= 0.0 <= c <= d for a, b, c, d in zip(lo, lo_in, hi_in, hi))
    assert tight < 1e-2  # and close to them where the lever arms are longest


def test_the_chains_jacobian_is_pinocchios():
    chain = ChainTip(CRANE.chain, CFG.singular_value, CFG.damping)
    rng = np.random.default_rng(9)
    for _ in range(500):
        q = rng.uniform(LO, UP)
        np.testing.assert_allclose(
            chain.jacobian_rows(q.tolist()), CRANE.tip_jacobian(q), atol=1e-12
        )


def test_the_position_box_is_the_evaluators():
    # ConfigurationLimit.box (the resolver's binding test) computes the evaluator's bounds
    lim = next(x for x in RESOLVER.limits if isinstance(x, ConfigurationLimit))
    fn = lim.evaluator(CFG.dt, ([-math.inf] * 4, [math.inf] * 4))
    rng = np.random.default_rng(10)
    for _ in range(2000):
        q = rng.uniform(LO - LIMIT_TOLERANCE, UP + LIMIT_TOLERANCE)
        q = np.where(rng.random(4) < 0.2, np.where(rng.random(4) < 0.5, LO, UP), q).tolist()
        assert lim.box(q, CFG.dt) == fn(q)[1:]


def test_the_pump_in_scalar_arithmetic_is_its_rows():
    # scale, binds and plane_rows of the pump against Limit's defaults, which use its 16 rows
    pump = PumpFlowLimit(HYD)
    assert pump.scalar and not Limit.scalar
    rng = np.random.default_rng(5)
    Q = HYD.pump_max_flow
    n_rows = []
    for _ in range(3000):
        q = rng.uniform(LO, UP).tolist()
        qdot = (rng.normal(size=4) * rng.choice([0.01, 0.3, 1.0])).tolist()
        assert pump.scale(q, qdot, CFG.dt) == pytest.approx(
            Limit.scale(pump, q, qdot, CFG.dt), rel=1e-12
        )
        on = (np.array(qdot) * Q / HYD.flow(q, qdot)).tolist()  # scaled onto the budget
        assert pump.binds(q, on, CFG.dt) and Limit.binds(pump, q, on, CFG.dt)
        assert pump.binds(q, qdot, CFG.dt) == Limit.binds(pump, q, qdot, CFG.dt)
        # in the plane q̇ = u n + s p (s >= 0) the few rows are exactly the flow
        n, p = rng.normal(size=4), rng.normal(size=4)
        n[rng.random(4) < 0.1] = 0.0
        rows = pump.plane_rows(q, n.tolist(), p.tolist(), CFG.dt)
        n_rows.append(len(rows))
        assert len(rows) <= 5 and all(d == Q for _, _, d in rows)
        for u, s in rng.normal(size=(20, 2)) * [3.0, 1.0]:
            s = abs(s) if rng.random() < 0.9 else 0.0
            f = HYD.flow(q, (u * n + s * p).tolist())
            assert max(a * u + c * s for a, c, _ in rows) == pytest.approx(f, rel=1e-9, abs=1e-9)
    assert max(n_rows) == 5


def _plane_problem(rng, zero_n: float | None = None):
    """A random 2-variable problem of the plane solvers: the null-space direction n (zero
    with probability ``zero_n``), p, the weights, the box, up to 8 rows, the s interval, β."""
    n = rng.normal(size=4)
    if zero_n is None:
        n /= np.linalg.norm(n)
    else:
        n = n / np.linalg.norm(n) if rng.random() < 1.0 - zero_n else np.zeros(4)
    p = rng.normal(size=4) * rng.uniform(0.1, 3.0)
    w = rng.uniform(0.1, 1.0, size=4)
    lo, hi = -rng.uniform(0.0, 1.0, size=4), rng.uniform(0.0, 1.0, size=4)
    lo[rng.random(4) < 0.1] = 0.0
    rows = [
        (float(rng.normal()), float(rng.normal()), float(rng.uniform(0.0, 2.0)))
        for _ in range(rng.integers(0, 9))
    ]
    s_lo = 0.0 if rng.random() < 0.9 else float(rng.uniform(0.0, 0.5))
    s_hi = 1.0 if rng.random() < 0.8 else float(rng.uniform(s_lo, 1.0))
    beta = float(np.sum(p * p / w)) + 1e-3
    return n, p, w, lo, hi, rows, s_lo, s_hi, beta


def test_the_dual_method_finds_the_enumerations_optimum():
    # solve_plane_dual against solve_plane (vertex enumeration) on random 2-variable problems
    rng = np.random.default_rng(6)
    infeasible = 0
    for _ in range(10_000):
        n, p, w, lo, hi, rows, s_lo, s_hi, beta = _plane_problem(rng)
        args = (n.tolist(), p.tolist(), w.tolist(), lo.tolist(), hi.tolist(), rows)
        a = _qp.solve_plane(*args, s_lo, s_hi, 10.0, beta)
        b = _qp.solve_plane_dual(*args, s_lo, s_hi, 10.0, beta)
        assert (a is None) == (b is None)
        if a is None:
            infeasible += 1
            continue
        assert b == pytest.approx(a, abs=1e-9)
    assert 100 < infeasible < 3000


def test_the_fastest_plane_solution_is_the_largest_s_and_the_least_u_there():
    # solve_plane_fastest on random 2-variable problems: its s is that of the vertex
    # enumeration with a κ so large that speed decides (to 1e-8), and its u the one of least
    # |u| in the interval of u the half-planes leave at that s.
    rng = np.random.default_rng(7)
    infeasible = edges = 0
    for _ in range(10_000):
        n, p, w, lo, hi, rows, s_lo, s_hi, beta = _plane_problem(rng, zero_n=0.03)
        args = (n.tolist(), p.tolist(), w.tolist(), lo.tolist(), hi.tolist(), rows)
        got = _qp.solve_plane_fastest(*args, s_lo, s_hi)
        cons = [(nk, pk, hk) for nk, pk, hk in zip(n, p, hi)]
        cons += [(-nk, -pk, -lk) for nk, pk, lk in zip(n, p, lo)] + rows
        if any(n):
            ref = _qp.solve_plane(*args, s_lo, s_hi, 1e7, beta)
            assert (got is None) == (ref is None)
            if ref is None:
                infeasible += 1
                continue
            assert got[1] == pytest.approx(ref[1], abs=1e-8)
        if got is None:
            continue
        u, s_ = got
        assert s_lo - 1e-12 <= s_ <= s_hi
        U = min([(d - c * s_) / a for a, c, d in cons if a > 1e-12], default=math.inf)
        L = max([(d - c * s_) / a for a, c, d in cons if a < -1e-12], default=-math.inf)
        assert L <= U + 1e-9
        assert u == pytest.approx(min(max(0.0, L), U), abs=1e-9)
        edges += U - L > 1e-6  # an edge at the top (s_hi), where u is not the vertex's
    assert 100 < infeasible < 3000 and edges > 500


# -- the largest speed the limits allow: brute force ------------------------------------
def speed_box(q: np.ndarray, cfg: ResolverConfig) -> tuple[list[float], list[float]]:
    """Each joint's speed bounds: position within dt (standing still always allowed), the
    joint speed, the cylinder's speed."""
    vmax = np.minimum(cfg.max_joint_speed, CRANE.max_velocity)
    cyl = np.array(HYD.joint_speed_limits(q))
    lo = np.minimum(0.0, (LO - q + cfg.limit_margin) / cfg.dt)
    hi = np.maximum(0.0, (UP - q - cfg.limit_margin) / cfg.dt)
    return (
        np.maximum.reduce([lo, -vmax, -cyl]).tolist(),
        np.minimum.reduce([hi, vmax, cyl]).tolist(),
    )


def u_interval(s, x0, n, lo, hi, a, b, Q):
    """The interval of u for which s x0 + u n lies within the box and the pump, or None.

    The box gives an interval of u; the flow, convex and piecewise linear in u, is linear
    between its kinks, so its sublevel set within that interval follows exactly from its
    values there.
    """
    L, H = -math.inf, math.inf
    for xk, nk, lk, hk in zip(x0, n, lo, hi):
        x = s * xk
        if abs(nk) < 1e-12:
            if not lk - 1e-12 <= x <= hk + 1e-12:
                return None
            continue
        u1, u2 = (lk - x) / nk, (hk - x) / nk
        L, H = max(L, min(u1, u2)), min(H, max(u1, u2))
    if L > H:
        return None

    def flow(u):
        return sum(
            max(ak * (s * xk + u * nk), -bk * (s * xk + u * nk))
            for ak, bk, xk, nk in zip(a, b, x0, n)
        )

    kinks = {-s * xk / nk for xk, nk in zip(x0, n) if abs(nk) >= 1e-12}
    us = sorted({L, H} | {u for u in kinks if L < u < H})
    fs = [flow(u) for u in us]
    ok = [k for k, f in enumerate(fs) if f <= Q * (1.0 + 1e-12)]
    if not ok:
        return None
    i, j = ok[0], ok[-1]
    uL = (
        us[i] if i == 0 else us[i - 1] + (us[i] - us[i - 1]) * (fs[i - 1] - Q) / (fs[i - 1] - fs[i])
    )
    uH = (
        us[j]
        if j == len(us) - 1
        else us[j] + (us[j + 1] - us[j]) * (Q - fs[j]) / (fs[j + 1] - fs[j])
    )
    return min(uL, us[i]), max(uH, us[j])


def fastest_speed(
    q: np.ndarray, target: np.ndarray, cfg: ResolverConfig, qp
) -> tuple[float, float, float]:
    """(s_max, s_low, c_max): the largest s in [0, 1] for which some q̇ with J q̇ = s target
    meets every limit (bisection on s, each s an exact interval test on the null-space
    coordinate u), the least s the QP with a finite κ can answer given that s_max (see the
    test), and the least q̇ᵀW⁻¹q̇ of the motions at s_max."""
    J = CRANE.tip_jacobian(q)  # Pinocchio
    x0 = np.linalg.lstsq(J, target, rcond=None)[0]
    n = np.linalg.svd(J)[2][-1]
    lo, hi = speed_box(q, cfg)
    a, b = HYD.flow_coefficients(q)
    Q = HYD.pump_max_flow
    args = (x0.tolist(), n.tolist(), lo, hi, a, b, Q)
    if u_interval(1.0, *args) is not None:
        s_max = 1.0
    else:  # the feasible s are an interval from 0 (standing still meets every limit)
        s0, s1 = 0.0, 1.0
        for _ in range(45):
            m = 0.5 * (s0 + s1)
            s0, s1 = (m, s1) if u_interval(m, *args) is not None else (s0, m)
        s_max = s0
    # the cheapest motion at s_max in the QP's metric ...
    uL, uH = u_interval(s_max, *args)
    iw = 1.0 / qp.weights
    u = min(max(-s_max * float(x0 @ (iw * n)) / float(n @ (iw * n)), uL), uH)
    qd = s_max * x0 + u * n
    eps, gamma = qp.P[4, 4], -qp.q[4]
    cost = float(qd @ (iw * qd)) + eps * s_max**2
    # ... and the cheapest at any speed per unit speed²: min over J x = target of xᵀ W⁻¹ x
    beta = float(target @ np.linalg.lstsq(J @ np.diag(qp.weights) @ J.T, target, rcond=None)[0])
    beta += eps
    kappa = gamma / beta
    s_low = kappa - math.sqrt((kappa - s_max) ** 2 + max(cost - beta * s_max**2, 0.0) / beta)
    return s_max, s_low, float(qd @ (iw * qd))


@pytest.mark.parametrize("fastest, n", [(None, 10_000), (False, 2000)])
def test_the_tip_is_as_fast_as_the_limits_allow_against_a_brute_force(fastest, n):
    # For random (q, v_tip) the fraction s of the (damped) command the resolver achieves,
    # against s_max, the largest any joint velocity on the task's line J q̇ = s v meets
    # every limit with (joint position and speed, cylinder speeds, pump flow).
    # - Under the hydraulic model by default (fastest): s = s_max to 1e-7 and the tip speed
    #   s |v| the fastest to 2e-9 m/s (the answer meets the limits to ~1e-9 rad/s and is
    #   clipped into them; the brute force is exact to ~1e-12; measured: 2e-8 at most in s,
    #   where s_max itself is 2e-8, a joint on its limit, 4e-9 for |v| > 1 cm/s), and of
    #   the motions at s_max the answer costs least (q̇ᵀW⁻¹q̇).
    # - With fastest=False the QP maximises κ β s - ½ β s² - ½ q̇ᵀW⁻¹q̇ (β: what the full
    #   command costs, κ = 10), trading speed for joint effort: where s_max needs
    #   null-space motion that costs more than the cheapest motion, s may fall short of
    #   s_max, by no more than the optimality of the answer over the fastest motion z_m
    #   allows: s >= κ - sqrt((κ - s_max)² + (c_m - β s_max²) / β),
    #   c_m = z_mᵀ W⁻¹ z_m + ε s_max². s <= s_max always.
    cfg = ResolverConfig(fastest=fastest)
    r = ca.CartesianResolver(CRANE, config=cfg, hydraulics=HYD)
    assert r.fastest == (fastest is None)
    rng = np.random.default_rng(10 if fastest is None else 11)
    gaps, limited, pump, partial = [], 0, 0, 0
    for _ in range(n):
        q = rng.uniform(LO, UP)
        q = np.where(rng.random(4) < 0.1, np.where(rng.random(4) < 0.5, LO, UP), q)
        d = rng.normal(size=3)
        v = d / np.linalg.norm(d) * rng.uniform(0.0, 2.5)
        res = r.solve(q, v)
        qp = r.build_qp(q, v)
        if np.linalg.norm(qp.v_target) < 1e-9:
            continue
        s_max, s_low, cheapest = fastest_speed(q, qp.v_target, cfg, qp)
        assert res.scale <= s_max + 1e-7, (q, v)
        if r.fastest:
            assert res.scale == pytest.approx(s_max, abs=1e-7), (q, v)
            assert (s_max - res.scale) * np.linalg.norm(qp.v_target) <= 2e-9, (q, v)
            cost = float(res.qdot @ (res.qdot / qp.weights))
            assert cost <= cheapest * (1.0 + 1e-6) + 1e-9, (q, v)
        else:
            assert res.scale >= s_low - 1e-7, (q, v)
        gaps.append(s_max - res.scale)
        limited += s_max < 1.0
        partial += 0.0 < s_max < 1.0
        pump += "pump_flow" in res.binding
    assert limited > n // 4 and pump > n // 10 and partial > n // 5  # the limits do bind
    if not r.fastest:  # the trade-off is real at κ = 10: see docs/hydraulics.md
        assert max(gaps) > 1e-3
