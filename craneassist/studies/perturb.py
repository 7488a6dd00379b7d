"""Offset the target grasp position over a grid on one pile and record where the grasps
land.

The paper (sec. 3, fig. "attempt_perturbations"): 625 attempts on one pile, the target
position offset evenly within a 1 x 1 m square (25 x 25), heatmap of the actual grasp
positions over the pile; grasp-minus-target typically within +-0.5 m.

Every attempt resets the same pile with the same seed (so the same placement) and the env's
``target_offset`` reset option; the actual grasp position is the grapple's position when the
grasp cycle reaches stage 3 (closed on a log, ``info["grasp_pose"]``). Writes
``attempts.jsonl`` (resumable), ``perturb.json`` and ``perturb.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from craneassist.argtypes import (
    nonnegative_int,
    positive_float,
    positive_int,
    unit_interval,
)
from craneassist.errors import InvalidInput
from craneassist.studies.runner import add_common_args, check_settings, run_logged


class ResetOptions:
    """An env whose every ``reset`` gets fixed extra options (a study's pile index, target
    offset, ...); everything else is the wrapped env's."""

    def __init__(self, env, **extra):
        self.env = env
        self.extra = extra

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=seed, options={**(options or {}), **self.extra})

    def __getattr__(self, name: str):
        return getattr(self.env, name)


def grid_offsets(n: int, size: float) -> np.ndarray:
    """(n*n, 2) offsets [m] evenly within a ``size`` x ``size`` square centred on 0 (cell
    centres, row-major: y outer, x inner)."""
    if n < 1:
        raise InvalidInput(f"--grid must be >= 1, got {n}")
    if not (size > 0 and math.isfinite(size)):
        raise InvalidInput(f"--size must be a positive length [m], got {size}")
    c = (np.arange(n) + 0.5) / n * size - size / 2
    xx, yy = np.meshgrid(c, c)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def _attempt(env, policy, task: tuple) -> dict:
    """One attempt: task = (index, dx, dy, pile_index or None, seed, n_logs, difficulty)."""
    from craneassist.rollout import EpisodeSpec, run_episode

    i, dx, dy, pile, seed, n_logs, d = task
    extra = {"target_offset": (dx, dy)}
    if pile is not None:
        extra["pile"] = pile
    first: dict[str, np.ndarray] = {}

    def rec(obs, action, info):
        if not first:
            first["target"] = np.asarray(info["target"], float)
            first["logs"] = np.asarray(info["log_poses"], float)

    r = run_episode(
        ResetOptions(env, **extra), policy, EpisodeSpec(i, seed, n_logs, d), recorder=rec
    )
    t = first["target"]
    q = first["logs"][:, 3:]
    yaw = np.arctan2(
        2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    )
    return {
        "key": i,
        "offset": [dx, dy],
        "success": r["success"],
        "return": r["return"],
        "n_grasped": r["n_grasped"],
        "target_xy": r["target_xy"],
        "grasp_xy": r["grasp_xy"],
        "base_target_xy": [round(float(t[0] - dx), 4), round(float(t[1] - dy), 4)],
        "logs_xy_yaw": np.round(np.c_[first["logs"][:, :2], yaw], 4).tolist(),
    }


def _spread(d: np.ndarray) -> dict:
    if len(d) == 0:
        return {"n": 0}
    dist = np.linalg.norm(d, axis=1)
    return {
        "n": int(len(d)),
        "mean": d.mean(0).round(4).tolist(),
        "std": d.std(0).round(4).tolist(),
        "p5": np.percentile(d, 5, axis=0).round(4).tolist(),
        "p95": np.percentile(d, 95, axis=0).round(4).tolist(),
        "within_0.5m_each_axis": float(np.mean(np.all(np.abs(d) <= 0.5, axis=1))),
        "median_distance": float(np.median(dist)),
    }


def summarize(attempts: list[dict]) -> dict:
    """Success, grasp-minus-target spread (against the offset target and the pile's own)."""
    ok = [a for a in attempts if a["grasp_xy"] is not None]
    g = np.array([a["grasp_xy"] for a in ok]).reshape(-1, 2)
    t = np.array([a["target_xy"] for a in ok]).reshape(-1, 2)
    b = np.array([a["base_target_xy"] for a in ok]).reshape(-1, 2)
    return {
        "attempts": len(attempts),
        "success_rate": float(np.mean([a["success"] for a in attempts])),
        "grasped_rate": len(ok) / len(attempts),
        "mean_return": float(np.mean([a["return"] for a in attempts])),
        "grasp_minus_target": _spread(g - t),
        "grasp_minus_pile_target": _spread(g - b),
        "base_target_xy": attempts[0]["base_target_xy"],
    }


def plot(attempts: list[dict], summary: dict, path: Path, size: float, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from craneassist.sim.config import SimConfig

    log_len = SimConfig().log.length
    bx, by = summary["base_target_xy"]
    half = max(2.2, size)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    ax = axes[0]
    for x, y, yaw in attempts[0]["logs_xy_yaw"]:
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = np.array([c, s]) * log_len / 2, np.array([-s, c]) * 0.1
        p = np.array([x, y])
        ax.add_patch(
            Polygon(
                [p - u - v, p + u - v, p + u + v, p - u + v],
                closed=True,
                fc="0.75",
                ec="0.3",
                zorder=1,
            )
        )
    ok = [a for a in attempts if a["grasp_xy"] is not None]
    if ok:
        g = np.array([a["grasp_xy"] for a in ok])
        bins = np.linspace(-half, half, 45)
        h, xe, ye = np.histogram2d(g[:, 0] - bx, g[:, 1] - by, bins=[bins, bins])
        hm = np.ma.masked_equal(h.T, 0)
        im = ax.pcolormesh(xe + bx, ye + by, hm, cmap="inferno_r", alpha=0.85, zorder=2)
        fig.colorbar(im, ax=ax, label="grasps per cell")
    ax.add_patch(
        plt.Rectangle(
            (bx - size / 2, by - size / 2),
            size,
            size,
            fill=False,
            ec="tab:blue",
            ls="--",
            zorder=3,
            label="target offsets",
        )
    )
    ax.plot([bx], [by], "b+", ms=12, zorder=4, label="pile's target")
    ax.set_xlim(bx - half, bx + half)
    ax.set_ylim(by - half, by + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"grasp positions, {len(ok)} of {len(attempts)} attempts")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    if ok:
        d = np.array([a["grasp_xy"] for a in ok]) - np.array([a["target_xy"] for a in ok])
        ax.scatter(d[:, 0], d[:, 1], s=10, alpha=0.6)
    ax.add_patch(plt.Rectangle((-0.5, -0.5), 1, 1, fill=False, ec="k", ls=":", label="+-0.5 m"))
    ax.set_aspect("equal")
    lim = max(1.0, float(np.abs(d).max()) * 1.1) if ok else 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("grasp - target x [m]")
    ax.set_ylabel("grasp - target y [m]")
    ax.set_title("spread of grasp minus (offset) target")
    ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_study(
    policy: str,
    out: Path,
    pile: int | None = 0,
    pile_seed: int | None = None,
    n_logs: int = 3,
    grid: int = 25,
    size: float = 1.0,
    difficulty: float = 1.0,
    seed: int = 0,
    library: str = "eval",
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run (or finish) the study; returns the summary written to ``out/perturb.json``.

    ``pile``: library index (in ``library``), or ``pile_seed``: a fresh pile of ``n_logs``;
    ``seed``: the placement seed shared by all attempts; ``grid`` x ``grid`` offsets within
    ``size`` x ``size`` m; ``difficulty`` in [0, 1].
    """
    from craneassist.rollout import check_policy

    if (pile is None) == (pile_seed is None):
        raise InvalidInput("give exactly one of --pile (library index) and --pile-seed")
    check_policy(policy)
    if not (0.0 <= difficulty <= 1.0):
        raise InvalidInput(f"--difficulty must lie in [0, 1], got {difficulty}")
    offsets = grid_offsets(grid, size)
    out = Path(out)
    settings = {
        "study": "perturb",
        "policy": policy,
        "pile": pile,
        "pile_seed": pile_seed,
        "n_logs": n_logs,
        "grid": grid,
        "size": size,
        "difficulty": difficulty,
        "seed": seed,
        "library": library if pile is not None else None,
    }
    check_settings(out, settings, resume)
    env_kwargs = {"pile_library": library} if pile is not None else {}
    env_seed = seed if pile is not None else pile_seed
    tasks = [
        (i, round(float(dx), 6), round(float(dy), 6), pile, env_seed, n_logs, difficulty)
        for i, (dx, dy) in enumerate(offsets)
    ]
    done = run_logged(
        out / "attempts.jsonl",
        resume,
        _attempt,
        tasks,
        lambda t: t[0],
        policy,
        env_kwargs,
        workers,
        ray_address,
        "perturb",
        progress,
    )
    attempts = [done[i] for i in range(len(tasks))]
    summary = {**summarize(attempts), "settings": settings}
    (out / "perturb.json").write_text(json.dumps(summary, indent=1))
    where = f"pile {pile} of '{library}'" if pile is not None else f"pile seed {pile_seed}"
    plot(
        attempts,
        summary,
        out / "perturb.png",
        size,
        f"{Path(policy).stem}: {grid}x{grid} target offsets within {size} m, {where}, d={difficulty}",
    )
    return summary


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist study perturb``."""
    add_common_args(parser)
    parser.add_argument(
        "--pile", type=nonnegative_int, default=None, help="library pile index (default 0)"
    )
    parser.add_argument(
        "--pile-seed",
        type=nonnegative_int,
        default=None,
        help="a fresh pile from this seed instead of --pile",
    )
    parser.add_argument(
        "--n-logs", type=positive_int, default=3, help="logs of the --pile-seed pile"
    )
    parser.add_argument("--library", default="eval", help="pile library of --pile")
    parser.add_argument("--grid", type=positive_int, default=25, help="n: n x n offsets (paper 25)")
    parser.add_argument(
        "--size", type=positive_float, default=1.0, help="side of the offset square [m]"
    )
    parser.add_argument(
        "--difficulty", type=unit_interval, default=1.0, help="pile difficulty d in [0, 1]"
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="placement seed of every attempt"
    )


def run(args: argparse.Namespace) -> int:
    """Run the study and print the spread of the grasps."""
    pile = args.pile if args.pile is not None or args.pile_seed is not None else 0
    out = args.out or Path("runs") / f"perturb-{Path(args.policy).stem}"
    s = run_study(
        args.policy,
        out,
        pile,
        args.pile_seed,
        args.n_logs,
        args.grid,
        args.size,
        args.difficulty,
        args.seed,
        args.library,
        args.workers,
        args.ray,
        args.resume,
        not args.no_progress,
    )
    g = s["grasp_minus_target"]
    print(
        f"{s['attempts']} attempts: success {s['success_rate']:.1%}, grasped {s['grasped_rate']:.1%}"
    )
    if g["n"]:
        print(
            f"grasp - target: mean {g['mean']} m, std {g['std']} m, "
            f"within +-0.5 m on both axes {g['within_0.5m_each_axis']:.1%}"
        )
    print(f"wrote {out}/attempts.jsonl, perturb.json, perturb.png")
    return 0
