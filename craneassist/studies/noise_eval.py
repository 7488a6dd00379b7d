"""Evaluate a policy with Gaussian noise on one observation at a time and rank the
observations by what their noise costs.

The paper (sec. 3, fig. "obs_noise_eval"): sigma_i of each observation from an evaluation
(1000 grasps), then noise N(0, (k sigma_i)^2) on that observation alone at 8 levels
k = 2^-4 ... 2^3, 100 evaluations per level, mean reward.

Here: phase 1 records ``--sigma-episodes`` noise-free episodes (the shared recording format,
in ``OUT/sigma/``) and takes sigma_i over all their steps (a camera channel's sigma over all
its pixels); phase 2 runs the same ``--episodes`` episode specs for every (observation,
level) pair, plus a noise-free baseline, and writes ``results.jsonl`` (resumable),
``noise_eval.json``, ``noise_eval.md`` and ``noise_eval.png``.

The noise is on what the policy perceives, not on the simulation
(:class:`craneassist.studies.observations.NoisyPolicy`, which mirrors it onto the info fields
a privileged policy reads instead).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from craneassist.argtypes import positive_int
from craneassist.errors import InvalidInput
from craneassist.studies.runner import add_common_args, add_episode_args, check_settings, run_logged

DEFAULT_LEVELS: tuple[int, ...] = tuple(range(-4, 4))  # exponents: 2^-4 ... 2^3


def measure_sigma(folder: Path) -> dict:
    """sigma_i of each scalar over all recorded steps and of each camera channel over all
    its pixels (streamed over the episodes, float64 sums)."""
    from craneassist.studies import recording

    n, s1, s2 = 0, None, None
    cn, c1, c2 = 0, None, None
    channels: list[str] = []
    for _, ep in recording.iter_episodes(folder):
        x = ep["state"].astype(np.float64)
        n += len(x)
        s1 = x.sum(0) if s1 is None else s1 + x.sum(0)
        s2 = (x**2).sum(0) if s2 is None else s2 + (x**2).sum(0)
        if "camera" in ep:
            channels = [str(c) for c in ep["channels"]]
            c = ep["camera"].astype(np.float64)
            cn += c.shape[0] * c.shape[2] * c.shape[3]
            a, b = c.sum(axis=(0, 2, 3)), (c**2).sum(axis=(0, 2, 3))
            c1 = a if c1 is None else c1 + a
            c2 = b if c2 is None else c2 + b
    if n == 0:
        raise InvalidInput(f"no recorded episodes in {folder} to measure sigma from")
    state = np.sqrt(np.maximum(s2 / n - (s1 / n) ** 2, 0.0))
    cam = np.sqrt(np.maximum(c2 / cn - (c1 / cn) ** 2, 0.0)) if cn else np.zeros(0)
    return {"state": state.tolist(), "camera": cam.tolist(), "channels": channels, "steps": n}


class _NoisyEpisode:
    """Task function: one episode of the noisy policy. task = (key, group, level, spec)."""

    def __init__(self, sigma: dict, n_state: int, channels: list[str], seed: int):
        self.sigma, self.n_state, self.channels, self.seed = sigma, n_state, channels, seed

    def __call__(self, env, policy, task) -> dict:
        from craneassist.rollout import run_episode
        from craneassist.studies.observations import NoisyPolicy, resolve_group

        key, gi, group, level, spec = task
        pol = policy
        if group is not None:
            si, ci = resolve_group(group, self.n_state, self.channels)
            k = 2.0**level
            rng = np.random.default_rng([self.seed, gi, level + 100, spec.episode])
            pol = NoisyPolicy(
                policy,
                {i: k * self.sigma["state"][i] for i in si},
                {c: k * self.sigma["camera"][c] for c in ci},
                rng,
                lambda: env.unwrapped.world.limits,  # after run_episode's reset
            )
        r = run_episode(env, pol, spec)
        return {
            "key": key,
            "group": group,
            "level": level,
            "episode": spec.episode,
            "return": r["return"],
            "success": r["success"],
            "n_grasped": r["n_grasped"],
        }


def run_study(
    policy: str,
    out: Path,
    episodes: int = 100,
    sigma_episodes: int = 100,
    levels: tuple[int, ...] = DEFAULT_LEVELS,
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
    """Run (or finish) the study; returns the summary written to ``out/noise_eval.json``."""
    from craneassist.rollout import check_policy, episode_specs
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.observation import ObservationLayout
    from craneassist.studies import recording
    from craneassist.studies.observations import default_groups, resolve_group

    if not levels:
        raise InvalidInput("--levels needs at least one exponent")
    check_policy(policy)
    out = Path(out)
    layout = ObservationLayout.from_config(EnvConfig().obs)
    n_state, channels = layout.n_state, list(layout.channels)
    groups = list(groups) if groups else default_groups(n_state, channels)
    for g in groups:
        resolve_group(g, n_state, channels)
    settings = {
        "study": "noise-eval",
        "policy": policy,
        "episodes": episodes,
        "sigma_episodes": sigma_episodes,
        "levels": list(levels),
        "groups": groups,
        "seed": seed,
        "difficulty": difficulty,
        "logs": list(logs),
        "library": library,
    }
    check_settings(out, settings, resume)
    env_kwargs = {"pile_library": library} if library else {}
    sig_specs = episode_specs(sigma_episodes, seed + 1, logs, difficulty)
    recording.record(
        policy,
        out / "sigma",
        sig_specs,
        env_kwargs,
        workers,
        ray_address,
        resume,
        progress,
        "noise-eval sigma",
    )
    sigma = measure_sigma(out / "sigma")
    (out / "sigma.json").write_text(
        json.dumps({**sigma, "names": recording.state_names(n_state)}, indent=1)
    )
    specs = episode_specs(episodes, seed, logs, difficulty)
    # episode-major order: an interrupted run has every (observation, level) cell part-filled
    # rather than some complete and others empty (each task's noise is seeded by its key, so
    # the order changes no result)
    tasks: list[tuple] = [(f"baseline/{s.episode}", -1, None, 0, s) for s in specs]
    for s in specs:
        for gi, g in enumerate(groups):
            tasks += [(f"{g}/{lv}/{s.episode}", gi, g, int(lv), s) for lv in levels]
    fn = _NoisyEpisode(sigma, n_state, channels, seed)
    done = run_logged(
        out / "results.jsonl",
        resume,
        fn,
        tasks,
        lambda t: t[0],
        policy,
        env_kwargs,
        workers,
        ray_address,
        "noise-eval",
        progress,
    )
    results = [done[t[0]] for t in tasks]
    summary = summarize(results, groups, list(levels))
    summary.update({"sigma": sigma, "settings": settings})
    (out / "noise_eval.json").write_text(json.dumps(summary, indent=1))
    (out / "noise_eval.md").write_text(markdown(summary))
    plot(summary, out / "noise_eval.png", f"{Path(policy).stem}: {episodes} episodes per level")
    return summary


def summarize(results: list[dict], groups: list[str], levels: list[int]) -> dict:
    """mean_return[g][l] and success[g][l] (lists in the order of groups and levels)."""
    base = [r for r in results if r["group"] is None]
    mr = np.full((len(groups), len(levels)), np.nan)
    se = np.full_like(mr, np.nan)
    sr = np.full_like(mr, np.nan)
    for gi, g in enumerate(groups):
        for li, lv in enumerate(levels):
            rs = [r for r in results if r["group"] == g and r["level"] == lv]
            ret = np.array([r["return"] for r in rs], float)
            mr[gi, li] = ret.mean()
            se[gi, li] = ret.std(ddof=1) / np.sqrt(len(ret)) if len(ret) > 1 else np.nan
            sr[gi, li] = np.mean([r["success"] for r in rs])
    return {
        "groups": groups,
        "levels": levels,
        "mean_return": mr.round(4).tolist(),
        "return_se": se.round(4).tolist(),  # standard error of each mean
        "success_rate": sr.round(4).tolist(),
        "baseline": {
            "mean_return": float(np.mean([r["return"] for r in base])),
            "success_rate": float(np.mean([r["success"] for r in base])),
        },
    }


def ranking(summary: dict) -> list[tuple[str, float]]:
    """Observations by importance: the drop of the mean return from the noise-free baseline,
    averaged over the levels (largest first)."""
    base = round(summary["baseline"]["mean_return"], 4)  # as the stored means are rounded
    m = np.array(summary["mean_return"], float)
    drops = np.round(base - m.mean(axis=1), 4) + 0.0  # (+ 0.0: no -0.0)
    order = np.argsort(-drops, kind="stable")
    return [(summary["groups"][i], float(drops[i])) for i in order]


def markdown(summary: dict) -> str:
    """The table observation x level (mean return, standard error), most important first."""
    levels = summary["levels"]
    se = np.array(summary.get("return_se", np.full_like(np.array(summary["mean_return"]), np.nan)))
    m = np.array(summary["mean_return"], float)
    head = "| observation | mean drop | " + " | ".join(f"2^{lv} σ" for lv in levels) + " |"
    lines = [head, "|---|---|" + "---|" * len(levels)]
    b = summary["baseline"]
    lines.append(
        f"| (no noise) | 0 | {b['mean_return']:.2f} (success {b['success_rate']:.0%}) |"
        + " |" * (len(levels) - 1)
    )
    for g, drop in ranking(summary):
        gi = summary["groups"].index(g)
        cells = [
            f"{m[gi, li]:.2f}" + (f" ± {se[gi, li]:.1f}" if np.isfinite(se[gi, li]) else "")
            for li in range(len(levels))
        ]
        lines.append(f"| {g} | {drop:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: dict, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups, levels = summary["groups"], summary["levels"]
    m = np.array(summary["mean_return"])
    fig, axes = plt.subplots(1, 2, figsize=(13, max(4.0, 0.3 * len(groups) + 1.5)))
    ax = axes[0]
    cmap = plt.get_cmap("tab20")
    for gi, g in enumerate(groups):
        ax.plot(levels, m[gi], "o-", ms=3, color=cmap(gi % 20), label=g)
    ax.axhline(summary["baseline"]["mean_return"], color="k", ls="--", lw=1, label="no noise")
    ax.set_xticks(levels)
    ax.set_xticklabels([f"$2^{{{lv}}}$" for lv in levels])
    ax.set_xlabel(r"noise level [$\times \sigma_i$]")
    ax.set_ylabel("mean return")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("mean return vs noise on one observation")
    ax = axes[1]
    im = ax.imshow(m, aspect="auto", cmap="viridis")
    ax.set_yticks(range(len(groups)))
    ax.set_yticklabels(groups, fontsize=8)
    ax.set_xticks(range(len(levels)))
    ax.set_xticklabels([f"$2^{{{lv}}}$" for lv in levels])
    fig.colorbar(im, ax=ax, label="mean return")
    ax.set_title("observation x noise level")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def parse_levels(text: str) -> tuple[int, ...]:
    """``"-4..3"`` or ``"-4,3"`` -> exponents of 2."""
    try:
        if ".." in text:
            lo, hi = (int(p) for p in text.split(".."))
            levels = tuple(range(lo, hi + 1))
        else:
            levels = tuple(int(p) for p in text.split(","))
    except ValueError as exc:
        raise InvalidInput(f"--levels must look like -4..3 or -4,3, got {text!r}") from exc
    if not levels:
        raise InvalidInput(f"--levels needs at least one exponent, got {text!r}")
    return levels


def levels_arg(text: str) -> tuple[int, ...]:
    """:func:`parse_levels` as an ``argparse`` type."""
    try:
        return parse_levels(text)
    except InvalidInput as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--levels ")) from None


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist study noise-eval``."""
    add_common_args(parser)
    parser.add_argument(
        "--episodes", type=positive_int, default=100, help="evaluations per level (paper 100)"
    )
    parser.add_argument(
        "--sigma-episodes", type=positive_int, default=100, help="episodes for sigma_i (paper 1000)"
    )
    parser.add_argument(
        "--levels",
        type=levels_arg,
        default=DEFAULT_LEVELS,
        help="exponents k of 2^k sigma_i, e.g. -4..3 or -4,3",
    )
    parser.add_argument(
        "--groups",
        default=None,
        help="comma-separated observations (default: each scalar and camera channel; "
        "aliases rel_pos, velocity)",
    )
    add_episode_args(parser)


def run(args: argparse.Namespace) -> int:
    """Run the study and print the table of mean returns."""
    out = args.out or Path("runs") / f"noise-eval-{Path(args.policy).stem}"
    groups = args.groups.split(",") if args.groups else None
    s = run_study(
        args.policy,
        out,
        args.episodes,
        args.sigma_episodes,
        tuple(args.levels),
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
    print(f"baseline mean return {s['baseline']['mean_return']:.2f}")
    print("observation | " + " | ".join(f"2^{lv}" for lv in s["levels"]))
    for g, row in zip(s["groups"], s["mean_return"]):
        print(f"{g:>13} | " + " | ".join(f"{v:.2f}" for v in row))
    print(f"wrote {out}/results.jsonl, noise_eval.json, noise_eval.md, noise_eval.png, sigma.json")
    return 0
