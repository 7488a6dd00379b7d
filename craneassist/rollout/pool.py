"""Worker processes that each build their state once and run many tasks on it.

A :class:`WorkerPool` is given a *setup* function: each worker calls ``setup(*setup_args)``
once, at its first task, and keeps what it returns (an env and a policy, say); every task
then runs as ``task(state, item)`` on that state. Tasks and items must be picklable
(module-level functions, plain data). With ``workers=1`` everything runs in this process, with
results identical to several workers'.

An exception in a setup or a task is raised again in this process (the same type, message and
attributes, with the worker's traceback as its cause), the other workers are stopped and
nothing is retried, so a bad input ends the run at once instead of respawning workers.
Workers run PyTorch (and OpenMP) on one thread each; the in-process mode does the same so
that both give the same numbers.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import pickle
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from craneassist.errors import InvalidInput

#: a worker process's state: its setup function and arguments, and once built, the state
_worker: dict[str, Any] = {}


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker process (its ``__cause__``)."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return self.text


def _one_thread() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def _rebuild(cls: type, args: tuple, state: dict) -> BaseException:
    exc = cls.__new__(cls, *args)
    exc.args = args
    exc.__dict__.update(state)
    return exc


class _Failure:
    """An exception of a worker, in a form that always crosses a process boundary."""

    def __init__(self, exc: BaseException):
        self.traceback = "".join(traceback.format_exception(exc))
        state = {k: v for k, v in getattr(exc, "__dict__", {}).items() if k != "__notes__"}
        for payload in (
            (type(exc), exc.args, state),
            (RuntimeError, (f"{type(exc).__name__}: {exc}",), {}),
        ):
            try:
                blob = pickle.dumps(payload)
                _rebuild(*pickle.loads(blob))
            except Exception:  # an exception type or attribute that does not pickle
                continue
            self.blob = blob
            break

    def exception(self) -> BaseException:
        exc = _rebuild(*pickle.loads(self.blob))
        exc.__cause__ = RemoteTraceback(self.traceback)
        return exc


def _worker_start(setup: Callable, setup_args: tuple) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    _worker.clear()
    _worker["setup"] = (setup, setup_args)


def _worker_task(task: Callable, item: Any) -> Any:
    try:
        if "state" not in _worker:
            setup, setup_args = _worker["setup"]
            _one_thread()
            _worker["state"] = setup(*setup_args)
        _one_thread()
        return task(_worker["state"], item)
    except Exception as exc:
        return _Failure(exc)


def _context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


class WorkerPool:
    """Worker processes that each build their state once and run tasks on it.

    ``setup(*setup_args)`` builds a worker's state at its first task; ``workers == 1`` runs
    everything in this process (no subprocess), with identical results. A state with a
    ``close()`` method built in this process is closed by :meth:`close`; a worker process's
    state ends with its process.
    """

    def __init__(self, setup: Callable[..., Any], setup_args: tuple = (), *, workers: int = 1):
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise InvalidInput(f"workers must be an integer >= 1, got {workers!r}")
        self.setup = setup
        self.setup_args = tuple(setup_args)
        self.workers = workers
        self._executor: cf.ProcessPoolExecutor | None = None
        self._local: list[Any] = []  # the in-process state, once built

    # -- running tasks ----------------------------------------------------------------------
    def imap(
        self, task: Callable[[Any, Any], Any], items: Iterable, *, ordered: bool = True
    ) -> Iterator[Any]:
        """Yield ``task(state, item)`` for every item: in the items' order if ``ordered``,
        else as each finishes. Items are taken from ``items`` as workers become free."""
        if self.workers == 1:
            yield from self._imap_here(task, items)
        else:
            yield from self._imap_workers(task, items, ordered)

    def _imap_here(self, task: Callable, items: Iterable) -> Iterator[Any]:
        for item in items:
            if not self._local:
                _one_thread()
                self._local.append(self.setup(*self.setup_args))
            _one_thread()
            yield task(self._local[0], item)

    def _imap_workers(self, task: Callable, items: Iterable, ordered: bool) -> Iterator[Any]:
        if self._executor is None:
            self._executor = cf.ProcessPoolExecutor(
                self.workers,
                mp_context=_context(),
                initializer=_worker_start,
                initargs=(self.setup, self.setup_args),
            )
        executor = self._executor
        source = iter(items)
        pending: deque[cf.Future] = deque()
        finished = False

        def submit() -> None:
            for item in source:
                pending.append(executor.submit(_worker_task, task, item))
                if len(pending) >= 2 * self.workers:
                    return

        try:
            submit()
            while pending:
                if ordered:
                    future = pending.popleft()
                else:
                    done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    future = next(f for f in pending if f in done)
                    pending.remove(future)
                result = future.result()
                if isinstance(result, _Failure):
                    raise result.exception()
                submit()
                yield result
            finished = True
        finally:
            if not finished:
                for future in pending:
                    future.cancel()
                self._stop_workers()

    # -- ending -----------------------------------------------------------------------------
    def _stop_workers(self) -> None:
        """End the worker processes now (running tasks are abandoned)."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        # ProcessPoolExecutor has no public way to end busy workers before Python 3.14
        processes = list((getattr(executor, "_processes", None) or {}).values())
        for p in processes:
            if p.is_alive():
                p.terminate()
        executor.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.join(timeout=5.0)
            if p.is_alive():
                p.kill()
                p.join(timeout=5.0)

    def close(self) -> None:
        """Wait for the worker processes to end; close the in-process state."""
        executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
        while self._local:
            close = getattr(self._local.pop(), "close", None)
            if callable(close):
                close()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        if exc_info[0] is not None:
            self._stop_workers()
        self.close()
