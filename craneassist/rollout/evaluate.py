"""Run a policy on many fresh piles (or on a pile library's piles) and write its episode
records, a summary and the paper's figures.

Writes ``DIR/episodes.jsonl`` (one line per episode, flushed as it finishes, so an
interrupted run keeps every finished episode and ``--resume`` continues it),
``DIR/summary.json``, ``DIR/success.png`` and ``DIR/targets.png``. Episode ``i`` of a run with
seed ``S`` always gets the same pile, difficulty and logs, so the records do not depend on the
number of worker processes. ``--action-noise SIGMA`` (with ``--action-noise-parts``) perturbs
every action the env steps with, to measure how the grasps survive perturbed commands.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from craneassist.argtypes import (
    HelpFormatter,
    description,
    nonnegative_float,
    nonnegative_int,
    positive_int,
    unit_interval,
)
from craneassist.errors import InvalidInput
from craneassist.rollout.episode import ACTION_PARTS, ActionNoise, logs_range, parse_action_parts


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
    library_placements: bool = False,
    action_noise: ActionNoise | None = None,
) -> dict:
    """Run (or finish) an evaluation and write episodes.jsonl, summary.json and figures.

    With ``library`` (a pile library path or name), episode ``i`` runs on the library's pile
    ``i`` (so two policies can be compared on exactly the same piles); otherwise each episode
    gets a fresh pile drawn from ``seed``. A library episode's placement (target position and
    yaw) comes from ``seed`` alone, or with ``library_placements`` from ``seed`` and the
    library's pile seeds, so that two libraries evaluated with one seed share no placements.
    ``action_noise`` perturbs every action the env steps with (:class:`ActionNoise`).
    Returns the summary.
    """
    from dataclasses import replace

    from craneassist.rollout.episode import check_policy, episode_specs, run_specs
    from craneassist.rollout.summary import plot_summary, read_records, summarize

    check_policy(policy)
    specs = episode_specs(
        episodes, seed, logs, difficulty, library, library_placements=library_placements
    )
    out = Path(out)
    path = out / "episodes.jsonl"
    meta_path = out / "run.json"
    meta = {
        "policy": policy,
        "episodes": episodes,
        "seed": seed,
        "difficulty": difficulty,
        "logs": list(logs),
        "library": library,
        "env_kwargs": {k: repr(v) for k, v in (env_kwargs or {}).items()},
    }
    if library_placements:
        meta["library_placements"] = True
    if action_noise is not None:
        meta["action_noise"] = action_noise.record()
    if library is not None:
        from craneassist.sim.config import EnvConfig

        env_kwargs = {**(env_kwargs or {})}
        cfg = env_kwargs.get("config") or EnvConfig()
        env_kwargs["config"] = replace(cfg, pile_library=str(library))
    out.mkdir(parents=True, exist_ok=True)
    if path.exists() and not resume and read_records(path):
        raise InvalidInput(
            f"{path} already has episodes; pass --resume to continue it or pick another --out"
        )
    if resume and meta_path.exists():
        old = json.loads(meta_path.read_text())
        if {k: old.get(k) for k in meta} != meta:
            raise InvalidInput(f"--resume with other settings than {meta_path} records: {old}")
    meta_path.write_text(json.dumps(meta, indent=1))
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
    try:
        with path.open("a") as f:
            for rec in run_specs(policy, todo, workers, env_kwargs, noise=action_noise):
                f.write(json.dumps(rec) + "\n")
                f.flush()
                done[rec["episode"]] = rec
                if bar is not None:
                    bar.update(1)
                    k = sum(r["success"] for r in done.values())
                    bar.set_postfix(success=f"{k / len(done):.1%}")
    finally:
        if bar is not None:
            bar.close()
    records = sorted(done.values(), key=lambda r: r["episode"])
    summary = summarize(records)
    summary["policy"] = policy
    summary["seed"] = seed
    summary["difficulty"] = difficulty
    if action_noise is not None:
        summary["action_noise"] = action_noise.record()
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_summary(records, summary, out, title=f"{policy}, d={difficulty}, seed {seed}")
    return summary


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist eval``."""
    parser.add_argument("--policy", default="scripted", help="registry name or checkpoint path")
    parser.add_argument("--episodes", type=positive_int, default=100, help="episodes to run")
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="run seed: fixes every episode's pile"
    )
    parser.add_argument(
        "--difficulty", type=unit_interval, default=1.0, help="pile difficulty d in [0, 1]"
    )
    parser.add_argument(
        "--logs", type=logs_range, default=(2, 5), help="pile sizes [logs], e.g. 2-5 or 3"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output folder (default runs/eval-POLICY-SEED)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue an interrupted run in --out"
    )
    parser.add_argument(
        "--library",
        default=None,
        help="run episode i on pile i of this library (path, or train/eval) instead of fresh piles",
    )
    parser.add_argument(
        "--library-placements",
        action="store_true",
        help="--library: draw each episode's placement from --seed and the library's pile seeds, "
        "so that no two libraries share target positions (without it: from --seed alone, as the "
        "evaluation of record in docs/results.md)",
    )
    parser.add_argument(
        "--action-noise",
        type=nonnegative_float,
        default=0.0,
        metavar="SIGMA",
        help="add Gaussian noise of this std (fraction of full scale) to every action each tick, "
        "clipped to [-1, 1], drawn from each episode's seed (default 0: none)",
    )
    parser.add_argument(
        "--action-noise-parts",
        type=parse_action_parts,
        default=ACTION_PARTS,
        metavar="PARTS",
        help="which action parts --action-noise perturbs: letters of xyzrg (tip x, y, z, "
        "rotator, grip; default all)",
    )
    parser.add_argument(
        "--workers", type=positive_int, default=os.cpu_count() or 1, help="worker processes"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--record",
        action="store_true",
        help="--policy CKPT.zip: write the finished run's success into the checkpoint "
        "(what `craneassist demo` compares against the scripted expert)",
    )


def run(args: argparse.Namespace) -> int:
    """Evaluate, print the summary; with ``--record`` store the success in the checkpoint."""
    from craneassist.rollout.summary import format_summary

    policy = args.policy
    if args.record and not (Path(policy).suffix == ".zip" and Path(policy).is_file()):
        raise InvalidInput(f"--record needs --policy to be a checkpoint file, got {policy!r}")
    logs = tuple(args.logs)
    out = args.out or Path("runs") / f"eval-{Path(policy).stem}-{args.seed}"
    summary = evaluate(
        policy,
        args.episodes,
        args.seed,
        out,
        args.difficulty,
        logs,
        args.resume,
        args.workers,
        not args.no_progress,
        library=args.library,
        library_placements=args.library_placements,
        action_noise=ActionNoise(args.action_noise, args.action_noise_parts)
        if args.action_noise > 0
        else None,
    )
    print(format_summary(summary))
    print(f"wrote {out}/episodes.jsonl, summary.json, success.png, targets.png")
    if args.record:
        from craneassist.policies.ppo import replace_layout, require_layout

        layout = require_layout(Path(policy))
        rec = {
            "success": summary["success_rate"],
            "episodes": summary["episodes"],
            "seed": args.seed,
            "difficulty": args.difficulty,
            "logs": "-".join(map(str, logs)) if logs[0] != logs[1] else str(logs[0]),
            "library": None if args.library is None else Path(args.library).name,
        }
        replace_layout(Path(policy), {**layout, "record": rec})
        print(
            f"recorded success {summary['success_rate']:.1%} over {summary['episodes']} "
            f"episodes in {policy}"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``craneassist eval ARGS`` as a function (the CLI's ``main`` wires ``configure``/``run``)."""
    parser = argparse.ArgumentParser(
        prog="craneassist eval", description=description(__doc__), formatter_class=HelpFormatter
    )
    configure(parser)
    return run(parser.parse_args(argv))
