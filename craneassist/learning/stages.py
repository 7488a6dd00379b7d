"""The bookkeeping of a staged run (:mod:`craneassist.learning.recipe`): its stages record,
the check that a run goes on with its own settings, and the training piles it generates.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict
from pathlib import Path

from craneassist.errors import InvalidInput
from craneassist.learning.config import TrainConfig

STAGES_FILE = "stages.json"
#: the settings that may differ between the invocations of one staged run
MAY_CHANGE = ("ppo_steps", "workers")


class Stages:
    """The record of a staged run's finished stages (``RUN/stages.json``), in order."""

    def __init__(self, out: Path):
        self.path = Path(out) / STAGES_FILE
        self.rows: list[dict] = []
        if self.path.exists():
            self.rows = json.loads(self.path.read_text())["stages"]

    def get(self, name: str) -> dict | None:
        """The row of stage ``name``, or None if it has not finished."""
        return next((r for r in self.rows if r["stage"] == name), None)

    def put(self, row: dict) -> None:
        """Record a finished stage (replacing an earlier row of the same name); atomically."""
        self.rows = [r for r in self.rows if r["stage"] != row["stage"]] + [row]
        self._write()

    def drop(self, name: str) -> None:
        """Forget stage ``name`` (it will run again)."""
        self.rows = [r for r in self.rows if r["stage"] != name]
        self._write()

    def _write(self) -> None:
        tmp = self.path.with_name(self.path.name + ".part")
        tmp.write_text(json.dumps({"stages": self.rows}, indent=1))
        os.replace(tmp, self.path)

    def totals(self) -> tuple[int, float]:
        """Env steps and wall-clock [s] at the end of the last finished stage."""
        if not self.rows:
            return 0, 0.0
        last = self.rows[-1]
        return int(last["env_steps_total"]), float(last["wall_total_s"])


def jsonable(cfg: TrainConfig) -> dict:
    """The settings as JSON data (tuples as lists), as ``config.json`` holds them."""
    return json.loads(json.dumps(asdict(cfg)))


def check_same_run(cfg: TrainConfig, out: Path) -> None:
    """Refuse to go on in ``out`` with settings other than its run's (but :data:`MAY_CHANGE`)."""
    path = Path(out) / "config.json"
    if not path.exists():
        return
    old, new = json.loads(path.read_text()), jsonable(cfg)
    if new["ppo_steps"] < old.get("ppo_steps", 0) and (Path(out) / "ppo").exists():
        raise InvalidInput(
            f"{out} has trained PPO for ppo_steps {old['ppo_steps']}: its budget can grow "
            f"(the run goes on), not shrink to {new['ppo_steps']}"
        )
    # a setting the run's record lacks (added to TrainConfig after the run began) had its
    # default value there
    defaults = jsonable(TrainConfig())
    diff = [
        k
        for k in sorted(set(old) | set(new))
        if k not in MAY_CHANGE and old.get(k, defaults.get(k)) != new.get(k)
    ]
    if diff:
        shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff[:4])
        raise InvalidInput(
            f"{out} holds a run of other settings ({shown}); run it with its own settings to "
            "go on, or pick another --out"
        )


def finish(stages: Stages, run, name: str, start: tuple[int, float], **fields) -> dict:
    """Record stage ``name`` finished: its env steps and wall-clock since ``start`` (:func:`mark`
    of ``run`` when it began), the run's totals, and ``fields``; returns the row."""
    steps, wall = run.env_steps - start[0], run.wall_s - start[1]
    row = {
        "stage": name,
        "env_steps": steps,
        "wall_s": round(wall, 1),
        "env_steps_per_s": round(steps / wall, 1) if wall > 0 and steps else None,
        "env_steps_total": run.env_steps,
        "wall_total_s": round(run.wall_s, 1),
        **fields,
    }
    busy = wall - float(fields.get("eval_s") or 0.0)  # without the stage's evaluations
    if "eval_s" in fields and steps and busy > 0:
        row["env_steps_per_s_without_eval"] = round(steps / busy, 1)
    stages.put(row)
    success = row.get("success")
    run.log(
        f"stage {name} finished: {steps} env steps, {wall:.0f} s"
        + ("" if success is None else f", success {success:.1%}")
    )
    return row


def mark(run) -> tuple[int, float]:
    """The run's env steps and wall-clock [s] now (a stage's start, for :func:`finish`)."""
    return run.env_steps, run.wall_s


def _pile_setup():
    from craneassist.sim.config import SimConfig

    return SimConfig()


def _pile_task(sim, job: tuple[int, int]):
    from craneassist.sim.piles import generate_pile

    seed, n_logs = job
    return generate_pile(seed, n_logs, sim, capture=True)


def make_training_piles(n: int, seed: int, path: Path, workers: int) -> Path:
    """The library :func:`craneassist.sim.library.generate_library` makes from ``n`` and
    ``seed`` (pile ``k`` from ``pile_seed(seed, k)``, sizes cycling over 2-5 logs), its piles
    generated on ``workers`` processes; written to ``path``."""
    from tqdm import tqdm

    from craneassist.rollout import WorkerPool
    from craneassist.sim.config import SimConfig
    from craneassist.sim.library import PileLibrary, pile_seed

    pc = SimConfig().pile
    lo, hi = pc.min_logs, pc.max_logs
    jobs = [(pile_seed(seed, k), lo + k % (hi - lo + 1)) for k in range(n)]
    t0 = time.perf_counter()
    with WorkerPool(_pile_setup, (), workers=max(1, min(workers, n))) as pool:
        piles = list(tqdm(pool.imap(_pile_task, jobs), total=n, desc="piles", unit="pile"))
    header = {"n_logs_range": [lo, hi], "generation_s": time.perf_counter() - t0}
    path.parent.mkdir(parents=True, exist_ok=True)
    PileLibrary(tuple(piles), int(seed), "train", header).save(path)
    return path


def read_evals(out: Path) -> list[dict]:
    """The evaluation records of ``out/evals.jsonl`` so far (none if it does not exist)."""
    path = Path(out) / "evals.jsonl"
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def write_evals(out: Path, records: list[dict]) -> None:
    """Replace ``out/evals.jsonl`` with ``records``; atomically."""
    path = Path(out) / "evals.jsonl"
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("".join(json.dumps(e) + "\n" for e in records))
    os.replace(tmp, path)
