"""Critic-free policy improvement for success: grouped rollouts per pile (session 9).

PPO at the paper's gamma 0.99 trades reliability for speed, and at gamma 0.999 its critic
explains nothing (docs/training.md, session 8). This replaces the critic by the pile: each
iteration the policy drives every one of ``--piles`` training placements ``--group`` times with
independent Gaussian action noise (std ``--noise``); an episode's advantage is its success
(0/1) minus the mean success of its group, so the difficulty of the pile cancels out and only
what the noise changed is credited (GRPO-style; the groups that all succeed or all fail give
no signal and are used only to anchor the policy where it already works). The actor (camera
encoder, policy head) is then updated by PPO's clipped surrogate on the mixed groups' states,
plus ``--anchor`` x the KL to the pre-update policy on a sample of the other groups' states;
the action noise and the value head are left as they are. A checkpoint is written after every
iteration (``OUT/iter_K.zip``) and a line of figures to ``OUT/log.jsonl``, so an interrupted run
keeps what it did.

The two runs of session 9 (docs/training.md): whole episodes at std 0.05 (iterations 1-4 at
the defaults, then ``--lr 1e-4 --epochs 6 --target-kl 0.03``)

``python tools/group_refit.py --policy craneassist/policies/data/ppo_grasp.zip --out runs/grpo1``

and branches around the first close, noise only in that window:

``python tools/group_refit.py --policy craneassist/policies/data/ppo_grasp.zip --out runs/grpo2-window --window 15 10 --noise 0.1 --lr 1e-4 --epochs 6 --target-kl 0.03 --batch 512 --warmup 10 --iters 8``

then ``craneassist eval --policy runs/grpo1/iter_K.zip --episodes 1000 --library runs/piles_eval1000.npz --seed 1``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

_W: dict = {}


def group_advantages(success: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Each episode's success minus its group's mean success (0 for a uniform group)."""
    success = np.asarray(success, float)
    group = np.asarray(group)
    if success.shape != group.shape:
        raise ValueError(f"success {success.shape} and group {group.shape} differ in shape")
    adv = np.zeros_like(success)
    for g in np.unique(group):
        m = group == g
        adv[m] = success[m] - success[m].mean()
    return adv


def _init(env_cfg, model_path: str, noise: float) -> None:
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import PPO

    from craneassist.sim.env import make_env

    _W["env"] = make_env(env_cfg)
    _W["model"] = PPO.load(model_path, device="cpu")
    _W["noise"] = noise


def _episode(job: tuple) -> dict:
    """One episode on placement ``seed`` with the noise drawn from ``noise_seed``, added only at
    the steps in [lo, hi) when a window is given (and only those steps are returned); the step
    of the first close (grip output above 0.5) is returned as ``t_close`` (-1: none)."""
    seed, noise_seed, lo, hi = (*job, None, None)[:4]
    env, model, std = _W["env"], _W["model"], _W["noise"]
    rng = np.random.default_rng(noise_seed)
    obs, info = env.reset(seed=seed, options={"difficulty": 1.0})
    cams, states, acts = [], [], []
    done = False
    t, t_close = 0, -1
    while not done:
        mean, _ = model.predict(obs, deterministic=True)
        noisy = noise_seed is not None and (lo is None or lo <= t < hi)
        a = (mean + std * rng.standard_normal(mean.shape)).astype(np.float32) if noisy else mean
        if t_close < 0 and a[4] > 0.5:
            t_close = t
        if noisy:
            cams.append(np.round(obs["camera"] * 255).astype(np.uint8))
            states.append(obs["state"].astype(np.float32))
            acts.append(a)
        obs, _, term, trunc, info = env.step(np.clip(a, -1.0, 1.0))
        done = term or trunc
        t += 1
    empty = (np.zeros((0, *obs["camera"].shape), np.uint8), np.zeros((0, len(obs["state"])), np.float32),
             np.zeros((0, 5), np.float32))
    return {"camera": np.stack(cams) if cams else empty[0], "state": np.stack(states) if states else empty[1],
            "action": np.stack(acts) if acts else empty[2],
            "success": bool(info.get("is_success", False)), "seed": seed, "t_close": t_close}


def drive(env_cfg, model_path: Path, jobs: list[tuple], noise: float, workers: int, desc: str):
    from tqdm import tqdm

    if workers <= 1:
        _init(env_cfg, str(model_path), noise)
        return [_episode(j) for j in tqdm(jobs, desc=desc, unit="ep")]
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    with ctx.Pool(workers, initializer=_init, initargs=(env_cfg, str(model_path), noise)) as pool:
        return list(tqdm(pool.imap(_episode, jobs, chunksize=2), total=len(jobs), desc=desc, unit="ep"))


def _actor_mean(policy, obs):
    return policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(obs)))


def _means(model, data: dict):
    import torch

    from craneassist.policies.train import mean_actions

    return torch.as_tensor(mean_actions(model, data))


def update(model, mixed: dict, anchor: dict | None, a: argparse.Namespace, log) -> dict:
    """PPO's clipped surrogate on ``mixed`` (states with their episode's advantage) plus
    ``a.anchor`` x KL(old || new) on ``anchor``'s states; the actor only, the noise fixed."""
    import torch

    from craneassist.policies.train import _batch_obs as _obs

    policy = model.policy
    std = float(a.noise)
    old_mu = _means(model, mixed)
    act = torch.as_tensor(mixed["action"])
    # every episode weighs the same, whatever its length (a failure runs all 200 steps)
    adv = torch.as_tensor(mixed["adv"] * mixed["weight"], dtype=torch.float32)
    adv = adv / (adv.abs().mean() + 1e-8)
    old_logp = torch.distributions.Normal(old_mu, std).log_prob(act).sum(-1)
    anc_mu = _means(model, anchor) if anchor is not None else None
    params = [p for n, p in policy.named_parameters()
              if not n.startswith(("value_net", "mlp_extractor.value_net", "log_std"))]
    opt = torch.optim.Adam(params, lr=a.lr)
    rng = np.random.default_rng(a.seed)
    n = len(adv)
    stats = {"epochs": 0}
    stop = False
    kl = 0.0
    step = 0
    for epoch in range(a.epochs):
        perm = rng.permutation(n)
        kls, clips, losses = [], [], []
        for i in range(0, n, a.batch):
            idx = perm[i:i + a.batch]
            mu = _actor_mean(policy, _obs(mixed, idx))
            logp = torch.distributions.Normal(mu, std).log_prob(act[idx]).sum(-1)
            ratio = torch.exp(logp - old_logp[idx])
            surr = torch.min(ratio * adv[idx], torch.clamp(ratio, 1 - a.clip, 1 + a.clip) * adv[idx])
            loss = -surr.mean()
            if anc_mu is not None and a.anchor > 0:
                j = rng.integers(0, len(anc_mu), size=len(idx))
                d = _actor_mean(policy, _obs(anchor, j)) - anc_mu[j]
                loss = loss + a.anchor * (d.pow(2).sum(-1) / (2 * std * std)).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5)
            with torch.no_grad():
                lr_ = logp - old_logp[idx]
                kl = float(((torch.exp(lr_) - 1) - lr_).mean())
            if kl > 1.5 * a.target_kl:  # SB3's early stop: this minibatch is already too far
                stop = True
                break
            for g in opt.param_groups:  # warm-up: Adam's first steps move every weight by lr
                g["lr"] = a.lr * min(1.0, (step + 1) / a.warmup)
            opt.step()
            step += 1
            kls.append(kl)
            clips.append(float(((ratio - 1).abs() > a.clip).float().mean()))
            losses.append(loss.item())
        stats = {"epochs": epoch + 1, "steps": step,
                 "kl": float(np.mean(kls)) if kls else kl,
                 "clip_frac": float(np.mean(clips)) if clips else 0.0,
                 "loss": float(np.mean(losses)) if losses else float("nan")}
        log(f"  epoch {epoch + 1}: loss {stats['loss']:.4f} approx KL {stats['kl']:.4f} "
            f"clip fraction {stats['clip_frac']:.3f}")
        if stop:
            log(f"  stop after {len(losses)} minibatches of epoch {epoch + 1}: approx KL {kl:.4f} "
                f"> 1.5 x {a.target_kl}")
            break
    with torch.no_grad():
        shift = (_means(model, mixed) - old_mu).abs().mean(0).numpy()
    stats["mean_abs_shift"] = shift.round(4).tolist()
    return stats


def _stack(eps: list[dict], adv: np.ndarray | None = None) -> dict:
    out = {k: np.concatenate([e[k] for e in eps]) for k in ("camera", "state", "action")}
    if adv is not None:
        out["adv"] = np.concatenate([np.full(len(e["state"]), v, np.float32) for e, v in zip(eps, adv)])
        mean_len = np.mean([len(e["state"]) for e in eps])
        out["weight"] = np.concatenate([np.full(len(e["state"]), mean_len / max(len(e["state"]), 1), np.float32)
                                        for e in eps])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, required=True, help="checkpoint to start from")
    ap.add_argument("--out", type=Path, required=True, help="run folder (iter_K.zip, log.jsonl)")
    ap.add_argument("--iters", type=int, default=12)
    ap.add_argument("--piles", type=int, default=300, help="placements per iteration")
    ap.add_argument("--group", type=int, default=4, help="noisy episodes per placement")
    ap.add_argument("--noise", type=float, default=0.05, help="action noise std (the PPO runs': 0.05)")
    ap.add_argument("--library", default="runs/piles_train300.npz")
    ap.add_argument("--first-seed", type=int, default=100000, help="placement seeds (training piles)")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--lr", type=float, default=3e-5)
    ap.add_argument("--clip", type=float, default=0.2)
    ap.add_argument("--warmup", type=int, default=20, help="minibatches of linear learning-rate warm-up")
    ap.add_argument("--target-kl", type=float, default=0.02)
    ap.add_argument("--anchor", type=float, default=1.0, help="weight of the KL anchor on uniform groups")
    ap.add_argument("--anchor-states", type=int, default=30000)
    ap.add_argument("--window", type=int, nargs=2, default=None, metavar=("BEFORE", "AFTER"),
                    help="noise only from BEFORE steps before to AFTER steps after the deterministic "
                         "policy's first close on each placement; the rest of each branch is "
                         "deterministic and only the window's steps are credited")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    for name in ("iters", "piles", "group", "epochs", "batch", "workers"):
        if getattr(a, name) < 1:
            raise SystemExit(f"--{name} must be at least 1, got {getattr(a, name)}")
    if a.group < 2:
        raise SystemExit("--group must be at least 2: the advantage is relative to the group")
    if not (a.noise > 0 and a.lr > 0 and a.clip > 0):
        raise SystemExit("--noise, --lr and --clip must be positive")

    import torch
    from stable_baselines3 import PPO

    from craneassist.policies import train as T

    torch.manual_seed(a.seed)
    a.out.mkdir(parents=True, exist_ok=True)
    logf = open(a.out / "train.log", "a")

    def log(msg: str) -> None:
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    env_cfg = T.env_config(T.TrainConfig(pile_library=a.library))
    current = a.policy
    done = sorted(a.out.glob("iter_*.zip"), key=lambda p: int(p.stem.split("_")[1]))
    start = 0
    if done:  # resume where an interrupted run stopped
        current, start = done[-1], int(done[-1].stem.split("_")[1])
        log(f"resuming after iteration {start} from {current}")
    for it in range(start, a.iters):
        t0 = time.time()
        base = a.first_seed + it * a.piles
        if a.window is None:
            jobs = [(base + p, 10_000_000 * (it + 1) + p * a.group + g)
                    for p in range(a.piles) for g in range(a.group)]
        else:  # branch around the deterministic policy's first close on each placement
            probes = drive(env_cfg, current, [(base + p, None) for p in range(a.piles)], a.noise,
                           a.workers, f"iteration {it + 1} first closes")
            jobs = [(e["seed"], 10_000_000 * (it + 1) + p * a.group + g,
                     max(0, e["t_close"] - a.window[0]), e["t_close"] + a.window[1])
                    for p, e in enumerate(probes) if e["t_close"] >= 0 for g in range(a.group)]
            log(f"iteration {it + 1}: deterministic success {np.mean([e['success'] for e in probes]):.4f}, "
                f"first close at step {np.median([e['t_close'] for e in probes]):.0f} (median)")
        eps = drive(env_cfg, current, jobs, a.noise, a.workers, f"iteration {it + 1} rollouts")
        succ = np.array([e["success"] for e in eps], float)
        grp = np.array([e["seed"] for e in eps])
        adv = group_advantages(succ, grp)
        gm = np.array([succ[grp == s].mean() for s in np.unique(grp)])
        mixed_idx = [i for i in range(len(eps)) if adv[i] != 0.0]
        uniform_idx = [i for i in range(len(eps)) if adv[i] == 0.0 and succ[i] == 1.0]
        t_roll = time.time() - t0
        log(f"iteration {it + 1}: {len(eps)} episodes, success {succ.mean():.4f}; groups all "
            f"success {np.mean(gm == 1):.3f}, mixed {np.mean((gm > 0) & (gm < 1)):.3f}, all fail "
            f"{np.mean(gm == 0):.3f}; {t_roll:.0f} s")
        model = PPO.load(current, device="cpu")
        model.policy.log_std.data[:] = math.log(a.noise)
        stats = {"epochs": 0}
        if mixed_idx:
            mixed = _stack([eps[i] for i in mixed_idx], adv[mixed_idx])
            rng = np.random.default_rng(a.seed + it)
            anchor = None
            if uniform_idx:
                anchor = _stack([eps[i] for i in uniform_idx])
                keep = rng.choice(len(anchor["state"]), min(a.anchor_states, len(anchor["state"])),
                                  replace=False)
                anchor = {k: v[keep] for k, v in anchor.items()}
            del eps
            log(f"  {len(mixed['state'])} states of {len(mixed_idx)} episodes in mixed groups")
            stats = update(model, mixed, anchor, a, log)
        out = a.out / f"iter_{it + 1}.zip"
        T.save_checkpoint(model, out, T.TrainConfig(), {"group_refit": {
            "from": str(a.policy), "iteration": it + 1, "piles": a.piles, "group": a.group,
            "noise": a.noise, "first_seed": a.first_seed, "window": a.window}})
        rec = {"iteration": it + 1, "episodes": len(succ), "success": float(succ.mean()),
               "mixed_groups": float(np.mean((gm > 0) & (gm < 1))), "seconds": time.time() - t0,
               "lr": a.lr, "max_epochs": a.epochs, "target_kl": a.target_kl, "window": a.window,
               **stats}
        with open(a.out / "log.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        log(f"  wrote {out} ({time.time() - t0:.0f} s)")
        current = out


if __name__ == "__main__":
    main()
