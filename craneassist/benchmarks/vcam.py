"""Measure one virtual-camera render against PyBullet's ``getCameraImage`` of the same view.

Three scenes, each timed in the same run: the simulated World with the crane and a library
pile beside the forwarder (what a PyBullet camera in the env would have to render; the
targets are judged on it), the pile library's own pile alone (``generate_pile``: Perlin
terrain patch, flat apron, logs, captured once as the library does) in a fresh client, and a
lighter one (logs settled on one flat box). For each: the median of
single 64 x 64 renders of the virtual camera over random poses, and of PyBullet's
TINY-renderer ``getCameraImage`` (64 x 64, orthographic, same poses) on that scene, each
in its own tight loop, the two loops alternating in blocks so that both see the same load.
If OpenCV is installed, the same render through ``cv2.warpAffine`` is timed interleaved with
the numpy one (both medians of that loop are printed), with its largest deviation from the
exact bilinear image (OpenCV's fixed-point 1/32-pixel weights). ``--strip PATH`` also saves
the frames of a descending approach over the pile as a PNG (docs/img/vcam_strip.png).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from craneassist.argtypes import HelpFormatter, description, positive_float, positive_int

_BLOCKS = 10  # the render and PyBullet loops alternate in this many blocks
_CV_RENDERS = 1000  # most poses of the interleaved OpenCV comparison


def build_pile(p, n_logs: int = 5, seed: int = 0, settle_s: float = 2.0) -> int:
    """A DIRECT client with a flat ground slab (top at z = 0) and ``n_logs`` settled logs."""
    from craneassist.sim.config import SimConfig
    from craneassist.sim.logs import create_log

    cfg = SimConfig()
    c = p.connect(p.DIRECT)
    half = [cfg.terrain.size / 2, cfg.terrain.size / 2, 0.05]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half, rgbaColor=[*cfg.terrain.colour, 1.0], physicsClientId=c
    )
    p.createMultiBody(0, col, vis, [0, 0, -0.05], physicsClientId=c)
    p.setGravity(0, 0, -9.81, physicsClientId=c)
    p.setTimeStep(1 / cfg.machine.physics_hz, physicsClientId=c)
    rng = np.random.default_rng(seed)
    pc, lc = cfg.pile, cfg.log
    for k in range(n_logs):
        grey = lc.grey * (1 + lc.grey_variation * float(np.clip(rng.normal(), -2, 2)))
        pos = [
            rng.normal(0, pc.offset_std),
            rng.normal(0, pc.offset_std),
            0.15 + k * (lc.thickness + pc.drop_gap),
        ]
        q = p.getQuaternionFromEuler([0, 0, rng.normal(0, pc.yaw_std)])
        create_log(p, c, pos, q, grey, lc)
    for _ in range(int(settle_s * cfg.machine.physics_hz)):
        p.stepSimulation(physicsClientId=c)
    return c


def approach_frames(cam, recon, n: int = 8) -> np.ndarray:
    """Frames along a descending approach: from 6 m up and 3 m off to 0.3 m over the centre."""
    t = np.linspace(0.0, 1.0, n)
    frames = [
        cam.render(recon, (-2.5 * (1 - a), -1.5 * (1 - a), 6.0 - 5.7 * a), 0.8 * a) for a in t
    ]
    return np.stack(frames)


def cv2_renderer(cam):
    """The same render through OpenCV's ``warpAffine`` (INTER_LINEAR, constant border at the
    ground height and background grey), or None when OpenCV is not installed.

    Kept here as a measured alternative: OpenCV interpolates with
    fixed-point weights (1/32 of a pixel), so it is not the exact bilinear value the camera
    promises, and at 64 x 64 it is not faster either (see the printed figures).
    """
    try:
        import cv2
    except ImportError:
        return None
    maps: dict[int, tuple] = {}
    n = cam.config.resolution
    a = 0.5 / n - 0.5  # offset of pixel 0's centre from the image centre, in image sides

    def render(recon, r_rel, yaw):
        x, y, z = (float(v) for v in r_rel)
        key = id(recon)
        if key not in maps:
            hg = np.ascontiguousarray(np.dstack([recon.height, recon.grey]), dtype=np.float32)
            maps[key] = (recon, hg, (recon.ground, recon.background_grey, 0.0, 0.0))
        _, hg, border = maps[key]
        h, w = recon.shape
        x0, x1, y0, y1 = recon.extent
        ix, iy = w / (x1 - x0), h / (y1 - y0)
        s = cam.config.side(z)
        c, sn = math.cos(yaw) * s, math.sin(yaw) * s
        # map column of output pixel (k, i): (X - x0) ix - 0.5 with X = x + c u - sn v,
        # u = (k + 0.5) / n - 0.5, v = 0.5 - (i + 0.5) / n (the camera's pixel centres)
        m = np.array(
            [
                [c * ix / n, sn * ix / n, (x - x0) * ix - 0.5 + (c + sn) * ix * a],
                [-sn * iy / n, c * iy / n, (y1 - y) * iy - 0.5 + (c - sn) * iy * a],
            ]
        )
        out = cv2.warpAffine(
            hg,
            m,
            (n, n),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )
        img = out.transpose(2, 0, 1).copy()
        np.clip((z - img[0]) / cam.config.depth_max, 0.0, 1.0, out=img[0])
        return img

    return render


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist bench vcam``."""
    parser.add_argument(
        "--renders", type=positive_int, default=5000, help="virtual-camera renders timed"
    )
    parser.add_argument(
        "--pybullet", type=positive_int, default=300, help="getCameraImage calls timed"
    )
    parser.add_argument("--logs", type=positive_int, default=5, help="logs in the pile")
    parser.add_argument(
        "--resolution",
        type=positive_int,
        default=None,
        help="capture pixels per side (default: PileConfig.capture_resolution)",
    )
    parser.add_argument(
        "--size",
        type=positive_float,
        default=None,
        help="capture side [m] (default: PileConfig.capture_size)",
    )
    parser.add_argument(
        "--strip", type=Path, default=None, help="also save an approach strip PNG here"
    )


def run(args: argparse.Namespace) -> int:
    """Time the renders, print the figures; exit 1 if a target is missed."""
    from craneassist.sim.bullet import import_pybullet

    p = import_pybullet()

    from craneassist.sim.capture import capture_reconstruction, orthographic_projection
    from craneassist.sim.config import PileConfig
    from craneassist.sim.piles import generate_pile, spawn_pile
    from craneassist.vcam import VirtualCamera, save_frames_png

    pc = PileConfig()
    res = args.resolution or pc.capture_resolution
    size = args.size or pc.capture_size
    cam = VirtualCamera()
    cv_render = cv2_renderer(cam)
    n = cam.config.resolution
    rng = np.random.default_rng(1)
    poses = [
        ((rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.5, 6)), rng.uniform(-3, 3))
        for _ in range(args.renders)
    ]

    pile = generate_pile(0, n_logs=args.logs)
    paper = p.connect(p.DIRECT)
    spawn_pile(p, paper, pile)
    flat = build_pile(p, args.logs)
    t0 = time.perf_counter()
    flat_recon = capture_reconstruction(p, flat, (0.0, 0.0), size, res)
    t_capture = time.perf_counter() - t0
    # What a PyBullet camera on the grapple would render inside the simulator: the World with
    # the crane and this pile placed beside the forwarder (the env's alternative to the vcam).
    from craneassist.sim.world import World

    world = World()
    origin = (0.0, 5.5, 0.0)
    world.reset(pile=pile, pile_pose=(*origin, 0.0))
    scenes = [
        (
            "simulated world: crane + the library pile (what the env would render)",
            world.client,
            pile.reconstruction,
            origin,
        ),
        ("pile library pile alone (terrain + apron + logs)", paper, pile.reconstruction, (0, 0, 0)),
        ("flat box + logs", flat, flat_recon, (0, 0, 0)),
    ]
    print(
        f"{args.logs} logs; capture {res} x {res} px over {size} m "
        f"({t_capture * 1e3:.0f} ms, once per pile); timings are medians of single calls "
        "on a shared machine"
    )
    ok = True
    for k, (name, client, recon, (ox, oy, oz)) in enumerate(scenes):
        cam.render(recon, *poses[0])  # first call builds the per-reconstruction tables
        ours = np.empty(len(poses))
        theirs = np.empty(args.pybullet)
        # Each contender runs in its own tight loop of single timed calls; the two loops
        # alternate in blocks, so that both see the same (shared, drifting) machine load.
        r_cut = np.linspace(0, len(poses), _BLOCKS + 1).astype(int)
        p_cut = np.linspace(0, args.pybullet, _BLOCKS + 1).astype(int)
        for b in range(_BLOCKS):
            for i in range(r_cut[b], r_cut[b + 1]):
                r, yaw = poses[i]
                t = time.perf_counter()
                cam.render(recon, r, yaw)
                ours[i] = time.perf_counter() - t
            for i in range(p_cut[b], p_cut[b + 1]):
                (x, y, z), yaw = poses[i % len(poses)]
                z = max(z, 1.5)  # above the pile, so PyBullet draws it
                up = [-math.sin(yaw), math.cos(yaw), 0.0]
                x, y, z = x + ox, y + oy, z + oz
                view = p.computeViewMatrix([x, y, z], [x, y, z - 1.0], up)
                proj = orthographic_projection(cam.side(z))
                t = time.perf_counter()
                p.getCameraImage(
                    n, n, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
                )
                theirs[i] = time.perf_counter() - t
        m_ours, m_theirs = float(np.median(ours)), float(np.median(theirs))
        cv_line = "  opencv warpAffine render: not installed (pip install opencv-python-headless)"
        if cv_render is not None:
            # interleaved with the numpy render, so both see the same load (and each other's
            # effect on the caches, which costs either of them more than a tight loop does)
            n_cv = min(len(poses), _CV_RENDERS)
            mine, cv_t = np.empty(n_cv), np.empty(n_cv)
            cv_render(recon, *poses[0])
            for i, (r, yaw) in enumerate(poses[:n_cv]):
                t = time.perf_counter()
                cam.render(recon, r, yaw)
                mine[i] = time.perf_counter() - t
                t = time.perf_counter()
                cv_render(recon, r, yaw)
                cv_t[i] = time.perf_counter() - t
            devs = np.array(
                [
                    np.max(
                        np.abs(cv_render(recon, r, yaw) - cam.render(recon, r, yaw)), axis=(1, 2)
                    )
                    for r, yaw in poses[:200]
                ]
            ).max(axis=0)
            m_cv, m_mine = float(np.median(cv_t)), float(np.median(mine))
            cv_line = (
                f"  opencv warpAffine render {n}x{n}:   median {m_cv * 1e6:8.1f} us, interleaved "
                f"with the numpy render (median {m_mine * 1e6:.1f} us there: "
                f"{m_cv / m_mine:.2f}x its time); largest deviation "
                f"from the exact bilinear render: depth {devs[0]:.1e}, grey {devs[1]:.1e}"
            )
        ratio = m_theirs / m_ours
        if k == 0:  # the target is judged on the env's own scene
            ok &= ratio >= 30 and m_ours < 100e-6
        print(f"\n{name}:")
        print(
            f"  virtual camera render {n}x{n}:      median {m_ours * 1e6:8.1f} us "
            f"(p10 {np.percentile(ours, 10) * 1e6:.1f}, p90 {np.percentile(ours, 90) * 1e6:.1f}; "
            f"{len(ours)} renders)"
        )
        print(
            f"  pybullet getCameraImage TINY {n}x{n}: median {m_theirs * 1e6:8.1f} us "
            f"(p10 {np.percentile(theirs, 10) * 1e6:.1f}, "
            f"p90 {np.percentile(theirs, 90) * 1e6:.1f}; {len(theirs)} calls)"
        )
        judged = " (targets: >= 30x and < 100 us per render)" if k == 0 else ""
        print(f"  ratio: {ratio:.0f}x{judged}")
        print(cv_line)
    world.close()
    p.disconnect(paper)
    p.disconnect(flat)
    recon = pile.reconstruction
    if args.strip:
        path = save_frames_png(approach_frames(cam, recon), args.strip)
        print(f"approach strip saved to {path}")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="craneassist bench vcam",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
