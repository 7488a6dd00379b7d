"""``craneassist.rollout.WorkerPool``: state built once per worker, errors surface at once."""

from __future__ import annotations

import os
import time

import pytest

from craneassist.errors import InvalidInput, UnknownName
from craneassist.rollout import RemoteTraceback, WorkerPool


class Counter:
    """A worker's state: how many tasks it ran, in which process."""

    def __init__(self, offset: int):
        self.offset = offset
        self.calls = 0
        self.closed = False

    def close(self) -> None:
        self.closed = True


def make_counter(offset: int) -> Counter:
    return Counter(offset)


def refuse_setup(name: str) -> Counter:
    raise UnknownName("policy", name, ["scripted", "ppo"])


def square_plus(state: Counter, x: int) -> int:
    state.calls += 1
    return x * x + state.offset


def where(state: Counter, x: int) -> tuple[int, int, int]:
    state.calls += 1
    time.sleep(0.01)
    return x, os.getpid(), state.calls


def die_on_two(state: Counter, x: int) -> int:
    if x == 2:
        os._exit(3)  # a worker that crashes (a segfault, the OOM killer)
    return x


def raise_local(state: Counter, x: int) -> int:
    class Unpicklable(Exception):
        pass

    raise Unpicklable("local exception class")


def fail_on_three(state: Counter, x: int) -> int:
    if x == 3:
        raise InvalidInput(f"item {x} is refused")
    time.sleep(0.05)
    return x


def test_workers_1_and_2_give_the_same_results_in_order():
    items = list(range(20))
    with WorkerPool(make_counter, (7,), workers=1) as pool:
        one = list(pool.imap(square_plus, items))
    with WorkerPool(make_counter, (7,), workers=2) as pool:
        two = list(pool.imap(square_plus, items))
        unordered = list(pool.imap(square_plus, items, ordered=False))
    assert one == two == [x * x + 7 for x in items]
    assert sorted(unordered) == one


def test_each_worker_builds_its_state_once_and_keeps_it():
    with WorkerPool(make_counter, (0,), workers=2) as pool:
        rows = list(pool.imap(where, range(30)))
    assert [r[0] for r in rows] == list(range(30))
    pids = {pid for _, pid, _ in rows}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    for pid in pids:  # a worker's counter counts every task it ran: its state was kept
        calls = sorted(c for _, p, c in rows if p == pid)
        assert calls == list(range(1, len(calls) + 1))


def test_workers_1_runs_in_this_process_and_closes_its_state():
    pool = WorkerPool(make_counter, (0,), workers=1)
    rows = list(pool.imap(where, range(3)))
    assert {pid for _, pid, _ in rows} == {os.getpid()}
    assert [c for _, _, c in rows] == [1, 2, 3]
    state = pool._local[0]
    pool.close()
    assert state.closed


@pytest.mark.parametrize("workers", [1, 2])
def test_a_setup_that_raises_surfaces_promptly_with_its_message(workers):
    t0 = time.monotonic()
    with pytest.raises(UnknownName, match="unknown policy 'nosuch'") as info:
        with WorkerPool(refuse_setup, ("nosuch",), workers=workers) as pool:
            list(pool.imap(square_plus, range(10)))
    assert time.monotonic() - t0 < 10.0
    assert info.value.name == "nosuch" and info.value.known == ("scripted", "ppo")
    if workers > 1:
        assert isinstance(info.value.__cause__, RemoteTraceback)
        assert "refuse_setup" in str(info.value.__cause__)


def test_a_task_that_raises_stops_the_other_workers():
    pool = WorkerPool(make_counter, (0,), workers=2)
    got = []
    t0 = time.monotonic()
    with pytest.raises(InvalidInput, match="item 3 is refused"):
        for x in pool.imap(fail_on_three, range(1000)):
            got.append(x)
    assert time.monotonic() - t0 < 10.0
    assert got == [0, 1, 2]
    assert pool._executor is None  # the workers were ended, nothing is retried
    # the pool can run again afterwards (fresh workers)
    assert list(pool.imap(square_plus, [2, 3])) == [4, 9]
    pool.close()


def test_a_worker_that_dies_ends_the_run_instead_of_hanging():
    from concurrent.futures.process import BrokenProcessPool

    t0 = time.monotonic()
    with pytest.raises(BrokenProcessPool):
        with WorkerPool(make_counter, (0,), workers=2) as pool:
            list(pool.imap(die_on_two, range(50)))
    assert time.monotonic() - t0 < 10.0


def test_an_exception_that_does_not_pickle_still_surfaces():
    with pytest.raises(RuntimeError, match="Unpicklable: local exception class"):
        with WorkerPool(make_counter, (0,), workers=2) as pool:
            list(pool.imap(raise_local, range(3)))


@pytest.mark.parametrize("workers", [0, -1, 1.5])
def test_bad_worker_counts_are_refused(workers):
    with pytest.raises(InvalidInput, match="workers"):
        WorkerPool(make_counter, (0,), workers=workers)
