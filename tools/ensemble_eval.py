"""Several checkpoints driven as one: the mean of their mean actions (docs/training.md, session 17).

Asks whether the learned agents' failures are a learner's noise, which averaging networks
trained apart would cancel, or shared (the law: ``craneassist.policies.ensemble``). Runs as
``craneassist eval --library`` (episode i on pile i, the placements of ``--seed``, the
project's episode loop and rounding), writes ``OUT/episodes.jsonl`` (flushed per episode) and
``OUT/summary.json``, and prints the success. A one-member ensemble gives that checkpoint's
``craneassist eval`` episodes exactly.

``python tools/ensemble_eval.py --library runs/piles_eval1000.npz --out runs/record-ens5
runs/ppo-g16.zip runs/a18d6-g16.zip runs/a20-d4.zip runs/a19-g16.zip runs/a20-bc.zip``
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

from craneassist.policies.ensemble import EnsemblePolicy

_W: dict = {}


def _init(library: str, members: list[str]) -> None:
    import torch

    torch.set_num_threads(1)
    from craneassist.policies import load
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env

    env = make_env(config=replace(EnvConfig(), pile_library=library))
    _W.update(env=env, policy=EnsemblePolicy([load(m, expect_layout=env.unwrapped.layout) for m in members]))


def _run(spec) -> dict:
    from craneassist.policies.evaluate import run_episode

    return run_episode(_W["env"], _W["policy"], spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("members", nargs="+", help="checkpoints (.zip)")
    ap.add_argument("--library", required=True)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    missing = [m for m in a.members if not Path(m).is_file()]
    if missing:
        ap.error(f"no checkpoint at {', '.join(missing)}")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import multiprocessing as mp

    from craneassist.policies.evaluate import episode_specs, summarize

    specs = [replace(s, pile=s.episode) for s in episode_specs(a.episodes, a.seed, (2, 5), 1.0)]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    recs = []
    with mp.get_context("forkserver").Pool(a.workers, initializer=_init, initargs=(a.library, a.members)) as pool, \
            open(out / "episodes.jsonl", "w") as f:
        for rec in pool.imap_unordered(_run, specs, chunksize=1):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            recs.append(rec)
    summary = {**summarize(recs), "members": a.members, "library": a.library, "seed": a.seed}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{out}: {summary['success_rate']:.1%} of {len(recs)}")


if __name__ == "__main__":
    main()
