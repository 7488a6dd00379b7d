"""Compare evaluation runs made on the same episodes: each run's success with its 95 %
interval, overall and by pile size, and each run paired episode by episode against the first
(won, lost, exact McNemar p).

Each RUN is a folder that ``craneassist eval`` wrote (or its ``episodes.jsonl``). The runs
must hold the same episodes: the same indices, and for each index the same pile seed, pile
size and target position (within 1 mm). Prints markdown tables; ``--out`` also writes them
to a file, ``--plot`` draws success by pile size for every run.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from craneassist.errors import InvalidInput

#: how far apart [m] two runs' target positions of one episode may lie and still be the same
TARGET_TOLERANCE = 1e-3


def _episodes_file(path: Path) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / "episodes.jsonl"
    if not path.is_file():
        raise InvalidInput(f"{path}: no such file (a RUN is a folder with episodes.jsonl)")
    return path


def _check_record(path: Path, line: int, rec: dict) -> None:
    """The fields the comparison reads have the types an episode record gives them."""

    def whole(v: object) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    xy = rec["target_xy"]
    ok = (
        whole(rec["episode"])
        and whole(rec["pile_seed"])
        and whole(rec["n_logs"])
        and whole(rec["n_grasped"])
        and isinstance(rec["success"], bool)
        and isinstance(xy, list)
        and len(xy) == 2
        and all(isinstance(c, (int, float)) and math.isfinite(c) for c in xy)
    )
    if not ok:
        raise InvalidInput(f"{path}:{line} is not a craneassist episode record")


def read_run(path: Path) -> list[dict]:
    """The episode records of one finished run, sorted by episode index; refuses a missing
    or empty file, a line that is not an episode record (a torn one included) and an episode
    index that appears twice, naming the file and line."""
    from craneassist.rollout.summary import read_records

    path = _episodes_file(path)
    records = read_records(path)
    texts = [(n, t) for n, t in enumerate(path.read_text().splitlines(), 1) if t.strip()]
    if not texts:
        raise InvalidInput(f"{path} has no episodes")
    if len(records) != len(texts):  # read_records skips a line that is not JSON
        for n, text in texts:
            try:
                json.loads(text)
            except json.JSONDecodeError:
                raise InvalidInput(f"{path}:{n} is not a JSON line") from None
    seen: dict[int, int] = {}
    for rec, (n, _) in zip(records, texts):
        _check_record(path, n, rec)
        if rec["episode"] in seen:
            raise InvalidInput(
                f"{path}:{n} repeats episode {rec['episode']} (line {seen[rec['episode']]})"
            )
        seen[rec["episode"]] = n
    return sorted(records, key=lambda r: r["episode"])


def _name(path: Path) -> str:
    path = Path(path)
    return path.parent.name if path.name == "episodes.jsonl" else path.name


def _mismatch(a: dict, b: dict) -> str | None:
    """What differs between two records of one episode index, or None."""
    for key in ("pile_seed", "n_logs"):
        if a[key] != b[key]:
            return f"{key} {a[key]} vs {b[key]}"
    if math.dist(a["target_xy"], b["target_xy"]) > TARGET_TOLERANCE:
        return f"target_xy {a['target_xy']} vs {b['target_xy']}"
    return None


def check_paired(runs: list[tuple[str, list[dict]]]) -> None:
    """Refuse runs that are not on the same episodes as the first; the message names both
    runs and the first episode where they differ."""
    first, base = runs[0]
    by_index = {r["episode"]: r for r in base}
    for name, records in runs[1:]:
        other = {r["episode"]: r for r in records}
        missing = sorted(by_index.keys() ^ other.keys())
        if missing:
            i = missing[0]
            has, lacks = (first, name) if i in by_index else (name, first)
            raise InvalidInput(
                f"runs {first} and {name} are not on the same episodes: "
                f"episode {i} is in {has} but not in {lacks}"
            )
        for i in sorted(by_index):
            why = _mismatch(by_index[i], other[i])
            if why:
                raise InvalidInput(
                    f"runs {first} and {name} are not on the same episodes: episode {i} has {why}"
                )


def load_runs(paths: list[Path]) -> list[tuple[str, list[dict]]]:
    """``(name, records)`` of each run (the name is its folder's; the path as given where two
    folders share a name), after checking that every run is on the first run's episodes."""
    names = [_name(p) for p in paths]
    names = [n if names.count(n) == 1 else str(p) for n, p in zip(names, paths)]
    runs = [(n, read_run(p)) for n, p in zip(names, paths)]
    if runs:
        check_paired(runs)
    return runs


def mcnemar_p(won: int, lost: int) -> float:
    """Exact McNemar p-value: the two-sided binomial test of ``won`` of ``won + lost``
    discordant pairs at one half (1 when there are none)."""
    from craneassist.errors import require

    binomtest = require("scipy.stats", "sim").binomtest
    if won + lost == 0:
        return 1.0
    return float(binomtest(won, won + lost, 0.5).pvalue)


def compare(runs: list[tuple[str, list[dict]]]) -> dict:
    """Each run's success (95 % Wilson interval) overall and by pile size and its multi-log
    share (successful episodes with two or more logs grasped), and each run after the first
    paired against the first: both succeeded, neither, won, lost, McNemar p."""
    from craneassist.errors import require
    from craneassist.rollout.summary import summarize

    require("scipy.stats", "sim")  # the pairing needs it: refuse before any work

    if len(runs) < 2:
        raise InvalidInput(f"compare needs two runs or more, got {len(runs)}")
    check_paired(runs)
    sizes = sorted({r["n_logs"] for r in runs[0][1]})
    out_runs = []
    for name, records in runs:
        summary = summarize(records)
        ok = [r for r in records if r["success"]]
        by_size = {}
        for s in sizes:
            v = summary["by_pile_size"][str(s)]
            by_size[str(s)] = {
                "episodes": v["episodes"],
                "successes": sum(r["success"] for r in records if r["n_logs"] == s),
                "success_rate": v["success_rate"],
                "ci95": list(v["ci95"]),
            }
        multi = sum(r["n_grasped"] >= 2 for r in ok)
        out_runs.append(
            {
                "name": name,
                "episodes": summary["episodes"],
                "successes": len(ok),
                "success_rate": summary["success_rate"],
                "ci95": list(summary["ci95"]),
                "by_pile_size": by_size,
                "multi_log": multi,
                "multi_log_share": multi / len(ok) if ok else 0.0,
                "mean_return": summary["mean_return"],
            }
        )
    first, base = runs[0]
    base_ok = {r["episode"]: r["success"] for r in base}
    pairs = []
    for name, records in runs[1:]:
        counts = {"both": 0, "neither": 0, "won": 0, "lost": 0}
        for r in records:
            a, b = base_ok[r["episode"]], r["success"]
            key = "both" if a and b else "neither" if not (a or b) else "won" if b else "lost"
            counts[key] += 1
        pairs.append(
            {
                "run": name,
                "against": first,
                "episodes": len(records),
                **counts,
                "mcnemar_p": mcnemar_p(counts["won"], counts["lost"]),
            }
        )
    return {"pile_sizes": sizes, "runs": out_runs, "pairs": pairs}


def _pct(x: float) -> str:
    return f"{100 * x:.1f}"


def _with_ci(entry: dict) -> str:
    lo, hi = entry["ci95"]
    return f"{_pct(entry['success_rate'])} % ({_pct(lo)}–{_pct(hi)})"


def _p(p: float) -> str:
    return f"{p:.3f}" if p >= 1e-3 else f"{p:.1e}"


def format_markdown(result: dict) -> str:
    """Two markdown tables: each run's success (95 % Wilson interval) overall and by pile
    size with its multi-log share; each run paired against the first."""
    sizes = [str(s) for s in result["pile_sizes"]]
    first = result["runs"][0]
    head = ["run", "episodes", "success (95 % CI)"]
    head += [f"{s} logs (n={first['by_pile_size'][s]['episodes']})" for s in sizes]
    head += ["multi-log share"]
    rows = [head, ["---"] + ["---:"] * (len(head) - 1)]
    for run in result["runs"]:
        rows.append(
            [run["name"], str(run["episodes"]), _with_ci(run)]
            + [_with_ci(run["by_pile_size"][s]) for s in sizes]
            + [f"{_pct(run['multi_log_share'])} % ({run['multi_log']}/{run['successes']})"]
        )
    lines = ["| " + " | ".join(r) + " |" for r in rows]
    lines += ["", f"Paired against {first['name']} (same episodes):", ""]
    head = ["run", "change", "both", "neither", "won", "lost", "McNemar p"]
    rows = [head, ["---"] + ["---:"] * (len(head) - 1)]
    rates = {r["name"]: r["success_rate"] for r in result["runs"]}
    for pair in result["pairs"]:
        change = 100 * (rates[pair["run"]] - rates[pair["against"]])
        rows.append(
            [
                pair["run"],
                f"{change:+.1f} pp",
                str(pair["both"]),
                str(pair["neither"]),
                str(pair["won"]),
                str(pair["lost"]),
                _p(pair["mcnemar_p"]),
            ]
        )
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += [
        "",
        "won: the run succeeded where the first failed; lost: the reverse. McNemar p: exact "
        "two-sided binomial test of won against lost at one half.",
    ]
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> Path:
    """A PNG of success overall and by pile size for each run: grouped bars with their 95 %
    Wilson intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    runs = result["runs"]
    sizes = [str(s) for s in result["pile_sizes"]]
    groups = ["all"] + [f"{s} logs" for s in sizes]
    x = np.arange(len(groups))
    width = 0.8 / len(runs)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(groups) * max(2, len(runs)) / 2), 4.2))
    for j, run in enumerate(runs):
        entries = [run] + [run["by_pile_size"][s] for s in sizes]
        rate = np.array([100 * e["success_rate"] for e in entries])
        lo = np.array([100 * e["ci95"][0] for e in entries])
        hi = np.array([100 * e["ci95"][1] for e in entries])
        pos = x - 0.4 + width * (j + 0.5)
        ax.bar(pos, rate, width * 0.92, yerr=[rate - lo, hi - rate], capsize=3, label=run["name"])
        for px, r in zip(pos, rate):
            ax.text(
                px,
                1.5,
                f"{r:.1f}",
                ha="center",
                va="bottom",
                rotation=90,
                fontsize=7,
                color="white" if r >= 12 else "black",
            )
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success [%] (95 % Wilson interval)")
    ax.set_title(f"success by pile size, {runs[0]['episodes']} paired episodes")
    ax.grid(axis="y", alpha=0.3)
    ax.set_axisbelow(True)
    ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),
        ncol=min(len(runs), 4),
        frameon=False,
        fontsize=8,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


class _AtLeastTwo(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        if len(values) < 2:
            parser.error(f"RUN: give two runs or more to compare, got {len(values)}")
        setattr(namespace, self.dest, values)


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``craneassist compare``."""
    parser.add_argument(
        "runs",
        metavar="RUN",
        nargs="+",
        type=Path,
        action=_AtLeastTwo,
        help="eval folders (or their episodes.jsonl), two or more; the first is the baseline",
    )
    parser.add_argument(
        "--out", type=Path, default=None, metavar="FILE.md", help="also write the markdown here"
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="draw success by pile size to a PNG",
    )


def run(args: argparse.Namespace) -> int:
    """Load, check and compare the runs; print the markdown (and write --out, --plot)."""
    result = compare(load_runs(args.runs))
    text = format_markdown(result)
    print(text, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if args.plot is not None:
        plot(result, args.plot)
    return 0
