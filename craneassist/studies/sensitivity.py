"""Measure how much each action of a policy changes under noise on one observation at a
time, on recorded episodes.

The paper (sec. 3, fig. "model_dependency"): record 1000 evaluations, add noise
N(0, sigma_i^2) with sigma_i = 0.2 (max(o_i) - min(o_i)) to one observation at a time over
the recorded observations, and measure the mean absolute change of each of the 5 actions;
by stage of the grasp cycle too.

Phase 1 records ``--episodes`` episodes into ``OUT/recording/`` (the shared format,
resumable); phase 2 re-runs the policy on the recorded observations, clean and with noise on
each observation group in turn, one task per episode (``changes.jsonl``, resumable), and
writes ``sensitivity.json``, ``sensitivity.md`` and ``sensitivity.png``. Actions are the
normalised ones, in [-1, 1]; stages are the env's ``info["stage"]`` (1 approach, 2 close,
3 lift).

The policy must act from the observation alone (a checkpoint); the scripted expert reads
the env's info and is refused.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from craneassist.argtypes import nonnegative_float, positive_int
from craneassist.errors import InvalidInput
from craneassist.studies.runner import add_common_args, add_episode_args, check_settings, run_logged

ACTIONS: tuple[str, ...] = ("tip_x", "tip_y", "tip_z", "rotate", "grip")
STAGES: tuple[int, ...] = (1, 2, 3)


def batch_actions(policy, state: np.ndarray, camera: np.ndarray | None) -> np.ndarray:
    """(T, 5) deterministic normalised actions of ``policy`` on T observations."""
    obs = {"state": np.asarray(state, dtype=np.float32)}
    if camera is not None:
        obs["camera"] = np.asarray(camera, dtype=np.float32)
    model = getattr(policy, "model", None)
    if model is not None and hasattr(model, "predict"):
        a, _ = model.predict(obs, deterministic=True)
        return np.clip(np.asarray(a, dtype=np.float64).reshape(len(state), 5), -1.0, 1.0)
    rows = []
    for t in range(len(state)):
        o = {k: v[t] for k, v in obs.items()}
        rows.append(policy.predict(o, info=None)[0])
    return np.asarray(rows, dtype=np.float64)


def check_observation_policy(policy, n_state: int, channels: list[str]) -> None:
    """Refuse a policy that needs the env's info (it would ignore the noise)."""
    state = np.zeros((1, n_state), np.float32)
    cam = np.zeros((1, len(channels), 64, 64), np.float32) if channels else None
    try:
        batch_actions(policy, state, cam)
    except InvalidInput as exc:
        raise InvalidInput(
            f"the sensitivity study needs a policy that acts from the observation alone (a "
            f"checkpoint path or 'ppo'); {policy.name or type(policy).__name__!r} cannot: {exc}"
        ) from exc


def noise_scales(index: list[dict]) -> dict:
    """sigma_i = 0.2 (max - min) of each scalar and camera channel over the recording
    (the 0.2 is applied by the caller's ``noise`` factor; this returns max - min)."""
    smin = np.min([r["state_min"] for r in index], axis=0)
    smax = np.max([r["state_max"] for r in index], axis=0)
    out = {"state": (smax - smin).tolist(), "camera": []}
    if "camera_min" in index[0]:
        cmin = np.min([r["camera_min"] for r in index], axis=0)
        cmax = np.max([r["camera_max"] for r in index], axis=0)
        out["camera"] = (cmax - cmin).tolist()
    return out


class _Changes:
    """Task function: the summed |action change| of one recorded episode per group and stage."""

    def __init__(self, folder: str, groups: list[str], ranges: dict, noise: float, seed: int):
        self.folder, self.groups, self.ranges, self.noise, self.seed = (
            folder,
            groups,
            ranges,
            noise,
            seed,
        )

    def __call__(self, env, policy, task) -> dict:
        from craneassist.studies import recording
        from craneassist.studies.observations import resolve_group

        key, episode = task
        ep = recording.load_episode(Path(self.folder), key)
        state = ep["state"].astype(np.float32)
        cam = ep["camera"].astype(np.float32) if "camera" in ep else None
        channels = [str(c) for c in ep["channels"]]
        stage = ep["info_stage"].astype(int)
        base = batch_actions(policy, state, cam)
        counts = {str(s): int(np.sum(stage == s)) for s in STAGES}
        sums = {}
        for gi, g in enumerate(self.groups):
            si, ci = resolve_group(g, state.shape[1], channels)
            rng = np.random.default_rng([self.seed, int(episode), gi])
            s2 = state.copy()
            for i in si:
                s2[:, i] += rng.normal(0.0, self.noise * self.ranges["state"][i], len(s2)).astype(
                    np.float32
                )
            c2 = cam
            if ci:
                c2 = cam.copy()
                for c in ci:
                    c2[:, c] += rng.normal(
                        0.0, self.noise * self.ranges["camera"][c], c2[:, c].shape
                    ).astype(np.float32)
            d = np.abs(batch_actions(policy, s2, c2) - base)
            sums[g] = {
                "all": d.sum(0).tolist(),
                **{str(s): d[stage == s].sum(0).tolist() for s in STAGES},
            }
        return {"key": key, "T": len(state), "counts": counts, "sums": sums}


def summarize(changes: list[dict], groups: list[str]) -> dict:
    """Mean |change| of each action per group: overall and per stage."""
    n_all = sum(c["T"] for c in changes)
    n_st = {str(s): sum(c["counts"][str(s)] for c in changes) for s in STAGES}
    overall = np.zeros((len(groups), 5))
    by_stage = {str(s): np.full((len(groups), 5), np.nan) for s in STAGES}
    for gi, g in enumerate(groups):
        overall[gi] = np.sum([c["sums"][g]["all"] for c in changes], axis=0) / n_all
        for s in map(str, STAGES):
            if n_st[s]:
                by_stage[s][gi] = np.sum([c["sums"][g][s] for c in changes], axis=0) / n_st[s]
    return {
        "groups": groups,
        "actions": list(ACTIONS),
        "steps": n_all,
        "steps_by_stage": n_st,
        "mean_abs_change": overall.round(6).tolist(),
        "by_stage": {
            s: np.where(np.isnan(m), None, m.round(6)).tolist() for s, m in by_stage.items()
        },
    }


def markdown(summary: dict) -> str:
    """Observation x action mean |change| over all stages, observations by their total
    (largest first), with the stage where each one matters most."""
    m = np.array(summary["mean_abs_change"], float)
    names = {"1": "approach", "2": "close", "3": "lift"}
    lines = [
        "| observation | " + " | ".join(summary["actions"]) + " | sum | strongest in stage |",
        "|---|" + "---|" * (len(summary["actions"]) + 2),
    ]
    for gi in np.argsort(-m.sum(axis=1), kind="stable"):
        per_stage = {
            s: sum(v for v in rows[gi] if v is not None) for s, rows in summary["by_stage"].items()
        }
        top = max(per_stage, key=per_stage.get) if per_stage else None
        cells = " | ".join(f"{v:.3f}" for v in m[gi])
        lines.append(
            f"| {summary['groups'][gi]} | {cells} | {m[gi].sum():.3f} | {names.get(top, top)} |"
        )
    return "\n".join(lines) + "\n"


def plot(summary: dict, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups, acts = summary["groups"], summary["actions"]
    panels = [("all stages", np.array(summary["mean_abs_change"], float))]
    names = {"1": "stage 1 (approach)", "2": "stage 2 (close)", "3": "stage 3 (lift)"}
    for s, m in summary["by_stage"].items():
        panels.append(
            (
                f"{names[s]}, {summary['steps_by_stage'][s]} steps",
                np.array([[np.nan if v is None else v for v in row] for row in m], float),
            )
        )
    vmax = max(float(np.nanmax(m)) if np.isfinite(m).any() else 0.0 for _, m in panels) or 1.0
    fig, axes = plt.subplots(
        1, len(panels), figsize=(3.2 * len(panels) + 1.5, 0.32 * len(groups) + 2), sharey=True
    )
    for ax, (name, m) in zip(axes, panels):
        im = ax.imshow(m, aspect="auto", cmap="magma_r", vmin=0, vmax=vmax)
        ax.set_xticks(range(len(acts)))
        ax.set_xticklabels(acts, rotation=45, fontsize=8)
        ax.set_title(name, fontsize=9)
    axes[0].set_yticks(range(len(groups)))
    axes[0].set_yticklabels(groups, fontsize=8)
    fig.colorbar(im, ax=list(axes), label="mean |action change|")
    fig.suptitle(title)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def run_study(
    policy: str,
    out: Path,
    episodes: int = 1000,
    noise: float = 0.2,
    groups: list[str] | None = None,
    seed: int = 0,
    difficulty: float = 1.0,
    logs: tuple[int, int] = (2, 5),
    library: str | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run (or finish) the study; returns the summary written to ``out/sensitivity.json``."""
    from craneassist.policies import load
    from craneassist.rollout import check_policy, episode_specs
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.observation import ObservationLayout
    from craneassist.studies import recording
    from craneassist.studies.observations import default_groups, resolve_group

    if not (noise >= 0 and np.isfinite(noise)):
        raise InvalidInput(f"--noise must be a non-negative fraction of the range, got {noise}")
    check_policy(policy)
    out = Path(out)
    layout = ObservationLayout.from_config(EnvConfig().obs)
    n_state, channels = layout.n_state, list(layout.channels)
    groups = list(groups) if groups else default_groups(n_state, channels)
    for g in groups:
        resolve_group(g, n_state, channels)
    check_observation_policy(load(policy), n_state, channels)
    settings = {
        "study": "sensitivity",
        "policy": policy,
        "episodes": episodes,
        "noise": noise,
        "groups": groups,
        "seed": seed,
        "difficulty": difficulty,
        "logs": list(logs),
        "library": library,
    }
    check_settings(out, settings, resume)
    env_kwargs = {"pile_library": library} if library else {}
    folder = out / "recording"
    index = recording.record(
        policy,
        folder,
        episode_specs(episodes, seed, logs, difficulty),
        env_kwargs,
        workers,
        ray_address,
        resume,
        progress,
        "sensitivity record",
    )
    ranges = noise_scales(index)
    fn = _Changes(str(folder), groups, ranges, noise, seed)
    tasks = [(r["key"], r["episode"]) for r in index]
    done = run_logged(
        out / "changes.jsonl",
        resume,
        fn,
        tasks,
        lambda t: t[0],
        policy,
        None,
        workers,
        ray_address,
        "sensitivity",
        progress,
    )
    summary = summarize([done[t[0]] for t in tasks], groups)
    summary.update(
        {
            "range": ranges,
            "sigma_factor": noise,
            "settings": settings,
            "success_rate": float(np.mean([r["success"] for r in index])),
            "mean_return": float(np.mean([r["return"] for r in index])),
        }
    )
    (out / "sensitivity.json").write_text(json.dumps(summary, indent=1))
    (out / "sensitivity.md").write_text(markdown(summary))
    plot(
        summary,
        out / "sensitivity.png",
        f"{Path(policy).stem}: noise {noise} (max - min) on one observation, {episodes} episodes",
    )
    return summary


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist study sensitivity``."""
    add_common_args(parser)
    parser.add_argument(
        "--episodes", type=positive_int, default=1000, help="episodes to record (paper 1000)"
    )
    parser.add_argument(
        "--noise",
        type=nonnegative_float,
        default=0.2,
        help="sigma_i as a fraction of the observation's max - min",
    )
    parser.add_argument(
        "--groups", default=None, help="comma-separated observations (default: all)"
    )
    add_episode_args(parser)


def run(args: argparse.Namespace) -> int:
    """Run the study and print the table of mean action changes."""
    out = args.out or Path("runs") / f"sensitivity-{Path(args.policy).stem}"
    groups = args.groups.split(",") if args.groups else None
    s = run_study(
        args.policy,
        out,
        args.episodes,
        args.noise,
        groups,
        args.seed,
        args.difficulty,
        tuple(args.logs),
        args.library,
        args.workers,
        args.ray,
        args.resume,
        not args.no_progress,
    )
    print(f"{s['steps']} recorded steps; mean |action change| (normalised actions):")
    print(f"{'observation':>13} | " + " | ".join(f"{a:>6}" for a in s["actions"]))
    for g, row in zip(s["groups"], s["mean_abs_change"]):
        print(f"{g:>13} | " + " | ".join(f"{v:6.4f}" for v in row))
    print(
        f"wrote {out}/recording/, changes.jsonl, sensitivity.json, sensitivity.md, sensitivity.png"
    )
    return 0
