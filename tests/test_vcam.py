"""Geometry, depth and input laws of the virtual camera (pure numpy, no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.vcam import (
    GREY_WEIGHTS,
    Reconstruction,
    VcamConfig,
    VirtualCamera,
    frames_to_image,
    rgb_to_grey,
    save_frames_png,
)

CFG = VcamConfig()
N = CFG.resolution
DMAX = CFG.depth_max


def pixel_world(cx, cy, z, yaw):
    """World (x, y) of each pixel centre, written out independently of the camera code."""
    s = CFG.s_near + (CFG.s_far - CFG.s_near) * min(max(z / 5.0, 0.0), 1.0)
    k = np.arange(N)
    u = ((k + 0.5) / N - 0.5)[None, :] * s  # image right
    v = (0.5 - (k + 0.5) / N)[:, None] * s  # image up; row 0 at the top
    c, sn = math.cos(yaw), math.sin(yaw)
    return cx + c * u - sn * v, cy + sn * u + c * v, s


def box_recon(x0, x1, y0, y1, top, res=200, half=5.0, grey_box=0.5, grey_ground=0.8):
    d = 2 * half / res
    c = -half + (np.arange(res) + 0.5) * d
    xs, ys = np.meshgrid(c, -c)
    inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    h = np.where(inside, top, 0.0).astype(np.float32)
    g = np.where(inside, grey_box, grey_ground).astype(np.float32)
    return Reconstruction(h, g, (-half, half, -half, half), ground=0.0), d


BOX = (-0.4, 0.8, -0.1, 0.5)
TOP = 0.6
RECON, DELTA = box_recon(*BOX, TOP)
CAM = VirtualCamera()

poses = st.tuples(
    st.floats(-0.2, 0.6), st.floats(0.0, 0.4), st.floats(-1.0, 7.5), st.floats(-math.pi, math.pi)
)


@settings(max_examples=60, deadline=None)
@given(poses)
def test_box_at_predicted_pixels_and_size(pose):
    cx, cy, z, yaw = pose
    img = CAM.render(RECON, (cx, cy, z), yaw)
    assert img.shape == (2, N, N) and img.dtype == np.float32
    X, Y, _ = pixel_world(cx, cy, z, yaw)
    x0, x1, y0, y1 = BOX
    m = 1.01 * DELTA  # bilinear sampling blends within one map pixel of the box's edge
    inner = (X > x0 + m) & (X < x1 - m) & (Y > y0 + m) & (Y < y1 - m)
    outer = (X < x0 - m) | (X > x1 + m) | (Y < y0 - m) | (Y > y1 + m)
    assert inner.sum() > 0  # the camera looks at the box
    np.testing.assert_allclose(img[0][inner], np.clip((z - TOP) / DMAX, 0, 1), atol=1e-5)
    np.testing.assert_allclose(img[0][outer], np.clip(z / DMAX, 0, 1), atol=1e-5)
    np.testing.assert_allclose(img[1][inner], 0.5, atol=1e-5)
    np.testing.assert_allclose(img[1][outer], 0.8, atol=1e-5)
    # size: pixels that read as box (grey below the midpoint) = predicted area up to the rim
    seen = img[1] < 0.65
    assert inner.sum() <= seen.sum() <= (~outer).sum()


@settings(max_examples=40, deadline=None)
@given(poses, st.integers(-3, 3))
def test_quarter_turn_of_grapple_turns_image_back(pose, k):
    """Turning the grapple by k * 90 deg turns the image by -k * 90 deg (np.rot90 with -k)."""
    cx, cy, z, yaw = pose
    a = CAM.render(SMOOTH, (cx, cy, z), yaw)
    b = CAM.render(SMOOTH, (cx, cy, z), yaw + k * math.pi / 2)
    np.testing.assert_allclose(b, np.rot90(a, -k, axes=(1, 2)), atol=2e-4)


def _smooth_recon():
    c = np.linspace(-6, 6, 160)
    xs, ys = np.meshgrid(c, -c)
    h = 0.5 + 0.4 * np.sin(1.3 * xs) * np.cos(0.7 * ys) + 0.05 * xs
    g = 0.5 + 0.3 * np.sin(0.9 * xs + 0.4 * ys)
    return Reconstruction(
        h.astype(np.float32), g.astype(np.float32), (-6.075, 6.075, -6.075, 6.075)
    )


SMOOTH = _smooth_recon()


@settings(max_examples=40, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.2, 1.2))
def test_general_turn_rotates_box_axis_by_minus_theta(theta, box_yaw):
    """A long box at angle alpha appears in the image at angle alpha - theta."""
    res, half = 300, 3.0
    d = 2 * half / res
    c = -half + (np.arange(res) + 0.5) * d
    xs, ys = np.meshgrid(c, -c)
    along = np.cos(box_yaw) * xs + np.sin(box_yaw) * ys
    across = -np.sin(box_yaw) * xs + np.cos(box_yaw) * ys
    inside = (np.abs(along) < 1.0) & (np.abs(across) < 0.15)
    recon = Reconstruction(
        np.where(inside, 0.3, 0.0).astype(np.float32),
        np.where(inside, 0.2, 0.9).astype(np.float32),
        (-half, half, -half, half),
    )
    img = CAM.render(recon, (0.0, 0.0, 0.0), theta)  # 3 m view, 4.7 cm pixels
    w = np.clip((0.9 - img[1]) / 0.7, 0, 1)  # box weight per pixel
    k = np.arange(N) + 0.5
    u, v = np.meshgrid(k, -k)  # image right, image up
    mu_u, mu_v = (w * u).sum() / w.sum(), (w * v).sum() / w.sum()
    cuu = (w * (u - mu_u) ** 2).sum()
    cvv = (w * (v - mu_v) ** 2).sum()
    cuv = (w * (u - mu_u) * (v - mu_v)).sum()
    angle = 0.5 * math.atan2(2 * cuv, cuu - cvv)
    diff = (angle - (box_yaw - theta) + math.pi / 2) % math.pi - math.pi / 2
    assert abs(diff) < math.radians(1.5)


@settings(max_examples=60, deadline=None)
@given(st.floats(-2.0, 6.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_side_follows_near_far_law(z, cx, cy):
    """Depth over a ramp h = 0.1 x - 3 measures the image side; it follows s_near..s_far."""
    c = np.linspace(-10, 10, 201)
    xs, _ = np.meshgrid(c, c)
    recon = Reconstruction(
        (0.1 * xs - 3.0).astype(np.float32),
        np.full(xs.shape, 0.5, np.float32),
        (-10.05, 10.05, -10.05, 10.05),
    )
    img = CAM.render(recon, (cx, cy, z), 0.0)
    slope = (img[0][:, -1] - img[0][:, 0]).mean() * DMAX  # depth change across the image
    side = -slope / (0.1 * (N - 1) / N)
    expected = 3.0 + 12.0 * min(max(z / 5.0, 0.0), 1.0)
    assert side == pytest.approx(expected, rel=1e-4)
    assert CAM.side(z) == pytest.approx(expected)


@settings(max_examples=60, deadline=None)
@given(poses, st.floats(0.0, 2.0))
def test_depth_grows_by_rise(pose, rise):
    """Above h_far the side is constant, so the same points are sampled: depth grows by rise."""
    cx, cy, z, yaw = pose
    z = 5.0 + abs(z) * 0.3
    a = CAM.render(SMOOTH, (cx, cy, z), yaw)
    b = CAM.render(SMOOTH, (cx, cy, z + rise), yaw)
    np.testing.assert_allclose(b[0] - a[0], rise / DMAX, atol=2e-6)
    np.testing.assert_array_equal(b[1], a[1])  # grey does not depend on the distance


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.0, 8.0), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi))
def test_depth_is_distance_from_camera_plane(z, h, yaw):
    """On a flat map at height h every pixel reads clip((z - h) / depth_max, 0, 1)."""
    recon = Reconstruction(
        np.full((8, 8), h, np.float32),
        np.full((8, 8), 0.4, np.float32),
        (-20, 20, -20, 20),
        ground=h,
    )
    img = CAM.render(recon, (0.3, -0.2, z), yaw)
    np.testing.assert_allclose(img[0], np.clip((z - h) / DMAX, 0, 1), atol=2e-6)
    np.testing.assert_allclose(img[1], 0.4, atol=1e-6)


def test_outside_the_map_reads_ground_level_background():
    img = CAM.render(RECON, (40.0, -30.0, 2.0), 0.4)
    np.testing.assert_allclose(img[0], (2.0 - RECON.ground) / DMAX, atol=1e-6)
    np.testing.assert_allclose(img[1], RECON.background_grey, atol=1e-6)
    # background at a ground other than 0
    r = Reconstruction(
        np.zeros((4, 4), np.float32), np.zeros((4, 4), np.float32), (0, 1, 0, 1), ground=-0.7
    )
    img = CAM.render(r, (10.0, 10.0, 1.0), 0.0)
    np.testing.assert_allclose(img[0], 1.7 / DMAX, atol=1e-6)


def test_reconstruction_is_frozen_and_render_is_pure():
    with pytest.raises(ValueError):
        RECON.height[0, 0] = 3.0
    with pytest.raises(AttributeError):
        RECON.ground = 1.0  # type: ignore[misc]
    a = CAM.render(RECON, (0.2, 0.1, 1.0), 0.3)
    CAM.render(SMOOTH, (0.2, 0.1, 1.0), 0.3)  # another reconstruction in between
    b = CAM.render(RECON, (0.2, 0.1, 1.0), 0.3)
    np.testing.assert_array_equal(a, b)
    assert a is not b


@pytest.mark.parametrize(
    "r_rel, yaw",
    [
        ((np.nan, 0.0, 1.0), 0.0),
        ((0.0, 0.0, np.inf), 0.0),
        ((0.0, 0.0, 1.0), np.nan),
        ((0.0, 0.0), 0.0),
        ((0.0, 0.0, 1.0, 2.0), 0.0),
        ("abc", 0.0),
        ((0.0, 0.0, 1.0), "x"),
    ],
)
def test_bad_pose_raises(r_rel, yaw):
    with pytest.raises(InvalidInput):
        CAM.render(RECON, r_rel, yaw)


def test_bad_reconstruction_raises():
    z = np.zeros((4, 4), np.float32)
    with pytest.raises(InvalidInput, match="2-D"):
        Reconstruction(np.zeros(16, np.float32), np.zeros(16, np.float32), (0, 1, 0, 1))
    with pytest.raises(InvalidInput, match="match"):
        Reconstruction(z, np.zeros((4, 5), np.float32), (0, 1, 0, 1))
    with pytest.raises(InvalidInput, match="extent"):
        Reconstruction(z, z, (0, 0, 0, 1))  # zero extent
    with pytest.raises(InvalidInput, match="extent"):
        Reconstruction(z, z, (0, 1, 2, 2))
    with pytest.raises(InvalidInput, match="Reconstruction"):
        CAM.render(np.zeros((2, 64, 64)), (0, 0, 1), 0.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kw",
    [
        {"resolution": 1},
        {"resolution": 6.5},
        {"s_near": 0.0},
        {"s_far": -1.0},
        {"depth_max": float("nan")},
        {"h_near": 5.0, "h_far": 5.0},
    ],
)
def test_bad_config_raises(kw):
    with pytest.raises(InvalidInput):
        VcamConfig(**kw)


def test_config_defaults_are_the_papers():
    assert (CFG.resolution, CFG.s_near, CFG.s_far, CFG.h_near, CFG.h_far) == (
        64,
        3.0,
        15.0,
        0.0,
        5.0,
    )
    other = VirtualCamera(VcamConfig(resolution=32))
    assert other.render(RECON, (0, 0, 1), 0).shape == (2, 32, 32)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.05, 0.95),
    st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
)
def test_grey_of_grey_log_stays_in_its_band(g, rel):
    rgb = np.array([g * (1 + e) for e in rel])
    grey = float(rgb_to_grey(rgb))
    assert 0.9 * g - 1e-6 <= grey <= 1.1 * g + 1e-6
    # and the camera passes it through unchanged inside a patch of that grey
    recon = Reconstruction(
        np.zeros((6, 6), np.float32), np.full((6, 6), grey, np.float32), (-10, 10, -10, 10)
    )
    img = CAM.render(recon, (0, 0, 1.0), 0.2)
    assert np.all((img[1] >= 0.9 * g - 1e-5) & (img[1] <= 1.1 * g + 1e-5))


def test_rgb_to_grey_weights_and_inputs():
    assert sum(GREY_WEIGHTS) == pytest.approx(1.0)
    np.testing.assert_allclose(rgb_to_grey(np.eye(3)), GREY_WEIGHTS, rtol=1e-6)
    np.testing.assert_allclose(rgb_to_grey(np.array([255, 255, 255], np.uint8)), 1.0, rtol=1e-6)
    assert rgb_to_grey([0.2, 0.4, 0.6, 0.5]) == pytest.approx(
        0.299 * 0.2 + 0.587 * 0.4 + 0.114 * 0.6
    )
    assert rgb_to_grey(np.zeros((5, 7, 3))).shape == (5, 7)
    with pytest.raises(InvalidInput):
        rgb_to_grey([0.1, 0.2])
    with pytest.raises(InvalidInput):
        rgb_to_grey([np.nan, 0.2, 0.3])


def test_save_frames_png_round_trip(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(3)
    frames = rng.random((3, 2, 64, 64)).astype(np.float32)
    path = save_frames_png(frames, tmp_path / "strip.png", scale=2, gap=3)
    back = np.asarray(Image.open(path))
    assert back.shape == (2 * 128 + 3 * 3, 3 * 128 + 4 * 3)
    np.testing.assert_array_equal(back, frames_to_image(frames, 2, 3))
    # tile of frame 1, grey channel, is the frame itself (nearest upscaling)
    x, y = 3 + 1 * (128 + 3), 3 + 128 + 3
    np.testing.assert_array_equal(
        back[y : y + 128 : 2, x : x + 128 : 2], np.round(frames[1, 1] * 255).astype(np.uint8)
    )
    one = save_frames_png(frames[0], tmp_path / "one.png", scale=1, gap=0)
    assert np.asarray(Image.open(one)).shape == (128, 64)
    with pytest.raises(InvalidInput):
        save_frames_png(np.zeros((3, 64, 64)), tmp_path / "bad.png")


def reference_render(recon: Reconstruction, cx, cy, z, yaw):
    """Textbook bilinear sampling, float64, one corner at a time (pixel centres at +0.5)."""
    X, Y, _ = pixel_world(cx, cy, z, yaw)
    H, W = recon.shape
    x0, x1, y0, y1 = recon.extent
    f = (X - x0) / ((x1 - x0) / W) - 0.5  # continuous column; map pixel j centre at f = j
    g = (y1 - Y) / ((y1 - y0) / H) - 0.5

    def sample(m, outside):
        pad = np.pad(m.astype(np.float64), 2, constant_values=outside)
        ff = np.clip(f + 2, 0, W + 3 - 1e-9)
        gg = np.clip(g + 2, 0, H + 3 - 1e-9)
        j, i = np.floor(ff).astype(int), np.floor(gg).astype(int)
        a, b = ff - j, gg - i
        return (
            (1 - a) * (1 - b) * pad[i, j]
            + a * (1 - b) * pad[i, j + 1]
            + (1 - a) * b * pad[i + 1, j]
            + a * b * pad[i + 1, j + 1]
        )

    depth = np.clip((z - sample(recon.height, recon.ground)) / DMAX, 0, 1)
    return np.stack([depth, sample(recon.grey, recon.background_grey)])


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.floats(-4, 4),
    st.floats(-4, 4),
    st.floats(-1, 7),
    st.floats(-4, 4),
)
def test_matches_reference_bilinear_sampling(seed, cx, cy, z, yaw):
    """Exactly the bilinear value of the map at each pixel centre, inside and beyond the map."""
    rng = np.random.default_rng(seed)
    h, w = rng.integers(2, 90, size=2)
    x0, y0 = rng.uniform(-5, 0, size=2)
    recon = Reconstruction(
        rng.uniform(-1, 1, (h, w)).astype(np.float32),
        rng.uniform(0, 1, (h, w)).astype(np.float32),
        (x0, x0 + rng.uniform(0.5, 9), y0, y0 + rng.uniform(0.5, 9)),
        ground=float(rng.uniform(-1, 0)),
    )
    np.testing.assert_allclose(
        CAM.render(recon, (cx, cy, z), yaw), reference_render(recon, cx, cy, z, yaw), atol=3e-5
    )


def clamped_render(recon: Reconstruction, cx, cy, z, yaw, cfg: VcamConfig = CFG):
    """The render before its shortcuts: both coordinates clamped into the padded map every
    time, depth always clamped, one channel after the other (float32, the same operations)."""
    n = cfg.resolution
    c = (np.arange(n, dtype=np.float64) + 0.5) / n - 0.5
    grid = np.stack([np.ones(n * n), np.tile(c, n), np.repeat(-c, n)]).astype(np.float32)
    h, w = recon.shape
    hp, wp = h + 4, w + 4
    maps = []
    for m, outside in (
        (-recon.height.astype(np.float64) / cfg.depth_max, -recon.ground / cfg.depth_max),
        (recon.grey.astype(np.float64), recon.background_grey),
    ):
        pad = np.full((hp + 1, wp + 1), outside)
        pad[2 : 2 + h, 2 : 2 + w] = m
        maps.append(pad)
    x0, x1, y0, y1 = recon.extent
    ix, iy = w / (x1 - x0), h / (y1 - y0)
    s = cfg.side(z)
    cs, sn = math.cos(yaw) * s, math.sin(yaw) * s
    m = np.array(
        [[(cx - x0) * ix + 1.5, cs * ix, -sn * ix], [(y1 - cy) * iy + 1.5, -sn * iy, -cs * iy]],
        dtype=np.float32,
    )
    f, g = m @ grid
    f = np.clip(f, 0, np.float32(wp - 1 - 1e-3))
    g = np.clip(g, 0, np.float32(hp - 1 - 1e-3))
    j, i = np.floor(f), np.floor(g)
    fx, fy = f - j, g - i
    j, i = j.astype(int), i.astype(int)
    out = []
    for pad in maps:
        a = pad[i, j].astype(np.float32)
        b = (pad[i, j + 1] - pad[i, j]).astype(np.float32)
        cc = (pad[i + 1, j] - pad[i, j]).astype(np.float32)
        d = (pad[i + 1, j + 1] - pad[i + 1, j] - pad[i, j + 1] + pad[i, j]).astype(np.float32)
        out.append((b * fx + a) + (d * fx + cc) * fy)
    out[0] = np.clip(out[0] + np.float32(z / cfg.depth_max), 0, 1)
    return np.stack(out).reshape(2, n, n)


EQUIV_RECONS = [RECON, SMOOTH, box_recon(-3, -1, 2, 4, 2.5, res=37, half=4.0)[0]]
EQUIV_CAMS = [(CFG, CAM), (VcamConfig(resolution=17, depth_max=2.0), None)]


@settings(max_examples=120, deadline=None)
@given(
    st.integers(0, len(EQUIV_RECONS) - 1),
    st.integers(0, len(EQUIV_CAMS) - 1),
    st.floats(-15, 15),
    st.floats(-15, 15),
    st.floats(-2, 12),
    st.floats(-7, 7),
)
def test_shortcuts_change_nothing(k, c, cx, cy, z, yaw):
    """Clamping only where a view leaves the map, rows read through take(mode="clip"), depth
    clamped only when the map's heights can leave [0, 1]: the same image as clamping always,
    for views inside, across the map's edges, beyond it and below its top."""
    cfg, cam = EQUIV_CAMS[c]
    cam = cam or VirtualCamera(cfg)
    recon = EQUIV_RECONS[k]
    np.testing.assert_allclose(
        cam.render(recon, (cx, cy, z), yaw),
        clamped_render(recon, cx, cy, z, yaw, cfg),
        rtol=0,
        atol=1e-6,
    )


@pytest.mark.parametrize("far", [1e5, 1e7, 1e30])
def test_far_outside_the_map_reads_background(far):
    """Rows far above or below the map (beyond where float32 indices stay exact) and
    columns far beside it read the background, without a warning."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for r in ((0.3, far, 2.0), (0.3, -far, 2.0), (far, 0.3, 2.0), (-far, -far, 2.0)):
            img = CAM.render(RECON, r, 0.7)
            np.testing.assert_allclose(img[0], 2.0 / DMAX, atol=1e-6)
            np.testing.assert_allclose(img[1], RECON.background_grey, atol=1e-6)
