"""Run the best shipped policy on a few evaluation piles at full difficulty, print a table of
the grasps and write the grasp of the first pile as frames.

Each frame shows the scene from the side beside what the virtual camera shows
(``--out``/grasp.gif and four stills grasp_NNN.png). With ``--bridge`` the policy drives the
crane through the Zenoh nodes instead (``craneassist bridge all``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from craneassist.argtypes import (
    HelpFormatter,
    description,
    existing_dir,
    hydraulics_model,
    nonnegative_float,
    positive_int,
    unit_interval,
    view_target,
)
from craneassist.errors import InvalidInput

#: success of the scripted expert at d=1 on 2-5-log piles in the evaluation of record
#: (README, "Results"); the shipped agent is the demo's default only if it does better.
SCRIPTED_SUCCESS = 0.933


def best_policy_name() -> str:
    """``ppo`` when its shipped checkpoint's recorded success (its evaluation of record if it
    carries one, ``craneassist eval --record``) beats the scripted expert's, else ``scripted``."""
    from craneassist.policies.ppo import read_layout, recorded_success, shipped_checkpoint

    path = shipped_checkpoint()
    if not path.is_file():
        return "scripted"
    return "ppo" if recorded_success(read_layout(path)) > SCRIPTED_SUCCESS else "scripted"


def _side_view(env, size=(360, 270)) -> np.ndarray:
    """The scene seen from beside the line from the crane to the target (RGB, h x w x 3)."""
    tgt = np.asarray(env.target[:3])
    mid = 0.5 * (tgt + np.array([0.0, 0.0, 1.5]))
    d = tgt[:2] / (np.linalg.norm(tgt[:2]) + 1e-9)
    side = np.array([-d[1], d[0]])
    eye = (mid[0] + 9.0 * side[0] - 2.0 * d[0], mid[1] + 9.0 * side[1] - 2.0 * d[1], 4.5)
    return env.world.render_rgb(eye=eye, target=tuple(mid), size=size)


def _camera_panel(obs: dict, height: int) -> np.ndarray:
    """The observation's camera channels stacked, scaled up to ``height`` pixels (RGB)."""
    cam = obs["camera"]
    tiles = []
    for ch in cam:
        g = (np.clip(ch, 0, 1) * 255).astype(np.uint8)
        k = max(1, height // (g.shape[0] * len(cam)))
        tiles.append(np.kron(g, np.ones((k, k), np.uint8)))
    panel = np.concatenate(tiles, axis=0)
    rgb = np.repeat(panel[:, :, None], 3, axis=2)
    if rgb.shape[0] < height:
        rgb = np.pad(rgb, ((0, height - rgb.shape[0]), (0, 0), (0, 0)), constant_values=255)
    return rgb[:height]


class FrameRecorder:
    """A ``run_episode`` recorder that keeps a frame every ``every`` control ticks."""

    def __init__(self, env, every: int = 4):
        self.env = env.unwrapped
        self.every = every
        self.frames: list[np.ndarray] = []

    def frame(self, obs: dict) -> np.ndarray:
        """The side view beside the camera panel of ``obs``."""
        side = _side_view(self.env)
        return np.concatenate([side, _camera_panel(obs, side.shape[0])], axis=1)

    def __call__(self, obs: dict, action: np.ndarray, info: dict) -> None:
        if self.env.steps % self.every == 0:
            self.frames.append(self.frame(obs))


class _LastObservation:
    """An env that keeps the observation of its last step (for the final frame)."""

    def __init__(self, env):
        self.env = env
        self.obs = None

    def step(self, action):
        out = self.env.step(action)
        self.obs = out[0]
        return out

    def __getattr__(self, name: str):
        return getattr(self.env, name)


def _save_frames(frames: list[np.ndarray], out: Path) -> None:
    from PIL import Image

    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(out / "grasp.gif", save_all=True, append_images=imgs[1:], duration=200, loop=0)
    for k in (0, len(imgs) // 3, 2 * len(imgs) // 3, len(imgs) - 1):
        imgs[k].save(out / f"grasp_{k:03d}.png")


def run_demo(
    policy_name: str,
    piles: int,
    out: Path,
    difficulty: float = 1.0,
    frames_every: int = 4,
    on_pile: Callable[[dict], None] | None = None,
    recorder=None,
    hydraulics: str | None = None,
) -> list[dict]:
    """``policy_name`` on the evaluation library's piles 0 .. ``piles`` - 1; pile 0's grasp is
    written as frames to ``out``; a :class:`craneassist.view.EpisodeRecorder` as ``recorder``
    also records every pile in Rerun; ``hydraulics`` runs the crane under a hydraulic model
    (:class:`craneassist.sim.config.CraneConfig`). Returns one row per pile (``on_pile`` gets each as it ends):
    pile, logs, success, grasped, steps, return, wall_s [s]."""
    from dataclasses import replace

    from craneassist.policies import load
    from craneassist.rollout import EpisodeSpec, run_episode
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    out.mkdir(parents=True, exist_ok=True)
    policy = load(policy_name)
    cfg = EnvConfig(pile_library="eval", difficulty=difficulty)
    if hydraulics is not None:
        crane = replace(cfg.sim.crane, hydraulics=hydraulics)
        cfg = replace(cfg, sim=replace(cfg.sim, crane=crane))
    env = make_env(cfg)
    ep_env = recorder.wrap(env) if recorder is not None else env
    rows = []
    try:
        for i in range(piles):
            t0 = time.perf_counter()
            spec = EpisodeSpec(episode=i, pile_seed=i, n_logs=None, difficulty=difficulty, pile=i)
            if i == 0:
                watched = _LastObservation(ep_env)
                frames = FrameRecorder(env, frames_every)
                rec = run_episode(watched, policy, spec, recorder=frames)
                _save_frames([*frames.frames, frames.frame(watched.obs)], out)
            else:
                rec = run_episode(ep_env, policy, spec)
            row = {
                "pile": i,
                "logs": rec["n_logs"],
                "success": rec["success"],
                "grasped": rec["n_grasped"],
                "steps": rec["steps"],
                "return": rec["return"],
                "wall_s": time.perf_counter() - t0,
            }
            rows.append(row)
            if on_pile is not None:
                on_pile(row)
    finally:
        env.close()
    return rows


def _result(row: dict) -> str:
    return "success" if row["success"] else "failure"


#: the options that shape the in-process demo (``--bridge`` runs the nodes instead)
DEFAULTS = {"piles": 5, "difficulty": 1.0, "out": Path("runs/demo")}


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist demo``."""
    parser.add_argument(
        "--policy", default=None, help="policy name or checkpoint (default: the best shipped)"
    )
    parser.add_argument(
        "--piles", type=positive_int, default=DEFAULTS["piles"], help="evaluation piles to run"
    )
    parser.add_argument(
        "--difficulty",
        type=unit_interval,
        default=DEFAULTS["difficulty"],
        help="pile difficulty d in [0, 1]",
    )
    parser.add_argument("--out", type=Path, default=DEFAULTS["out"], help="frames folder")
    parser.add_argument(
        "--bridge",
        action="store_true",
        help="run sim, agent, operator and mixer as Zenoh nodes on loopback",
    )
    parser.add_argument(
        "--duration",
        type=nonnegative_float,
        default=20.0,
        help="--bridge: seconds to run once the agent drives (0: until Ctrl-C)",
    )
    parser.add_argument(
        "--hub",
        default=None,
        help="--bridge: the mixer's endpoint (default: the bridge's, tls/ with --tls)",
    )
    parser.add_argument(
        "--tls",
        type=existing_dir,
        default=None,
        metavar="DIR",
        help="--bridge: authenticate every node with the certificates in DIR "
        "(craneassist bridge keys --out DIR); the hub becomes tls/",
    )
    parser.add_argument(
        "--hydraulics",
        type=hydraulics_model,
        default=None,
        metavar="MODEL",
        help="run the crane under a hydraulic model: 'default' (the bundled crane's cylinders "
        "and pump) or a TOML file (docs/hydraulics.md)",
    )
    parser.add_argument(
        "--view",
        type=view_target,
        default=None,
        metavar="TARGET",
        help="also show the grasps in Rerun: 'web' (the viewer served on loopback, its address "
        "printed), a rerun+http:// URL of a running viewer, or a .rrd file (needs the view extra)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the demo (or the bridge) and print the table of grasps."""
    name = args.policy or best_policy_name()
    if args.bridge:
        from craneassist.cli import main as cli_main

        ignored = [f"--{k}" for k, v in DEFAULTS.items() if getattr(args, k) != v]
        if args.hydraulics is not None:
            ignored.append("--hydraulics")
        if ignored:
            raise InvalidInput(f"not used with --bridge: {', '.join(ignored)}")
        return cli_main(
            ["bridge", "all", "--policy", name, "--duration", str(args.duration)]
            + (["--hub", args.hub] if args.hub else [])
            + (["--view", args.view] if args.view else [])
            + (["--tls", str(args.tls)] if args.tls else [])
        )
    from craneassist.rollout import check_policy

    check_policy(name)
    print(
        f"craneassist demo: policy {name!r} on {args.piles} evaluation piles at d={args.difficulty}"
    )

    def show(r: dict) -> None:
        print(
            f"  pile {r['pile']}: {r['logs']} logs, {_result(r)}, {r['grasped']} grasped, "
            f"{r['steps']} steps, return {r['return']:.1f}",
            flush=True,
        )

    recorder = None
    if args.view is not None:
        from craneassist.view import EpisodeRecorder

        recorder = EpisodeRecorder(args.view, recording_name=f"craneassist demo: {name}")
        if recorder.url:
            print(f"craneassist demo: Rerun viewer at {recorder.url}", flush=True)
    try:
        rows = run_demo(
            name,
            args.piles,
            args.out,
            args.difficulty,
            on_pile=show,
            recorder=recorder,
            hydraulics=args.hydraulics,
        )
        k = sum(r["success"] for r in rows)
        print()
        print("pile | logs | result  | grasped | steps | return")
        for r in rows:
            print(
                f"{r['pile']:>4} | {r['logs']:>4} | {_result(r):<7} | "
                f"{r['grasped']:>7} | {r['steps']:>5} | {r['return']:6.1f}"
            )
        print(
            f"\n{k}/{len(rows)} successful; frames of pile 0 in {args.out}/grasp.gif "
            "and grasp_*.png" + (f"; Rerun recording in {args.view}" if args.view else "")
        )
        if recorder is not None and recorder.url:
            print("craneassist demo: the Rerun viewer stays up until Ctrl-C", flush=True)
            recorder.hold()
    finally:
        if recorder is not None:
            recorder.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``craneassist demo ARGS`` as a function."""
    parser = argparse.ArgumentParser(
        prog="craneassist demo", description=description(__doc__), formatter_class=HelpFormatter
    )
    configure(parser)
    return run(parser.parse_args(argv))
