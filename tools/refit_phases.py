"""Refit a checkpoint to its teacher on chosen phases only, to itself everywhere else.

The experiment of docs/training.md (session 7): the learned agent drives episodes on the
training piles, the servo teacher labels every state it visits (DAgger with the learner
alone driving), and the network is refitted from its own weights with the teacher's action
as the target on the states whose teacher phase is one of ``--phases`` and its own former
action on all the others (so what it does elsewhere is kept). Usage (the two variants
measured):

``python tools/refit_phases.py --policy craneassist/policies/data/ppo_grasp.zip --phases close lift --out runs/refit-close-lift.zip``
``python tools/refit_phases.py --policy craneassist/policies/data/ppo_grasp.zip --phases descend close lift --out runs/refit-descend-close-lift.zip``

then ``craneassist eval --policy runs/refit-....zip --episodes 1000 --library runs/piles_eval1000.npz --seed 1``.
Session 8's, on the same 400 episodes (session 7 kept them as ``runs/onpol400.npz``; ``--save-data`` writes such a file):

``python tools/refit_phases.py --policy craneassist/policies/data/ppo_grasp.zip --phases descend close lift --epochs 20 --lr 3e-4 --out runs/refit-dcl-strong.zip``
``python tools/refit_phases.py --policy craneassist/policies/data/ppo_grasp.zip --data runs/onpol400.npz --phases approach descend close lift --near 0.6 --epochs 10 --lr 3e-4 --out runs/refit-near06.zip``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, required=True, help="checkpoint to refit")
    ap.add_argument("--phases", nargs="+", default=["close", "lift"])
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--seed", type=int, default=20000, help="first episode seed (training piles)")
    ap.add_argument("--library", default="runs/piles_train300.npz")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--near", type=float, default=None,
                    help="teacher-label the states of --phases only where the grapple is within this "
                         "many metres of the target horizontally (session 8)")
    ap.add_argument("--save-data", type=Path, default=None, help="keep the labelled rollouts (.npz)")
    ap.add_argument("--data", type=Path, default=None,
                    help="refit on rollouts kept by --save-data instead of driving new ones")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()

    from craneassist.errors import InvalidInput
    from craneassist.policies import train as T
    from craneassist.policies.servo import LOOSE_YAW, PHASES
    from craneassist.sim.config import EnvConfig

    loose = json.dumps(LOOSE_YAW)  # the servo-loose teacher, the agent's

    bad = sorted(set(a.phases) - set(PHASES))
    if bad:
        raise InvalidInput(f"unknown phase {bad[0]!r}; the teacher's phases are {list(PHASES)}")
    if a.near is not None and not a.near > 0:
        raise InvalidInput(f"--near must be a positive distance in metres, got {a.near}")
    if a.data is not None:
        data, _ = T.load_demonstrations(a.data)
        T.relabel(data, "servo", EnvConfig().tip_speed, loose)  # the teacher's labels and phases
        print(f"{len(data['action'])} states from {a.data}")
    else:
        data = _drive(a, loose)
    _refit(a, data)


def _drive(a, loose: str) -> dict:
    from craneassist.policies import train as T
    from craneassist.sim.config import EnvConfig

    cfg = T.TrainConfig(pile_library=a.library)
    eps = T.rollouts(
        T.env_config(cfg),
        list(range(a.seed, a.seed + a.episodes)),
        cfg.difficulty,
        cfg.ppo.gamma,
        a.workers,
        model_path=str(a.policy),
        desc="learner drives",
        expert_drives=[False] * a.episodes,
        expert="servo",
        expert_config=loose,
    )
    print(
        f"learner success on its {a.episodes} episodes: {np.mean([e['success'] for e in eps]):.3f}"
    )
    data = T.stack(eps)
    T.relabel(data, "servo", EnvConfig().tip_speed, loose)
    if a.save_data is not None:
        T.save_demonstrations(a.save_data, data, sum(e["steps"] for e in eps))
    return data


def _refit(a, data: dict) -> None:
    from stable_baselines3 import PPO

    from craneassist.policies import train as T
    from craneassist.policies.servo import PHASES

    model = PPO.load(a.policy, device="cpu")
    own = T.mean_actions(model, data)
    sel = np.isin(data["phase"], [PHASES.index(p) for p in a.phases])
    if a.near is not None:
        sel &= np.hypot(data["state"][:, 0], data["state"][:, 1]) < a.near
    print(
        f"states {len(sel)}, teacher-labelled {int(sel.sum())}; mean |own - teacher| there per action "
        f"{np.abs(own[sel] - data['action'][sel]).mean(0).round(3).tolist()}"
    )
    data["action"] = np.where(sel[:, None], np.clip(data["action"], -1.0, 1.0), own).astype(
        np.float32
    )
    # the cloning stage's fit with nothing but the action loss: no value loss (the value head
    # and the action noise stay as they are), no yaw probe, no phase balancing
    T.behaviour_clone(model, data, a.epochs, 256, a.lr, value_weight=0.0, seed=0, log=print)
    T.save_checkpoint(
        model,
        a.out,
        T.TrainConfig(),
        {
            "refit": {
                "from": str(a.policy),
                "phases": a.phases,
                "near": a.near,
                # the rollouts: kept ones (--data) or the --episodes driven from --seed
                **({"data": str(a.data)} if a.data is not None else {"episodes": a.episodes, "seed": a.seed}),
            }
        },
    )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
