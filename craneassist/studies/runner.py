"""Running study tasks on worker processes (or on a Ray cluster) and keeping them resumable.

Every study is a list of *tasks* (small picklable tuples, each fully fixed by its contents:
the episode's seed, the noise level, ...) and a module-level function or picklable object
``fn(env, policy, task) -> dict``. :func:`map_tasks` runs them on a
:class:`craneassist.rollout.WorkerPool` (one env and one policy per worker, built once) or
on Ray actors; results come back in any order and the caller keys them, so they are
identical to one worker's.

:class:`ResultLog` is the resumable side: one JSON line per finished task, flushed at once;
``--resume`` re-runs only the tasks without a line.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from craneassist.argtypes import nonnegative_int, unit_interval
from craneassist.errors import InvalidInput

TaskFn = Callable[[Any, Any, Any], dict]


def _apply(fn: TaskFn, state: Any, task: Any) -> dict:
    """A WorkerPool task: ``fn`` on the worker's env and policy."""
    return fn(state.env, state.policy, task)


class _RayWorker:
    """One env and one policy on a Ray worker (a Ray actor; the class is wrapped on use)."""

    def __init__(self, fn: TaskFn, policy: str | None, env_kwargs: dict | None):
        from craneassist.rollout import PolicyEnv

        self.fn = fn
        self.state = PolicyEnv.build(policy, env_kwargs)

    def run(self, task: Any) -> dict:
        return _apply(self.fn, self.state, task)


def _ray_map(
    fn: TaskFn, tasks: list, policy: str | None, env_kwargs: dict | None, workers: int, address: str
) -> Iterator[dict]:
    from craneassist.errors import require

    ray = require("ray", "ray")
    from ray.util import ActorPool

    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    n = workers if workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
    actor = ray.remote(num_cpus=1)(_RayWorker)
    actors = [actor.remote(fn, policy, env_kwargs) for _ in range(min(n, len(tasks)))]
    pool = ActorPool(actors)
    try:
        yield from pool.map_unordered(lambda a, t: a.run.remote(t), tasks)
    finally:
        for a in actors:
            ray.kill(a)


def map_tasks(
    fn: TaskFn,
    tasks: Iterable,
    policy: str | None,
    env_kwargs: dict | None,
    workers: int = 1,
    ray_address: str | None = None,
) -> Iterator[dict]:
    """Yield ``fn(env, policy, task)`` for every task as each finishes (any order).

    ``policy``: registry name or checkpoint path loaded once per worker (None: no policy),
    checked here before any worker starts; ``env_kwargs``:
    :func:`craneassist.sim.env.make_env` arguments (None: no env); ``workers``: processes (1:
    this process); ``ray_address``: run on Ray actors instead (``"auto"``,
    ``"ray://host:10001"``, or any address ``ray.init`` takes; an already initialised Ray is
    used as it is), ``workers`` actors (0: one per cluster CPU). An error in a worker is
    raised here and ends the run.
    """
    from craneassist.rollout import PolicyEnv, WorkerPool, check_policy

    tasks = list(tasks)
    if policy is not None:
        check_policy(policy)
    if not tasks:
        return
    if ray_address:
        yield from _ray_map(fn, tasks, policy, env_kwargs, workers, ray_address)
        return
    if workers < 1:
        raise InvalidInput(f"--workers must be >= 1 without --ray, got {workers}")
    with WorkerPool(
        PolicyEnv.build, (policy, env_kwargs), workers=min(workers, len(tasks))
    ) as pool:
        yield from pool.imap(functools.partial(_apply, fn), tasks, ordered=False)


def progress(total: int, initial: int, desc: str, enabled: bool):
    """A tqdm bar (or a do-nothing stand-in when ``enabled`` is False)."""
    if enabled:
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=desc, unit="ep")

    class _Quiet:
        def update(self, n: int = 1) -> None:
            pass

        def set_postfix(self, **kw) -> None:
            pass

        def close(self) -> None:
            pass

    return _Quiet()


class ResultLog:
    """``DIR/NAME.jsonl``: one result per line, keyed by ``key_field``, flushed per line."""

    def __init__(self, path: Path, key_field: str = "key"):
        self.path = Path(path)
        self.key_field = key_field

    def read(self) -> dict:
        out: dict = {}
        if not self.path.exists():
            return out
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption: that task runs again
            if isinstance(rec, dict) and self.key_field in rec:
                out[_hashable(rec[self.key_field])] = rec
        return out

    def start(self, resume: bool) -> dict:
        """The finished results (empty unless ``resume``); rewrites the file without a torn
        line so that appends start on a fresh line."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        done = self.read() if resume else {}
        if not resume and self.read():
            raise InvalidInput(
                f"{self.path} already has results; pass --resume to continue it "
                "or pick another --out"
            )
        self.path.write_text("".join(json.dumps(r) + "\n" for r in done.values()))
        return done

    def append(self, rec: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()


def _hashable(v: Any) -> Any:
    return tuple(_hashable(x) for x in v) if isinstance(v, list) else v


def check_settings(out: Path, settings: dict, resume: bool) -> None:
    """Write ``out/run.json``; on ``resume`` refuse settings other than the recorded ones."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "run.json"
    settings = json.loads(json.dumps(settings))
    if resume and path.exists():
        old = json.loads(path.read_text())
        if old != settings:
            diff = {
                k: (old.get(k), settings.get(k))
                for k in set(old) | set(settings)
                if old.get(k) != settings.get(k)
            }
            raise InvalidInput(
                f"--resume with other settings than {path} records (recorded, given): {diff}"
            )
    path.write_text(json.dumps(settings, indent=1))


def run_logged(
    path: Path,
    resume: bool,
    fn: TaskFn,
    tasks: list,
    keyfn: Callable[[Any], Any],
    policy: str | None,
    env_kwargs: dict | None,
    workers: int,
    ray_address: str | None,
    desc: str,
    show: bool,
) -> dict:
    """Run the tasks whose key is not yet in the :class:`ResultLog` at ``path`` (everything
    unless ``resume``), appending each result as it finishes; returns all results by key."""
    log = ResultLog(path)
    done = log.start(resume)
    todo = [t for t in tasks if keyfn(t) not in done]
    bar = progress(len(tasks), len(tasks) - len(todo), desc, show)
    try:
        for rec in map_tasks(fn, todo, policy, env_kwargs, workers, ray_address):
            log.append(rec)
            done[_hashable(rec[log.key_field])] = rec
            bar.update(1)
    finally:
        bar.close()
    return done


def add_episode_args(
    ap: argparse.ArgumentParser,
    library_help: str = "draw piles from this library (default: fresh piles)",
    library: str | None = None,
) -> None:
    """--seed, --difficulty, --logs, --library (the studies that draw evaluation episodes)."""
    from craneassist.rollout.episode import logs_range

    ap.add_argument(
        "--seed", type=nonnegative_int, default=0, help="run seed: fixes every episode's pile"
    )
    ap.add_argument(
        "--difficulty", type=unit_interval, default=1.0, help="pile difficulty d in [0, 1]"
    )
    ap.add_argument(
        "--logs", type=logs_range, default=(2, 5), help="pile sizes [logs], e.g. 2-5 or 3"
    )
    ap.add_argument("--library", default=library, help=library_help)


def add_common_args(ap: argparse.ArgumentParser, policy: str = "ppo") -> None:
    """--policy, --out, --workers, --resume, --ray, --no-progress (every study has them)."""
    ap.add_argument("--policy", default=policy, help="registry name or checkpoint path")
    ap.add_argument("--out", type=Path, default=None, help="output folder")
    ap.add_argument(
        "--workers",
        type=nonnegative_int,
        default=os.cpu_count() or 1,
        help="worker processes; Ray actors with --ray (0: one per cluster CPU)",
    )
    ap.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    ap.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the episodes on a Ray cluster (pip install 'craneassist[ray]')",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
