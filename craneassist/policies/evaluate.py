"""``craneassist eval``: run a policy on many fresh piles and write what a user reads.

Writes ``DIR/episodes.jsonl`` (one line per episode, flushed as it finishes, so an
interrupted run keeps every finished episode and ``--resume`` continues it),
``DIR/summary.json`` and the paper's figures as PNG. Episode ``i`` of a run with seed ``S``
always gets the same pile, difficulty and logs, so results do not depend on the number of
worker processes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput

EPISODE_KEYS = (
    "episode",
    "pile_seed",
    "n_logs",
    "success",
    "n_grasped",
    "return",
    "r_target",
    "r_guide",
    "r_energy",
    "target_xy",
    "grasp_xy",
    "steps",
)


@dataclass(frozen=True)
class EpisodeSpec:
    """What defines one evaluation episode (derived from the run seed and its index)."""

    episode: int
    pile_seed: int
    n_logs: int
    difficulty: float
    pile: int | None = None  # library pile index (then pile_seed/n_logs are the library's)


def parse_logs(text: str) -> tuple[int, int]:
    """``"2-5"`` -> (2, 5); ``"3"`` -> (3, 3)."""
    try:
        parts = [int(p) for p in str(text).split("-")]
    except ValueError as exc:
        raise InvalidInput(f"--logs must look like 3 or 2-5, got {text!r}") from exc
    lo, hi = (parts[0], parts[0]) if len(parts) == 1 else (parts[0], parts[-1])
    if len(parts) > 2 or not (2 <= lo <= hi <= 5):
        raise InvalidInput(f"--logs must be within 2-5 with low <= high, got {text!r}")
    return lo, hi


def episode_specs(n: int, seed: int, logs: tuple[int, int], difficulty: float) -> list[EpisodeSpec]:
    """Episode ``i``'s pile seed and size, from ``seed`` alone (independent of workers)."""
    if n < 1:
        raise InvalidInput(f"--episodes must be >= 1, got {n}")
    if not (0.0 <= difficulty <= 1.0):
        raise InvalidInput(f"--difficulty must lie in [0, 1], got {difficulty}")
    ss = np.random.SeedSequence(seed)
    out = []
    for i, child in enumerate(ss.spawn(n)):
        rng = np.random.default_rng(child)
        pile_seed = int(rng.integers(0, 2**31 - 1))
        n_logs = int(rng.integers(logs[0], logs[1] + 1))
        out.append(EpisodeSpec(i, pile_seed, n_logs, float(difficulty)))
    return out


def run_episode(env, policy, spec: EpisodeSpec, recorder: Callable | None = None) -> dict:
    """One episode of ``policy`` in ``env``; returns its record (the keys of EPISODE_KEYS)."""
    options = {"difficulty": spec.difficulty}
    options.update({"n_logs": spec.n_logs} if spec.pile is None else {"pile": spec.pile})
    obs, info = env.reset(seed=spec.pile_seed, options=options)
    policy.reset()
    total = {"return": 0.0, "r_target": 0.0, "r_guide": 0.0, "r_energy": 0.0}
    steps = 0
    while True:
        cmd = policy.act(obs, info)
        action = env.unwrapped.action_from_command(cmd)
        if recorder is not None:
            recorder(obs, action, info)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total["return"] += float(reward)
        for k in ("r_target", "r_guide", "r_energy"):
            total[k] += float(info[k])
        if terminated or truncated:
            break
    grasp = info.get("grasp_pose")
    target = info["target"]
    return {
        "episode": spec.episode,
        "pile_seed": int(info["pile_seed"]),
        "n_logs": int(info["n_logs"]),
        "success": bool(info.get("is_success", False)),
        "n_grasped": int(info.get("n_grasped", 0)),
        **{k: round(v, 6) for k, v in total.items()},
        "target_xy": [round(float(target[0]), 4), round(float(target[1]), 4)],
        "grasp_xy": None if grasp is None else [round(float(grasp[0]), 4), round(float(grasp[1]), 4)],
        "steps": steps,
    }


# -- worker processes -------------------------------------------------------------------
_W: dict = {}


def _worker_init(policy_name: str, env_kwargs: dict) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from craneassist.sim.env import make_env

    _W["env"] = make_env(**env_kwargs)
    _W["policy"] = load_for_env(policy_name, _W["env"])


def load_for_env(policy_name: str, env):
    """``load(policy_name)``; a checkpoint is checked against ``env``'s observation layout
    (so an ablation variant's checkpoint loads into that variant's env)."""
    from craneassist.policies import load
    from craneassist.policies.registry import CHECKPOINT_SUFFIXES

    if Path(str(policy_name)).suffix in CHECKPOINT_SUFFIXES:
        return load(policy_name, expect_layout=env.unwrapped.layout)
    return load(policy_name)


def _worker_run(spec: EpisodeSpec) -> dict:
    return run_episode(_W["env"], _W["policy"], spec)


def run_specs(
    policy_name: str,
    specs: list[EpisodeSpec],
    workers: int = 1,
    env_kwargs: dict | None = None,
) -> Iterable[dict]:
    """Yield episode records as they finish (any order with several workers)."""
    env_kwargs = env_kwargs or {}
    if not specs:
        return
    if workers <= 1:
        _worker_init(policy_name, env_kwargs)
        try:
            for s in specs:
                yield _worker_run(s)
        finally:
            _W.pop("env").close()
        return
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    with ctx.Pool(workers, initializer=_worker_init, initargs=(policy_name, env_kwargs)) as pool:
        yield from pool.imap_unordered(_worker_run, specs, chunksize=1)


# -- summary and figures ----------------------------------------------------------------
def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # the interval holds the rate itself: at k = n (or 0) rounding left c + h at 0.9999999999999999,
    # and the figure's error bar below 100 % came out negative (matplotlib refuses it)
    return (min(p, max(0.0, c - h)), max(p, min(1.0, c + h)))


def summarize(records: list[dict]) -> dict:
    """Success overall and by pile size (with 95 % intervals), logs-grasped histogram, returns."""
    n = len(records)
    if n == 0:
        raise InvalidInput("no episodes to summarise")
    k = sum(r["success"] for r in records)
    by_size = {}
    for size in sorted({r["n_logs"] for r in records}):
        rs = [r for r in records if r["n_logs"] == size]
        ks = sum(r["success"] for r in rs)
        by_size[str(size)] = {
            "episodes": len(rs),
            "success_rate": ks / len(rs),
            "ci95": wilson_interval(ks, len(rs)),
            "mean_grasped": float(np.mean([r["n_grasped"] for r in rs if r["success"]] or [0])),
        }
    hist = Counter(r["n_grasped"] for r in records if r["success"])
    return {
        "episodes": n,
        "success_rate": k / n,
        "ci95": wilson_interval(k, n),
        "by_pile_size": by_size,
        "logs_grasped_histogram": {str(i): hist.get(i, 0) for i in range(0, 6)},
        "mean_logs_grasped": float(np.mean([r["n_grasped"] for r in records if r["success"]] or [0])),
        "mean_return": float(np.mean([r["return"] for r in records])),
        "mean_steps": float(np.mean([r["steps"] for r in records])),
    }


def plot_summary(records: list[dict], summary: dict, out: Path, title: str = "") -> list[Path]:
    """The paper's figures: success overall / by pile size / logs grasped; target map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    sizes = list(summary["by_pile_size"])
    rates = [summary["by_pile_size"][s]["success_rate"] * 100 for s in sizes]
    lo = [r - summary["by_pile_size"][s]["ci95"][0] * 100 for r, s in zip(rates, sizes)]
    hi = [summary["by_pile_size"][s]["ci95"][1] * 100 - r for r, s in zip(rates, sizes)]
    ov = summary["success_rate"] * 100
    axes[0].bar(["all"], [ov], yerr=[[ov - summary["ci95"][0] * 100], [summary["ci95"][1] * 100 - ov]],
                color="tab:green", capsize=4)
    axes[0].set_ylim(0, 100)
    axes[0].set_ylabel("success [%]")
    axes[0].set_title(f"overall ({summary['episodes']} grasps)")
    axes[1].bar(sizes, rates, yerr=[lo, hi], color="tab:blue", capsize=4)
    axes[1].set_ylim(0, 100)
    axes[1].set_xlabel("logs in pile")
    axes[1].set_title("success by pile size")
    h = summary["logs_grasped_histogram"]
    axes[2].bar(list(h), list(h.values()), color="tab:orange")
    axes[2].set_xlabel("logs grasped (successful grasps)")
    axes[2].set_ylabel("grasps")
    axes[2].set_title("logs grasped")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    p = out / "success.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(6, 6))
    ok = [r for r in records if r["success"]]
    bad = [r for r in records if not r["success"]]
    if ok:
        xy = np.array([r["target_xy"] for r in ok])
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=[r["return"] for r in ok], cmap="viridis", s=14)
        fig.colorbar(sc, ax=ax, label="episode return")
    if bad:
        xy = np.array([r["target_xy"] for r in bad])
        ax.scatter(xy[:, 0], xy[:, 1], marker="x", c="red", s=28, label="failure")
        ax.legend(loc="upper right")
    ax.plot([0], [0], "k+", ms=12)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (forwarder forward)")
    ax.set_ylabel("y [m]")
    ax.set_title("target locations, coloured by return")
    fig.tight_layout()
    p = out / "targets.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def read_records(path: Path) -> list[dict]:
    """Episode records of a (possibly interrupted) ``episodes.jsonl``; a torn last line is skipped."""
    records = []
    if not path.exists():
        return records
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by an interruption; the episode is run again
        if not isinstance(rec, dict) or not set(EPISODE_KEYS) <= set(rec):
            raise InvalidInput(f"{path}:{n} is not a craneassist episode record")
        records.append(rec)
    return records


def evaluate(
    policy: str,
    episodes: int,
    seed: int,
    out: Path,
    difficulty: float = 1.0,
    logs: tuple[int, int] = (2, 5),
    resume: bool = False,
    workers: int = 1,
    progress: bool = True,
    env_kwargs: dict | None = None,
    library: str | None = None,
) -> dict:
    """Run (or finish) an evaluation and write episodes.jsonl, summary.json and figures.

    With ``library`` (a pile library path or name), episode ``i`` runs on the library's pile
    ``i`` (so two policies can be compared on exactly the same piles); otherwise each episode
    gets a fresh pile drawn from ``seed``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "episodes.jsonl"
    meta_path = out / "run.json"
    meta = {"policy": policy, "episodes": episodes, "seed": seed, "difficulty": difficulty,
            "logs": list(logs), "library": library,
            "env_kwargs": {k: repr(v) for k, v in (env_kwargs or {}).items()}}
    if path.exists() and not resume:
        if read_records(path):
            raise InvalidInput(f"{path} already has episodes; pass --resume to continue it or pick another --out")
    if resume and meta_path.exists():
        old = json.loads(meta_path.read_text())
        if {k: old.get(k) for k in meta} != meta:
            raise InvalidInput(f"--resume with other settings than {meta_path} records: {old}")
    meta_path.write_text(json.dumps(meta, indent=1))
    specs = episode_specs(episodes, seed, logs, difficulty)
    if library is not None:
        from dataclasses import replace

        from craneassist.sim.config import EnvConfig
        from craneassist.sim.library import load_library

        size = len(load_library(library))
        if episodes > size:
            raise InvalidInput(f"--episodes {episodes} exceeds the {size} piles of library {library}")
        specs = [replace(s, pile=s.episode) for s in specs]
        env_kwargs = {**(env_kwargs or {})}
        cfg = env_kwargs.get("config") or EnvConfig()
        env_kwargs["config"] = replace(cfg, pile_library=str(library))
    done = {r["episode"]: r for r in read_records(path)} if resume else {}
    # rewrite without a torn last line, so appends start on a fresh line
    with path.open("w") as f:
        for r in sorted(done.values(), key=lambda r: r["episode"]):
            f.write(json.dumps(r) + "\n")
    todo = [s for s in specs if s.episode not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(done), desc=f"eval {policy}", unit="ep")
    with path.open("a") as f:
        for rec in run_specs(policy, todo, workers, env_kwargs):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            done[rec["episode"]] = rec
            if bar is not None:
                bar.update(1)
                k = sum(r["success"] for r in done.values())
                bar.set_postfix(success=f"{k / len(done):.1%}")
    if bar is not None:
        bar.close()
    records = sorted(done.values(), key=lambda r: r["episode"])
    summary = summarize(records)
    summary["policy"] = policy
    summary["seed"] = seed
    summary["difficulty"] = difficulty
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_summary(records, summary, out, title=f"{policy}, d={difficulty}, seed {seed}")
    return summary


def format_summary(summary: dict) -> str:
    lines = [
        f"success {summary['success_rate']:.1%} of {summary['episodes']} "
        f"(95 % CI {summary['ci95'][0]:.1%}-{summary['ci95'][1]:.1%}), "
        f"mean logs grasped {summary['mean_logs_grasped']:.2f}, mean return {summary['mean_return']:.2f}",
        "logs in pile | episodes | success | mean grasped",
    ]
    for s, v in summary["by_pile_size"].items():
        lines.append(f"{s:>12} | {v['episodes']:>8} | {v['success_rate']:>7.1%} | {v['mean_grasped']:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="craneassist eval", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="scripted", help="registry name or checkpoint path")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--difficulty", type=float, default=1.0)
    ap.add_argument("--logs", default="2-5", help="pile sizes, e.g. 2-5 or 3")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default runs/eval-POLICY-SEED)")
    ap.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    ap.add_argument("--library", default=None,
                    help="run episode i on pile i of this library (path, or train/eval) instead of fresh piles")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--record", action="store_true",
                    help="--policy CKPT.zip: write the finished run's success into the checkpoint "
                         "(what `craneassist demo` compares against the scripted expert)")
    a = ap.parse_args(argv)
    if a.record and not (Path(a.policy).suffix == ".zip" and Path(a.policy).is_file()):
        raise InvalidInput(f"--record needs --policy to be a checkpoint file, got {a.policy!r}")
    out = a.out or Path("runs") / f"eval-{Path(a.policy).stem}-{a.seed}"
    summary = evaluate(a.policy, a.episodes, a.seed, out, a.difficulty, parse_logs(a.logs),
                       a.resume, max(1, a.workers), not a.no_progress, library=a.library)
    print(format_summary(summary))
    print(f"wrote {out}/episodes.jsonl, summary.json, success.png, targets.png")
    if a.record:
        from craneassist.policies.ppo import replace_layout, require_layout

        layout = require_layout(Path(a.policy))
        rec = {"success": summary["success_rate"], "episodes": summary["episodes"], "seed": a.seed,
               "difficulty": a.difficulty, "logs": a.logs,
               "library": None if a.library is None else Path(a.library).name}  # no machine's paths
        replace_layout(Path(a.policy), {**layout, "record": rec})
        print(f"recorded success {summary['success_rate']:.1%} over {summary['episodes']} episodes in {a.policy}")
    return 0
