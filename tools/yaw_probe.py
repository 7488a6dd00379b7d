"""How well can a camera encoder read the yaw error near the pile? (docs/training.md, session 8)

On the states of a run's ``demonstrations.npz`` (camera and yaw error of every state) where the
grapple is within 0.5 m of the target horizontally and below 2.2 m above it, split by blocks of
200 states (whole episodes, mostly) into 5/6 for fitting and 1/6 held out, it compares:

- a linear least-squares probe on the 64 frozen camera features of a shipped checkpoint;
- the paper's CNN (3 conv layers of 8 filters) trained from scratch on the yaw alone;
- the same CNN with 32 filters per layer.

Each regresses (sin 2e, cos 2e) of the yaw error e (the grapple looks the same turned by pi)
and is scored on the held-out states by the angle error of 0.5 atan2(sin, cos): its median,
the share within 0.1 rad, and on the states whose true error lies in 0.2..0.5 rad (where the
agent closes misaligned) the median error and how often the sign of the turn is right.

Usage (the figures of docs/training.md):
``python tools/yaw_probe.py --data runs/agent8/demonstrations.npz --policy ppo --epochs 6``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def report(name: str, pred: np.ndarray, e: np.ndarray) -> dict:
    eh = 0.5 * np.arctan2(pred[:, 0], pred[:, 1])
    err = np.abs((eh - e + np.pi / 2) % np.pi - np.pi / 2)
    mid = (np.abs(e) > 0.2) & (np.abs(e) < 0.5)
    r = {
        "name": name,
        "median_error": round(float(np.median(err)), 4),
        "within_0.1": round(float(np.mean(err < 0.1)), 4),
        "median_error_0.2_0.5": round(float(np.median(err[mid])), 4),
        "sign_right_0.2_0.5": round(float(np.mean(np.sign(eh[mid]) == np.sign(e[mid]))), 4),
    }
    print(json.dumps(r), flush=True)
    return r


def encoder(filters: int):
    """The paper's camera feature extractor (:class:`CraneCNN`, ``filters`` per conv layer) and a
    linear (sin 2e, cos 2e) head on its 64 camera features."""
    import torch
    from gymnasium import spaces

    from craneassist.policies.network import CraneCNN, NetworkConfig

    space = spaces.Dict({"camera": spaces.Box(0.0, 1.0, (2, 64, 64), np.float32),
                         "state": spaces.Box(-np.inf, np.inf, (16,), np.float32)})
    cnn = CraneCNN(space, NetworkConfig(conv_filters=(filters,) * 3))
    return torch.nn.Sequential(cnn.cnn, cnn.linear, torch.nn.Linear(cnn.linear[0].out_features, 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="runs/agent8/demonstrations.npz")
    ap.add_argument("--policy", default="ppo", help="checkpoint whose frozen camera features are probed")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    import torch

    from craneassist.policies import load

    torch.set_num_threads(2)
    d = np.load(a.data)
    s, y = d["state"], d["yaw_err"].astype(np.float64)
    e = (y + np.pi / 2) % np.pi - np.pi / 2
    near = np.flatnonzero((np.hypot(s[:, 0], s[:, 1]) < 0.5) & (s[:, 2] < 2.2))
    rng = np.random.default_rng(a.seed)
    blocks = near // 200
    held = rng.choice(np.unique(blocks), size=len(np.unique(blocks)) // 6, replace=False)
    is_test = np.isin(blocks, held)
    tr, te = near[~is_test], near[is_test]
    print(f"{len(tr)} near-pile states to fit, {len(te)} held out", flush=True)
    cam = d["camera"]

    def camf(idx):
        return torch.as_tensor(cam[idx].astype(np.float32) / 255.0)

    tgt = np.stack([np.sin(2 * e), np.cos(2 * e)], 1).astype(np.float32)
    report("no turn (predict 0)", np.tile([0.0, 1.0], (len(te), 1)), e[te])
    ext = load(a.policy).model.policy.features_extractor

    def feats(idx):
        with torch.no_grad():
            return np.concatenate([ext.linear(ext.cnn(camf(idx[i : i + 2048]))).numpy() for i in range(0, len(idx), 2048)])

    ftr, fte = feats(tr), feats(te)
    w = np.linalg.lstsq(np.c_[ftr, np.ones(len(tr))], tgt[tr], rcond=None)[0]
    report(f"{a.policy}: linear probe on its frozen features", np.c_[fte, np.ones(len(te))] @ w, e[te])
    target = torch.as_tensor(tgt)
    for filters in (8, 32):
        torch.manual_seed(a.seed)
        net = encoder(filters)
        n_par = sum(p.numel() for p in net.parameters())
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, a.epochs * (len(tr) // 256 + 1))
        t0 = time.time()
        for _ in range(a.epochs):
            order = rng.permutation(tr)
            for i in range(0, len(order), 256):
                j = np.sort(order[i : i + 256])
                loss = torch.mean((net(camf(j)) - target[j]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
        with torch.no_grad():
            pred = np.concatenate([net(camf(te[i : i + 2048])).numpy() for i in range(0, len(te), 2048)])
        report(f"CNN {filters} filters ({n_par} parameters), yaw only, {a.epochs} epochs, {time.time() - t0:.0f} s",
               pred, e[te])


if __name__ == "__main__":
    main()
