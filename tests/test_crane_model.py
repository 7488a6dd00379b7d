"""The bundled crane: Pinocchio vs PyBullet, Jacobian, masses, reach, effort limits, roles."""

from __future__ import annotations

import re

import numpy as np
import pytest

import craneassist as ca
from craneassist.errors import InvalidInput, NotWithinConfigurationLimits
from craneassist.kinematics.crane_model import JointRoles, bundled_urdf

CRANE = ca.CraneModel.default()
G = 9.81
CRANE_LINKS = ("pillar", "main_boom_link", "outer_boom_link", "telescope_link", "crane_tip")
GRAPPLE_LINKS = ("swing_link", "rotator_link", "grapple_head", "jaw_left_link", "jaw_right_link")


def random_q(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(CRANE.lower, CRANE.upper, size=(n, 4))


def test_tip_matches_pybullet_to_1e9():
    pb = pytest.importorskip("pybullet")
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(CRANE.urdf_path), useFixedBase=True, physicsClientId=cid)
        idx = {}
        for j in range(pb.getNumJoints(body, physicsClientId=cid)):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            idx[info[1].decode()] = j
            idx["link:" + info[12].decode()] = j
        tip = idx["link:crane_tip"]
        for q in random_q(200, 0):
            for name, qi in zip(CRANE.joint_names, q):
                pb.resetJointState(body, idx[name], float(qi), physicsClientId=cid)
            state = pb.getLinkState(body, tip, computeForwardKinematics=True, physicsClientId=cid)
            np.testing.assert_allclose(CRANE.tip_position(q), state[4], atol=1e-9)
    finally:
        pb.disconnect(cid)


def test_jacobian_matches_finite_differences():
    h = 1e-6
    for q in random_q(100, 1):
        J = CRANE.tip_jacobian(q)
        fd = np.empty((3, 4))
        for i in range(4):
            dq = np.zeros(4)
            dq[i] = h
            fd[:, i] = (CRANE.tip_position(q + dq) - CRANE.tip_position(q - dq)) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-7)


def _masses() -> dict[str, float]:
    text = bundled_urdf().read_text()
    out = {}
    for m in re.finditer(r'<link name="([^"]+)">(.*?)</link>', text, re.S):
        mass = re.search(r'<mass value="([^"]+)"', m.group(2))
        out[m.group(1)] = float(mass.group(1)) if mass else 0.0
    return out


def test_link_masses_match_the_paper():
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(bundled_urdf()))
    masses = _masses()
    assert sum(masses[n] for n in CRANE_LINKS) == pytest.approx(1630.0)
    assert sum(masses[n] for n in GRAPPLE_LINKS) == pytest.approx(249.0)
    # Pinocchio reads the same: total of everything but the forwarder.
    total = sum(full.inertias[i].mass for i in range(1, full.njoints))
    assert total == pytest.approx(1630.0 + 249.0)


def test_full_reach_is_about_8_m():
    stretched = np.array([0.0, 0.0, 0.0, CRANE.upper[3]])
    assert CRANE.reach(stretched) == pytest.approx(8.0, abs=0.05)
    reaches = [CRANE.reach(q) for q in random_q(2000, 2)]
    assert max(reaches) <= 8.0 + 1e-9


def test_boom_efforts_hold_9_7_kn_at_8_m_with_self_weight():
    """Static torque on main and outer boom, crane stretched horizontally at 8 m, holding
    9.7 kN at the tip: Pinocchio RNEA (gravity) on the full model plus the load's moment."""
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(bundled_urdf()))
    data = full.createData()
    q = pin.neutral(full)
    q[full.joints[full.getJointId("telescope")].idx_q] = CRANE.upper[3]
    tau = pin.rnea(full, data, q, np.zeros(full.nv), np.zeros(full.nv))
    pin.framesForwardKinematics(full, data, q)
    tip = data.oMf[full.getFrameId("crane_tip")].translation
    for name in ("main_boom", "outer_boom"):
        jid = full.getJointId(name)
        pivot = data.oMi[jid].translation
        load_moment = 9.7e3 * (tip[0] - pivot[0])
        required = abs(tau[full.joints[jid].idx_v]) + load_moment
        effort = CRANE.effort[CRANE.joint_names.index(name)]
        assert effort >= required, (name, effort, required)
        assert effort <= 1.5 * required, (name, effort, required)  # consistent, not arbitrary


def test_from_urdf_with_joint_roles_on_a_renamed_crane(tmp_path):
    text = bundled_urdf().read_text()
    renames = {
        "slew": "j_swing_a",
        "main_boom": "j_lift_b",
        "outer_boom": "j_fold_c",
        "telescope": "j_ext_d",
    }
    for old, new in renames.items():
        text = text.replace(f'<joint name="{old}"', f'<joint name="{new}"')
    text = (
        text.replace('<link name="crane_tip">', '<link name="boom_end">')
        .replace('<child link="crane_tip"/>', '<child link="boom_end"/>')
        .replace('<parent link="crane_tip"/>', '<parent link="boom_end"/>')
    )
    path = tmp_path / "renamed.urdf"
    path.write_text(text)
    with pytest.raises(InvalidInput, match="JointRoles"):
        ca.CraneModel.from_urdf(path)
    roles = JointRoles(
        slew="j_swing_a",
        main_boom="j_lift_b",
        outer_boom="j_fold_c",
        telescope="j_ext_d",
        tip_frame="boom_end",
    )
    other = ca.CraneModel.from_urdf(path, roles)
    assert other.joint_names == ("j_swing_a", "j_lift_b", "j_fold_c", "j_ext_d")
    assert other.chain is not None
    np.testing.assert_array_equal(other.lower, CRANE.lower)
    for q in random_q(50, 3):
        np.testing.assert_allclose(other.tip_position(q), CRANE.tip_position(q), atol=1e-12)
        np.testing.assert_allclose(other.tip_jacobian(q), CRANE.tip_jacobian(q), atol=1e-12)
    # The resolver works on it unchanged.
    r1, r2 = ca.CartesianResolver(CRANE), ca.CartesianResolver(other)
    v = np.array([0.1, 0.2, -0.1])
    np.testing.assert_allclose(
        r2.solve(CRANE.neutral(), v).qdot, r1.solve(CRANE.neutral(), v).qdot, atol=1e-12
    )


def _variant(tmp_path, name: str, edits: dict[str, str]):
    """The bundled URDF with text edits (each must apply), loaded as a CraneModel."""
    text = bundled_urdf().read_text()
    for old, new in edits.items():
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}.urdf"
    path.write_text(text)
    return ca.CraneModel.from_urdf(path)


# Joint blocks of the bundled URDF, to edit one joint at a time.
SLEW = '<origin xyz="0 0 1.5" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>'
MAIN = '<origin xyz="0 0 1.2" rpy="0 0 0"/>\n    <axis xyz="0 -1 0"/>'
OUTER = '<origin xyz="4 0 0" rpy="0 0 0"/>\n    <axis xyz="0 -1 0"/>'
TELE = '<origin xyz="0.6 0 0" rpy="0 0 0"/>\n    <axis xyz="1 0 0"/>'
TIP = '<origin xyz="1.7 0 0" rpy="0 0 0"/>\n  </joint>'


def test_closed_form_chain_matches_pinocchio():
    chain = CRANE.chain
    assert chain is not None  # the bundled crane has the usual layout
    wide = np.random.default_rng(4).uniform(-4.0, 4.0, size=(200, 4))
    for q in np.vstack([random_q(300, 4), wide]):
        np.testing.assert_allclose(chain.jacobian(*q.tolist()), CRANE.tip_jacobian(q), atol=1e-12)


def test_closed_form_chain_on_another_knuckle_boom_crane(tmp_path):
    # Other dimensions, offsets off the boom axes, the boom axis flipped, a tilted telescope:
    # still the usual layout, so the closed form applies and must match Pinocchio.
    other = _variant(
        tmp_path,
        "other",
        {
            SLEW: SLEW.replace('xyz="0 0 1.5"', 'xyz="0.4 -0.3 1.5"'),
            MAIN: '<origin xyz="0.3 0 1.1" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>',
            OUTER: '<origin xyz="3.5 0 0.25" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>',
            TELE: '<origin xyz="0.5 0 -0.1" rpy="0 0 0"/>\n    <axis xyz="0.8 0 0.6"/>',
            TIP: TIP.replace('xyz="1.7 0 0"', 'xyz="1.5 0 0.2"'),
        },
    )
    assert other.chain is not None
    for q in random_q(300, 5):
        np.testing.assert_allclose(
            other.chain.jacobian(*q.tolist()), other.tip_jacobian(q), atol=1e-12
        )
    # The resolver on it gives the same answer in closed form as through Pinocchio, and
    # the same through its first case as through the whole closed form.
    r = ca.CartesianResolver(other)
    assert r.closed_form
    slow = ca.CraneModel.from_urdf(other.urdf_path)
    slow.chain = None
    ref = ca.CartesianResolver(slow)
    rng = np.random.default_rng(6)
    for q in random_q(300, 6):
        v = rng.normal(size=3) * rng.uniform(0.0, 2.0)
        a = r.solve(q, v)
        b = r.solve(q, v, A=np.zeros((0, 3)), b=np.zeros(0))  # the whole closed form
        c = ref.solve(q, v)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.qdot, c.qdot, rtol=0, atol=1e-10)
        assert (a.status, a.damped) == (b.status, b.damped) == (c.status, c.damped)


@pytest.mark.parametrize(
    "what, edit",
    [
        ("rotated joint frame", (OUTER, OUTER.replace('rpy="0 0 0"', 'rpy="0.1 0 0"'))),
        ("tip off the boom plane", (OUTER, OUTER.replace('xyz="4 0 0"', 'xyz="4 0.2 0"'))),
        ("booms on different axes", (OUTER, OUTER.replace('xyz="0 -1 0"', 'xyz="0 -0.8 0.6"'))),
        ("tilted slew axis", (SLEW, SLEW.replace('xyz="0 0 1"', 'xyz="0.6 0 0.8"'))),
    ],
)
def test_other_layouts_fall_back_to_pinocchio(tmp_path, what, edit):
    other = _variant(tmp_path, "odd", dict([edit]))
    assert other.chain is None, what
    r = ca.CartesianResolver(other)
    assert not r.closed_form
    q = other.neutral()
    v = np.array([0.05, 0.1, -0.05])
    res = r.solve(q, v)
    assert res.status == "tracked"
    np.testing.assert_allclose(other.tip_jacobian(q) @ res.qdot, v, atol=1e-9)


def test_configuration_checks():
    q = CRANE.neutral()
    assert np.all(q >= CRANE.lower) and np.all(q <= CRANE.upper)
    with pytest.raises(NotWithinConfigurationLimits, match="telescope"):
        CRANE.check_configuration([0.0, 0.0, 0.0, 5.0])
    with pytest.raises(InvalidInput, match="shape"):
        CRANE.tip_position(np.zeros(5))
    with pytest.raises(InvalidInput, match="finite"):
        CRANE.tip_jacobian([0.0, np.nan, 0.0, 0.0])
