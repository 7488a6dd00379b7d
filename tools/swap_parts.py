"""Which of a clone's outputs cost it against its teacher (docs/training.md, session 16).

Drives one policy on the piles of a library (episode i on pile i, as ``craneassist eval
--library``) and swaps in parts of the other's action, computed in the same state. ``--swap``:

- ``none``: the clone alone
- ``close_all``: the clone drives; wherever the teacher's phase is "close", all five actions are the teacher's
- ``yaw`` / ``xy``: the clone drives, with the teacher's rotator / horizontal tip velocity always
- ``t_none``, ``t_xy``, ``t_z``, ``t_yaw``, ``t_grip``: the teacher drives, with nothing / that part
  of the action (horizontal, vertical tip velocity, rotator, grip) from the clone

Writes one JSON line per episode and prints the successes. Usage (session 16's tables):
``python tools/swap_parts.py --swap t_z --clone runs/a19-g16.zip --teacher servo-press
--library runs/piles_train300.npz --episodes 300 --seed 77 --out runs/swap-t_z.jsonl``
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace

import numpy as np

#: --swap: (who drives, the part of the action (tip x, y, z, rotate, grip) taken from the other)
SWAPS = {
    "none": ("clone", slice(0, 0)), "yaw": ("clone", slice(3, 4)), "xy": ("clone", slice(0, 2)),
    "t_none": ("teacher", slice(0, 0)), "t_xy": ("teacher", slice(0, 2)), "t_z": ("teacher", slice(2, 3)),
    "t_yaw": ("teacher", slice(3, 4)), "t_grip": ("teacher", slice(4, 5)),
}
_W: dict = {}


def _init(library: str, clone: str, teacher: str, swap: str) -> None:
    import torch

    torch.set_num_threads(1)
    from craneassist.policies import load
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    _W.update(env=make_env(config=replace(EnvConfig(), pile_library=library)), clone=load(clone),
              teacher=load(teacher), swap=swap)


def mixed_action(swap: str, clone_action: np.ndarray, teacher_action: np.ndarray, teacher_phase: str) -> np.ndarray:
    """The action driven under ``swap`` (both actions in the env's [-1, 1] units)."""
    a, t = np.clip(np.asarray(clone_action, float), -1, 1), np.asarray(teacher_action, float)
    if swap == "close_all":
        return t.copy() if teacher_phase == "close" else a
    driver, part = SWAPS[swap]
    out, other = (a.copy(), t) if driver == "clone" else (t.copy(), a)
    out[part] = other[part]
    return out


def _run(spec) -> dict:
    env, clone, teacher, swap = _W["env"], _W["clone"], _W["teacher"], _W["swap"]
    obs, info = env.reset(seed=spec.pile_seed, options={"difficulty": spec.difficulty, "pile": spec.pile})
    teacher.reset()
    steps = 0
    while True:
        t = env.action_from_command(teacher.act(obs, info))
        a = mixed_action(swap, clone.mean_action(obs).astype(np.float64), t, teacher.phase)
        obs, _, term, trunc, info = env.step(np.clip(a, -1, 1))
        steps += 1
        if term or trunc:
            break
    return {"episode": spec.episode, "success": bool(info.get("is_success", False)),
            "n_logs": int(info["n_logs"]), "steps": steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swap", choices=[*SWAPS, "close_all"], required=True)
    ap.add_argument("--clone", required=True, help="a learned checkpoint (.zip) or registry name")
    ap.add_argument("--teacher", default="servo-press", help="a servo teacher's registry name")
    ap.add_argument("--library", required=True)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=77)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import multiprocessing as mp

    from craneassist.policies.evaluate import episode_specs

    specs = [replace(s, pile=s.episode) for s in episode_specs(a.episodes, a.seed, (2, 5), 1.0)]
    ctx = mp.get_context("forkserver")
    ok = 0
    with ctx.Pool(a.workers, initializer=_init, initargs=(a.library, a.clone, a.teacher, a.swap)) as pool, \
            open(a.out, "w") as f:
        for rec in pool.imap_unordered(_run, specs, chunksize=1):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            ok += rec["success"]
    print(f"{a.out}: --swap {a.swap}: {ok} of {a.episodes}")


if __name__ == "__main__":
    main()
