"""Pictures of a pile: the scene with its target log tinted, and its reconstruction."""

from __future__ import annotations

import numpy as np

from craneassist.sim.bullet import import_pybullet
from craneassist.sim.config import SimConfig
from craneassist.sim.piles import Pile, spawn_pile


def render_pile(
    pile: Pile,
    width: int = 640,
    height: int = 480,
    eye: tuple[float, float, float] = (4.0, -4.5, 3.2),
    target: tuple[float, float, float] = (0.0, 0.0, 0.0),
    cfg: SimConfig | None = None,
) -> np.ndarray:
    """(height, width, 3) uint8 RGB picture of a pile (TINY renderer, fresh DIRECT client).

    The target log is tinted red so the picture shows which log the agent should grasp.
    """
    p = import_pybullet()

    client = p.connect(p.DIRECT)
    try:
        sp = spawn_pile(p, client, pile, cfg=cfg)
        p.changeVisualShape(
            sp.target_id, -1, rgbaColor=[0.8, 0.25, 0.2, 1.0], physicsClientId=client
        )
        view = p.computeViewMatrix(list(eye), list(target), [0, 0, 1], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(50.0, width / height, 0.1, 60.0, physicsClientId=client)
        img = p.getCameraImage(
            width,
            height,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=[2, -1, 4],
            shadow=1,
            physicsClientId=client,
        )
        rgba = np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)
        return rgba[:, :, :3].copy()
    finally:
        p.disconnect(physicsClientId=client)


def render_pile_png(pile: Pile, path, width: int = 640, cfg: SimConfig | None = None):
    """Write :func:`render_pile` (and the pile's reconstruction, if any) to a PNG; returns the path.

    With a reconstruction the picture has three panels: the rendered pile, the
    reconstruction's height map and its greyscale.
    """
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    rgb = render_pile(pile, width, int(width * 0.75), cfg=cfg)
    rec = pile.reconstruction
    n = 3 if rec is not None else 1
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n + (1.2 if n > 1 else 0), 4.0), squeeze=False)
    axes = axes[0]
    axes[0].imshow(rgb)
    axes[0].set_title(f"pile seed {pile.seed}: {pile.n_logs} logs, target in red")
    axes[0].axis("off")
    if rec is not None:
        ext = rec.extent
        im = axes[1].imshow(rec.height, extent=ext, cmap="viridis")
        axes[1].set_title("reconstruction: height [m]")
        fig.colorbar(im, ax=axes[1], fraction=0.046)
        axes[2].imshow(rec.grey, extent=ext, cmap="gray", vmin=0, vmax=1)
        axes[2].plot(pile.target[0], pile.target[1], "r+", ms=12)
        axes[2].set_title("reconstruction: grey (+ target)")
        for a in axes[1:]:
            a.set_xlabel("x [m]")
            a.set_ylabel("y [m]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
