"""The top-down capture and the virtual camera against PyBullet's own orthographic camera."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.sim.bullet import import_pybullet
from craneassist.sim.capture import capture_reconstruction, orthographic_camera_image
from craneassist.sim.config import LogConfig
from craneassist.sim.logs import create_log
from craneassist.vcam import VcamConfig, VirtualCamera, rgb_to_grey

GROUND_RGB = (0.55, 0.85, 0.35)
LOG = LogConfig()
LOG_GREY = 0.5

p = import_pybullet()


def _client_with_ground() -> int:
    c = p.connect(p.DIRECT)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[4, 4, 0.05], physicsClientId=c)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[4, 4, 0.05], rgbaColor=[*GROUND_RGB, 1], physicsClientId=c
    )
    p.createMultiBody(0, col, vis, [0, 0, -0.05], physicsClientId=c)  # top face at z = 0
    return c


@pytest.fixture(scope="module")
def pile():
    """Four logs dropped on flat ground, settled for one second; greys within 10 % of 0.5."""
    c = _client_with_ground()
    p.setGravity(0, 0, -9.81, physicsClientId=c)
    p.setTimeStep(1 / 60, physicsClientId=c)
    rng = np.random.default_rng(7)
    greys = {}
    for k in range(4):
        g = LOG_GREY * (1 + 0.1 * float(np.clip(rng.normal(), -1, 1)))
        q = p.getQuaternionFromEuler([0, 0, rng.normal(0, 0.25)])
        b = create_log(p, c, [rng.normal(0, 0.4), rng.normal(0, 0.4), 0.2 + 0.25 * k], q, g, LOG)
        greys[b] = g
    for _ in range(60):
        p.stepSimulation(physicsClientId=c)
    recon = capture_reconstruction(p, c, (0.0, 0.0), 6.0, 256)  # 2.3 cm map pixels
    yield c, recon, greys
    p.disconnect(c)


def _interior(seg: np.ndarray) -> np.ndarray:
    """Pixels whose 8 neighbours show the same body (away from every silhouette edge)."""
    keep = np.ones(seg.shape, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            keep &= np.roll(np.roll(seg, di, 0), dj, 1) == seg
    keep[[0, -1], :] = keep[:, [0, -1]] = False
    return keep


# Side 2 m at any height: 3.1 cm camera pixels make the 0.2 m logs 6 pixels wide, and the
# PyBullet camera must sit above the pile (it renders nothing nearer than 0.25 m).
AGREE = VirtualCamera(VcamConfig(s_near=2.0, s_far=2.0))


@settings(max_examples=12, deadline=None)
@given(
    st.floats(1.0, 2.0), st.floats(-math.pi, math.pi), st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)
)
def test_depth_agrees_with_pybullet_orthographic_camera(pile, z, yaw, x, y):
    """Depth within a few cm of PyBullet's own orthographic depth over the logs.

    Tolerance: a log's top is not smooth. The 45-degree-turned cuboid's faces rise at 45
    degrees and meet the flat top of the other cuboid in a 4.1 cm vertical step
    (0.0707 - 0.0293 m) at +-7 cm from the axis. PyBullet samples the exact surface at a
    point; the reconstruction (2.3 cm pixels) blends within one pixel, so near a step the
    two can differ by up to the step plus one pixel of 45-degree slope: 4.1 + 2.3 = 6.4 cm.
    Away from steps they agree to millimetres, so the median and 95th percentile are held
    far tighter than that bound. Log-on-log and log-on-ground silhouettes (0.1 - 0.3 m
    jumps) are left out by keeping only pixels whose 8 neighbours show the same log.
    """
    c, recon, greys = pile
    s = AGREE.side(z)
    depth, _, seg = orthographic_camera_image(p, c, (x, y, z), s, yaw)
    # TINY samples pixel corners: move our camera half a pixel left and down to match
    h = s / (2 * 64)
    cy, sy = math.cos(yaw), math.sin(yaw)
    img = AGREE.render(recon, (x - h * cy + h * sy, y - h * sy - h * cy, z), yaw)
    ours = img[0] * AGREE.config.depth_max
    logs = _interior(seg) & np.isin(seg, list(greys))
    assert logs.sum() > 200
    err = np.abs(ours - depth)[logs]
    assert np.median(err) < 0.005
    assert np.percentile(err, 95) < 0.025
    assert err.max() < 0.064
    ground = _interior(seg) & (seg == 0)
    assert np.median(np.abs(ours - depth)[ground]) < 1e-3
    # grey of the logs stays within the 10 % band around their grey
    band = img[1][logs]
    assert band.min() >= 0.9 * LOG_GREY - 1e-4 and band.max() <= 1.1 * LOG_GREY + 1e-4


def test_capture_of_a_box_is_exact():
    """A box of known footprint, top and colour, captured in a turned and raised pile frame."""
    c = _client_with_ground()
    try:
        rgb = (0.2, 0.4, 0.9)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.6, 0.3, 0.25], physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.6, 0.3, 0.25], rgbaColor=[*rgb, 1], physicsClientId=c
        )
        p.createMultiBody(0, col, vis, [1.0, 0.5, 0.25], physicsClientId=c)  # top at z = 0.5
        yaw = 0.3
        recon = capture_reconstruction(p, c, (1.0, 0.5), 10.0, 200, z_ref=0.1, yaw=yaw)
        assert recon.extent == (-5.0, 5.0, -5.0, 5.0)
        n, d = 200, 0.05
        cc = -5 + (np.arange(n) + 0.5) * d
        xs, ys = np.meshgrid(cc, -cc)
        # pile-frame pixel centres into the box's (world-aligned) frame
        bx = math.cos(yaw) * xs - math.sin(yaw) * ys
        by = math.sin(yaw) * xs + math.cos(yaw) * ys
        inside = (np.abs(bx) < 0.6 - 1e-3) & (np.abs(by) < 0.3 - 1e-3)
        outside = (np.abs(bx) > 0.6 + 1e-3) | (np.abs(by) > 0.3 + 1e-3)
        on_ground = outside & (np.abs(bx + 1.0) < 3.99) & (np.abs(by + 0.5) < 3.99)  # on the slab
        beyond = (np.abs(bx + 1.0) > 4.01) | (np.abs(by + 0.5) > 4.01)  # rays miss the slab
        np.testing.assert_allclose(recon.height[inside], 0.5 - 0.1, atol=1e-4)
        np.testing.assert_allclose(recon.height[on_ground], -0.1, atol=1e-4)
        np.testing.assert_allclose(recon.grey[inside], rgb_to_grey(rgb), atol=1e-6)
        np.testing.assert_allclose(recon.grey[on_ground], rgb_to_grey(GROUND_RGB), atol=1e-6)
        # misses: the ground (the body seen most) fills in
        assert beyond.any()
        assert recon.ground == pytest.approx(-0.1, abs=1e-4)
        np.testing.assert_allclose(recon.height[beyond], recon.ground)
        np.testing.assert_allclose(recon.grey[beyond], rgb_to_grey(GROUND_RGB), atol=1e-6)
        explicit = capture_reconstruction(
            p, c, (1.0, 0.5), 10.0, 40, ground=-2.0, background_grey=0.9, yaw=yaw
        )
        assert explicit.ground == -2.0 and explicit.background_grey == pytest.approx(0.9)
        corner = (0, 0)  # pile-frame (-4.9, 4.9) lies off the slab
        assert explicit.height[corner] == -2.0 and explicit.grey[corner] == pytest.approx(0.9)
        assert explicit.height[20, 20] == pytest.approx(0.5, abs=1e-4)  # box top, z_ref = 0
    finally:
        p.disconnect(c)


def test_capture_bad_input():
    c = _client_with_ground()
    try:
        with pytest.raises(InvalidInput, match="nothing to capture"):
            capture_reconstruction(p, c, (50.0, 50.0), 2.0, 8)
        with pytest.raises(InvalidInput):
            capture_reconstruction(p, c, (np.nan, 0.0), 2.0, 8)
        with pytest.raises(InvalidInput):
            capture_reconstruction(p, c, (0.0,), 2.0, 8)
        with pytest.raises(InvalidInput):
            capture_reconstruction(p, c, (0.0, 0.0), 0.0, 8)
        with pytest.raises(InvalidInput):
            capture_reconstruction(p, c, (0.0, 0.0), 2.0, 1)
        with pytest.raises(InvalidInput):
            capture_reconstruction(p, c, (0.0, 0.0), 2.0, 8, z_top=-1.0, z_bottom=1.0)
    finally:
        p.disconnect(c)
