"""``craneassist bench vcam``: one virtual-camera render vs PyBullet's ``getCameraImage``.

Two scenes, each timed in the same run: the pile library's own pile (``generate_pile``:
Perlin terrain patch, flat apron, logs, captured once as the library does) spawned in a
fresh client, and a lighter one (logs settled on one flat box). For each: the median of
single 64 x 64 renders of the virtual camera over random poses, and of PyBullet's
TINY-renderer ``getCameraImage`` (64 x 64, orthographic, same poses) on that scene.
``--strip PATH`` also saves the frames of a descending approach over the pile as a PNG
(docs/img/vcam_strip.png).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="craneassist bench vcam", description=__doc__.split("\n")[0])
    ap.add_argument("--renders", type=int, default=5000, help="virtual-camera renders timed")
    ap.add_argument("--pybullet", type=int, default=300, help="getCameraImage calls timed")
    ap.add_argument("--logs", type=int, default=5, help="logs in the pile")
    ap.add_argument(
        "--resolution",
        type=int,
        default=None,
        help="capture pixels per side (default: PileConfig.capture_resolution)",
    )
    ap.add_argument(
        "--size",
        type=float,
        default=None,
        help="capture side [m] (default: PileConfig.capture_size)",
    )
    ap.add_argument("--strip", default=None, help="also save an approach strip PNG here")
    args = ap.parse_args(argv)

    import pybullet as p

    from craneassist.sim.capture import capture_reconstruction, orthographic_projection
    from craneassist.sim.config import PileConfig
    from craneassist.sim.piles import generate_pile, spawn_pile
    from craneassist.vcam import VirtualCamera, save_frames_png

    pc = PileConfig()
    res = args.resolution or pc.capture_resolution
    size = args.size or pc.capture_size
    cam = VirtualCamera()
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
    scenes = [
        ("pile library pile (terrain + apron + logs)", paper, pile.reconstruction),
        ("flat box + logs", flat, flat_recon),
    ]
    print(
        f"{args.logs} logs; capture {res} x {res} px over {size} m "
        f"({t_capture * 1e3:.0f} ms, once per pile); timings are medians of single calls "
        "on a shared machine"
    )
    ok = True
    for name, client, recon in scenes:
        cam.render(recon, *poses[0])  # first call builds the per-reconstruction tables
        ours = np.empty(len(poses))
        for i, (r, yaw) in enumerate(poses):
            t = time.perf_counter()
            cam.render(recon, r, yaw)
            ours[i] = time.perf_counter() - t
        theirs = np.empty(args.pybullet)
        for i in range(args.pybullet):
            (x, y, z), yaw = poses[i % len(poses)]
            z = max(z, 1.5)  # above the pile, so PyBullet draws it
            up = [-math.sin(yaw), math.cos(yaw), 0.0]
            view = p.computeViewMatrix([x, y, z], [x, y, z - 1.0], up)
            proj = orthographic_projection(cam.side(z))
            t = time.perf_counter()
            p.getCameraImage(n, n, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client)
            theirs[i] = time.perf_counter() - t
        m_ours, m_theirs = float(np.median(ours)), float(np.median(theirs))
        ratio = m_theirs / m_ours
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
        print(f"  ratio: {ratio:.0f}x (targets: >= 30x and < 100 us per render)")
    p.disconnect(paper)
    p.disconnect(flat)
    recon = pile.reconstruction
    if args.strip:
        path = save_frames_png(approach_frames(cam, recon), args.strip)
        print(f"approach strip saved to {path}")
    return 0 if ok else 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
