"""``craneassist demo``: the main job. Runs the best shipped policy on a few evaluation
piles at d=1, prints a table and writes the grasp of one pile as frames: the scene seen
from the side beside what the virtual camera shows (``--out``, default runs/demo)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

#: success of the scripted expert at d=1 on 2-5-log piles in the evaluation of record
#: (README, "Results"); the shipped agent is the demo's default only if it does better.
SCRIPTED_SUCCESS = 0.942


def best_policy_name() -> str:
    """``ppo`` when its shipped checkpoint's recorded success (its evaluation of record if it
    carries one, ``craneassist eval --record``) beats the scripted expert's, else ``scripted``."""
    from craneassist.policies.ppo import read_layout, recorded_success, shipped_checkpoint

    path = shipped_checkpoint()
    if not path.is_file():
        return "scripted"
    return "ppo" if recorded_success(read_layout(path)) > SCRIPTED_SUCCESS else "scripted"


def _side_view(env, size=(360, 270)) -> np.ndarray:
    st = env.world.state()
    tgt = np.asarray(env.target[:3])
    mid = 0.5 * (tgt + np.array([0.0, 0.0, 1.5]))
    d = tgt[:2] / (np.linalg.norm(tgt[:2]) + 1e-9)
    side = np.array([-d[1], d[0]])
    eye = (mid[0] + 9.0 * side[0] - 2.0 * d[0], mid[1] + 9.0 * side[1] - 2.0 * d[1], 4.5)
    del st
    return env.world.render_rgb(eye=eye, target=tuple(mid), size=size)


def _camera_panel(obs: dict, height: int) -> np.ndarray:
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


def run_demo(policy_name: str, piles: int, out: Path, difficulty: float = 1.0, frames_every: int = 4,
             progress: bool = True) -> list[dict]:
    from PIL import Image

    from craneassist.policies import load
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    out.mkdir(parents=True, exist_ok=True)
    policy = load(policy_name)
    env = make_env(EnvConfig(pile_library="eval", difficulty=difficulty))
    rows = []
    try:
        for i in range(piles):
            t0 = time.perf_counter()
            obs, info = env.reset(seed=i, options={"pile": i, "difficulty": difficulty})
            policy.reset()
            frames = []
            ret, done = 0.0, False
            while not done:
                if i == 0 and env.steps % frames_every == 0:
                    side = _side_view(env)
                    frames.append(np.concatenate([side, _camera_panel(obs, side.shape[0])], axis=1))
                cmd = policy.act(obs, info)
                obs, r, term, trunc, info = env.step(env.action_from_command(cmd))
                ret += r
                done = term or trunc
            if i == 0:
                side = _side_view(env)
                frames.append(np.concatenate([side, _camera_panel(obs, side.shape[0])], axis=1))
                imgs = [Image.fromarray(f) for f in frames]
                imgs[0].save(out / "grasp.gif", save_all=True, append_images=imgs[1:], duration=200, loop=0)
                for k in (0, len(imgs) // 3, 2 * len(imgs) // 3, len(imgs) - 1):
                    imgs[k].save(out / f"grasp_{k:03d}.png")
            rows.append({"pile": i, "logs": info["n_logs"], "success": bool(info.get("is_success")),
                         "grasped": info["n_grasped"], "steps": info["steps"], "return": ret,
                         "wall_s": time.perf_counter() - t0})
            if progress:
                r = rows[-1]
                print(f"  pile {i}: {r['logs']} logs, {'success' if r['success'] else 'failure'}, "
                      f"{r['grasped']} grasped, {r['steps']} steps, return {r['return']:.1f}", flush=True)
    finally:
        env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="craneassist demo", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None, help="policy name or checkpoint (default: best shipped)")
    ap.add_argument("--piles", type=int, default=5)
    ap.add_argument("--difficulty", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=Path("runs/demo"))
    ap.add_argument("--bridge", action="store_true",
                    help="run sim, agent, operator and mixer as Zenoh nodes on loopback")
    ap.add_argument("--duration", type=float, default=20.0,
                    help="--bridge: seconds to run once the agent drives (0: until Ctrl-C)")
    ap.add_argument("--hub", default="tcp/127.0.0.1:7447", help="--bridge: the mixer's endpoint")
    a = ap.parse_args(argv)
    if a.bridge:
        from craneassist.bridge.nodes import main as bridge_main

        return bridge_main(["all", "--policy", a.policy or best_policy_name(),
                            "--duration", str(a.duration), "--hub", a.hub])
    name = a.policy or best_policy_name()
    print(f"craneassist demo: policy {name!r} on {a.piles} evaluation piles at d={a.difficulty}")
    rows = run_demo(name, a.piles, a.out, a.difficulty)
    k = sum(r["success"] for r in rows)
    print()
    print("pile | logs | result  | grasped | steps | return")
    for r in rows:
        print(f"{r['pile']:>4} | {r['logs']:>4} | {'success' if r['success'] else 'failure':<7} | "
              f"{r['grasped']:>7} | {r['steps']:>5} | {r['return']:6.1f}")
    print(f"\n{k}/{len(rows)} successful; frames of pile 0 in {a.out}/grasp.gif and grasp_*.png")
    return 0
