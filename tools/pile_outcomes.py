"""How the failures of several policies spread over the same piles (session 9).

Reads the ``episodes.jsonl`` of evaluations of the same library (``craneassist eval --out DIR``)
and prints, for every number k, on how many piles exactly k of the policies failed, next to
what independent failures at the policies' own rates would give. If the same few piles beat
every policy, the counts pile up at k = n; if failures are coin tosses on many piles, they
spread over small k. Also prints how many piles every policy solved, how many at least one
solved, and on how many more than half of them succeeded.

``python tools/pile_outcomes.py runs/record-soup10 runs/eval-servo-1000 ...``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def outcomes(run: Path) -> dict[int, bool]:
    from craneassist.policies.evaluate import read_records

    path = run / "episodes.jsonl"
    if not path.is_file():
        raise SystemExit(f"{run}: no episodes.jsonl (an evaluation folder of craneassist eval --out)")
    return {int(r["episode"]): bool(r["success"]) for r in read_records(path)}


def poisson_binomial(p: np.ndarray) -> np.ndarray:
    """P(k of len(p) independent events with probabilities p happen), k = 0..len(p)."""
    dist = np.array([1.0])
    for q in p:
        dist = np.convolve(dist, [1 - q, q])
    return dist


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluation folders of the same library")
    a = ap.parse_args()
    if len(a.runs) < 2:
        raise SystemExit("give at least two evaluation folders")
    runs = [outcomes(r) for r in a.runs]
    piles = sorted(set.intersection(*(set(r) for r in runs)))
    if not piles:
        raise SystemExit("the evaluations share no episode")
    ok = np.array([[r[e] for e in piles] for r in runs])  # (policies, piles)
    fail_rate = 1.0 - ok.mean(1)
    k = (~ok).sum(0)
    expect = poisson_binomial(fail_rate) * len(piles)
    print(f"{len(runs)} policies, {len(piles)} shared piles; success "
          f"{ok.mean(1).min():.3f}-{ok.mean(1).max():.3f}")
    print(" failed by k policies | piles | independent failures would give")
    for i in range(len(runs) + 1):
        if (k == i).sum() or expect[i] >= 0.5:
            print(f" {i:20d} | {int((k == i).sum()):5d} | {expect[i]:8.1f}")
    print(f"solved by every policy {int((k == 0).sum())}, by at least one {int((k < len(runs)).sum())}; "
          f"by more than half {int((k < len(runs) / 2).sum())}")


if __name__ == "__main__":
    main()
