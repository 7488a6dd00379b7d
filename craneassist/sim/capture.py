"""The one-time top-down capture of a pile into a :class:`~craneassist.vcam.Reconstruction`.

The paper captures each settled pile once with an orthographic RGB-D camera straight above
it, before any crane is near, with the ground in one uniform bright colour (as log
segmentation would leave it). We cast one vertical ray per map pixel (``rayTestBatch``):
that is the exact orthographic depth of the collision geometry, with no rasteriser's
depth quantisation, and the colour is the flat RGBA of the visual shape each ray hits,
without lighting, i.e. what a segmented reconstruction holds.

:func:`orthographic_camera_image` is PyBullet's own orthographic camera
(``getCameraImage`` with an orthographic projection, TINY renderer), converted to metric
depth; the tests and ``craneassist bench vcam`` compare the virtual camera against it.
"""

from __future__ import annotations

import math

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.vcam.image import rgb_to_grey
from craneassist.vcam.reconstruction import Reconstruction

_RAY_BATCH = 16384  # pybullet's largest rayTestBatch


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def capture_reconstruction(
    p,
    client: int,
    center_xy,
    size: float,
    resolution: int,
    z_top: float = 30.0,
    z_bottom: float = -30.0,
    *,
    z_ref: float = 0.0,
    yaw: float = 0.0,
    ground: float | None = None,
    background_grey: float | None = None,
) -> Reconstruction:
    """Capture what a PyBullet client holds (terrain + logs) as a top-down RGB-D map.

    The pile frame has its origin at ``(center_xy[0], center_xy[1], z_ref)`` in the world
    and is turned by ``yaw`` about the vertical; the map covers ``[-size/2, size/2]^2`` of
    it, ``resolution`` pixels per side, with :class:`Reconstruction`'s pixel convention.

    Args:
        p: the ``pybullet`` module.
        client: physics client id.
        center_xy: (2,) world x, y of the pile frame origin [m].
        size: side of the square map [m].
        resolution: pixels per side.
        z_top, z_bottom: world heights between which each ray runs [m]; everything to be
            captured must lie between them.
        z_ref: world height of the pile frame origin [m]; heights are stored relative to it.
        yaw: yaw of the pile frame in the world [rad].
        ground: height [m, pile frame] stored where a ray hits nothing, and
            ``Reconstruction.ground``. ``None``: the median height seen on the body hit
            most often (the ground; it dwarfs the logs in a capture of the paper's size).
        background_grey: grey stored where a ray hits nothing. ``None``: the grey of the
            body hit most often.

    Returns:
        The frozen :class:`Reconstruction`. Grey is :func:`~craneassist.vcam.rgb_to_grey`
        of each hit visual shape's RGBA colour (textures are not read).

    Raises:
        InvalidInput: non-finite or impossible arguments, or no ray hit anything.
    """
    try:
        cx, cy = (float(v) for v in center_xy)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"center_xy must be 2 numbers [m], got {center_xy!r}") from exc
    vals = (cx, cy, float(size), float(z_top), float(z_bottom), float(z_ref), float(yaw))
    if not all(math.isfinite(v) for v in vals):
        raise InvalidInput(f"capture arguments must be finite, got {vals}")
    if not size > 0:
        raise InvalidInput(f"size must be positive, got {size!r}")
    if int(resolution) != resolution or resolution < 2:
        raise InvalidInput(f"resolution must be an integer >= 2, got {resolution!r}")
    if not z_top > z_bottom:
        raise InvalidInput(f"need z_top > z_bottom, got {z_top!r}, {z_bottom!r}")
    n = int(resolution)
    half = size / 2
    c = (np.arange(n) + 0.5) * (size / n) - half
    xs, ys = np.meshgrid(c, -c)  # row 0 at +y (the top), column 0 at -x
    local = np.stack([xs.ravel(), ys.ravel()])
    world = _rot(yaw) @ local + np.array([[cx], [cy]])
    m = world.shape[1]
    starts = np.column_stack([world.T, np.full(m, z_top)])
    ends = np.column_stack([world.T, np.full(m, z_bottom)])

    p.performCollisionDetection(physicsClientId=client)  # AABBs of bodies never stepped
    body = np.full(m, -1, dtype=np.int64)
    link = np.full(m, -1, dtype=np.int64)
    z = np.zeros(m)
    for k in range(0, m, _RAY_BATCH):
        hits = p.rayTestBatch(
            starts[k : k + _RAY_BATCH].tolist(),
            ends[k : k + _RAY_BATCH].tolist(),
            physicsClientId=client,
        )
        for i, h in enumerate(hits):
            body[k + i] = h[0]
            link[k + i] = h[1]
            z[k + i] = h[3][2]
    hit = body >= 0
    if not hit.any():
        raise InvalidInput(
            f"no ray between z={z_bottom} and z={z_top} hit anything over the {size} m square "
            f"at ({cx}, {cy}): nothing to capture"
        )

    grey = np.empty(m)
    colours: dict[tuple[int, int], float] = {}
    for b, ln in {(int(b), int(ln)) for b, ln in zip(body[hit], link[hit], strict=True)}:
        colours[(b, ln)] = _shape_grey(p, client, b, ln)
    for (b, ln), g in colours.items():
        grey[(body == b) & (link == ln)] = g

    height = z - z_ref
    ids, counts = np.unique(body[hit], return_counts=True)
    main = ids[np.argmax(counts)]
    on_main = hit & (body == main)
    if ground is None:
        ground = float(np.median(height[on_main]))
    if background_grey is None:
        background_grey = float(np.median(grey[on_main]))
    if not (math.isfinite(ground) and math.isfinite(background_grey)):
        raise InvalidInput(
            f"ground and background_grey must be finite, got {ground}, {background_grey}"
        )
    height[~hit] = ground
    grey[~hit] = background_grey
    return Reconstruction(
        height=height.reshape(n, n).astype(np.float32),
        grey=grey.reshape(n, n).astype(np.float32),
        extent=(-half, half, -half, half),
        ground=float(ground),
    )


def _shape_grey(p, client: int, body: int, link: int) -> float:
    """Grey of the first visual shape of ``body``'s ``link`` (white where it has none)."""
    for shape in p.getVisualShapeData(body, physicsClientId=client):
        if shape[1] == link:
            return float(rgb_to_grey(shape[7][:3]))
    return 1.0


def orthographic_projection(side: float, d_near: float = 0.25) -> list[float]:
    """A 4x4 orthographic projection for PyBullet's TINY renderer, column-major (16 floats).

    x and y are the usual orthographic map of a ``side`` x ``side`` m window. The depth row
    is not OpenGL's ``glOrtho``: the TINY renderer derives near/far planes from the matrix
    as if it were perspective (``near = m[14] / (m[10] - 1)``, ``far = m[14] / (m[10] + 1)``)
    and with ``glOrtho`` discards every fragment. Clip ``z = A z_eye + B`` with ``A = -0.9``
    and ``B = d_near (1 - A)`` (``z_eye`` = minus the distance) passes fragments at
    distances ``d_near .. 19 d_near`` [m] from the camera;
    :func:`orthographic_camera_image` inverts PyBullet's depth buffer.
    """
    a, b = _DEPTH_A, d_near * (1 - _DEPTH_A)
    m = np.array([[2 / side, 0, 0, 0], [0, 2 / side, 0, 0], [0, 0, a, b], [0, 0, 0, 1.0]])
    return m.T.ravel().tolist()


_DEPTH_A = -0.9


def _metric_depth(buffer: np.ndarray, d_near: float) -> np.ndarray:
    """Distance from the camera plane [m] from PyBullet's depth buffer for our projection."""
    a, b = _DEPTH_A, d_near * (1 - _DEPTH_A)
    near, far = b / (a - 1), b / (a + 1)
    d = buffer.astype(np.float64)
    # PyBullet: D = F (N + zc) / (2 F N + F zc - N zc), zc the clip z = a * z_eye + b
    zc = far * near * (1 - 2 * d) / (d * (far - near) - far)
    return (b - zc) / a  # zc = a * (-distance) + b


def orthographic_camera_image(
    p,
    client: int,
    eye,
    side: float,
    yaw: float = 0.0,
    resolution: int = 64,
    d_near: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PyBullet's own straight-down orthographic camera (TINY renderer).

    Args:
        eye: (3,) world camera position [m]; it looks straight down.
        side: image side [m]. yaw: camera yaw [rad] (image right = world (cos, sin)).
        resolution: pixels per side. d_near: nearest distance rendered [m] (farthest is
            19 ``d_near``).

    Returns:
        (depth, rgb, seg): (N, N) distance from the camera plane [m] (NaN where nothing
        was hit), (N, N, 3) float RGB in [0, 1], (N, N) int body id (-1: nothing);
        row 0 is the image top (the camera's +y side).
    """
    ex, ey, ez = (float(v) for v in eye)
    up = [-math.sin(yaw), math.cos(yaw), 0.0]
    view = p.computeViewMatrix([ex, ey, ez], [ex, ey, ez - 1.0], up)
    _, _, rgba, dep, seg = p.getCameraImage(
        resolution,
        resolution,
        view,
        orthographic_projection(side, d_near),
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    n = resolution
    seg = np.reshape(np.asarray(seg), (n, n)).astype(np.int64)
    depth = _metric_depth(np.reshape(np.asarray(dep, dtype=np.float64), (n, n)), d_near)
    depth[seg < 0] = np.nan
    rgb = np.reshape(np.asarray(rgba, dtype=np.float64), (n, n, 4))[..., :3] / 255.0
    return depth, rgb, seg
