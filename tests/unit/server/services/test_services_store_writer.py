"""The store writer (server.services.store_writer): writes run in order on its own thread, a failing
one does not stop the next, a barrier waits for what came before, close performs what is queued."""

from __future__ import annotations

import threading

import pytest

from server.services.store_writer import StoreWriter


def test_writes_run_in_order_on_the_writer_thread_and_a_barrier_waits_for_them() -> None:
    w = StoreWriter()
    gate = threading.Event()
    done: list[int] = []
    threads: set[str] = set()

    def write(i: int) -> int:
        gate.wait(10)
        threads.add(threading.current_thread().name)
        done.append(i)
        return i * i

    futures = [w.submit(lambda i=i: write(i)) for i in range(20)]
    barrier = w.barrier()
    assert not barrier.done() and w.pending == 21  # held by the first write
    gate.set()
    barrier.result(10)
    assert done == list(range(20)) and [f.result(0) for f in futures] == [i * i for i in range(20)]
    assert threads == {"skyring-store-writer"} and w.writes == 21 and w.pending == 0
    assert w.close()


def test_a_failing_write_reaches_its_future_and_the_next_one_runs() -> None:
    w = StoreWriter()

    def refuse() -> None:
        raise RuntimeError("database is locked")

    bad, good = w.submit(refuse), w.submit(lambda: "stored")
    with pytest.raises(RuntimeError, match="locked"):
        bad.result(10)
    assert good.result(10) == "stored" and w.errors == 1
    assert w.barrier().result(10) is None
    assert w.close()


def test_close_performs_what_is_queued_and_later_writes_run_at_once() -> None:
    w = StoreWriter()
    gate = threading.Event()
    done: list[str] = []
    w.submit(lambda: gate.wait(10))
    queued = [w.submit(lambda i=i: done.append(f"q{i}")) for i in range(3)]
    closer = threading.Thread(target=w.close)
    closer.start()
    gate.set()
    closer.join(10)
    assert [f.done() for f in queued] == [True] * 3 and done == ["q0", "q1", "q2"]
    late = w.submit(lambda: threading.current_thread().name)
    assert late.result(0) == threading.current_thread().name  # on the caller's thread, nothing lost
