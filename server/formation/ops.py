"""Operations that command the fleet without holding up the manager's loop (issue 16 target 2; DESIGN §1).

Every formation operation that sends commands (a start, a join, an abort, a re-plan after a loss,
a recovery, a fleet command) is written as a generator, an :data:`Op`: wherever it needs the
fleet's answers it ``yield``\\ s a :class:`Batch` (one command per UAV) and is resumed with a
:class:`~server.fleet.commands.UavResult` per UAV; its ``return`` value is its result::

    def start(...) -> Op[OperationResult]:
        results = yield Batch({u: assign(u) for u in order})
        ...

Two drivers run them:

* :func:`run_inline` sends each batch on the calling thread and resumes at once (unit tests,
  scripts: the operation blocks its caller as a plain call would);
* :class:`OpRunner` (the ground station): the code between two yields runs on the manager thread
  (:class:`~server.formation.worker.ManagerWorker`), each batch is sent on a small pool of sender
  threads, and when its results are in the operation is resumed **as a job on the manager
  thread** (``submit``), so every change to the missions stays single-threaded while the
  manager's tick goes on. Operations with the same ``key`` (a mission id) run one after the
  other, in the order handed over (a start, then an abort of the same mission; a start, then the
  re-plan of a loss during it); operations of different keys, and those without one (``None``),
  run side by side. Commands to one UAV still never overlap: :class:`CommandSender
  <server.fleet.commands.CommandSender>` holds a lock per UAV. After every step (up to the next
  yield, or the end) ``after_step`` runs on the manager thread (the station persists the missions
  changed and stores the events emitted, :meth:`server.services.jobs.ManagerJobs.settle`;
  :meth:`OpRunner.midway` names the missions between two steps, which it writes only once their
  operation ended: one write of a 200-UAV formation per start instead of one per step).

Each operation's result (or exception) comes back through the :class:`concurrent.futures.Future`
that :meth:`OpRunner.run` returned. :meth:`OpRunner.close` fails every operation not finished
with :class:`~server.formation.worker.WorkerStopped` at once (the station is stopping: no caller
waits for a fleet that no one will hear).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections import deque
from collections.abc import Callable, Generator, Mapping
from concurrent.futures import Future, InvalidStateError, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeAlias, TypeVar

from protocol import Command
from server.fleet.commands import CommandSender, UavResult
from server.formation.worker import WorkerStopped

__all__ = ["Batch", "Op", "OpRunner", "no_commands", "run_inline"]

log = logging.getLogger("skyring.server.ops")

T = TypeVar("T")


@dataclass(frozen=True)
class Batch:
    """One command per UAV (sent in parallel) and, optionally, a check made again under each UAV's
    lock before every attempt (false: not sent, :data:`~server.fleet.commands.SUPERSEDED`)."""

    commands: Mapping[str, Command]
    still_valid: Callable[[], bool] | None = None


Op: TypeAlias = Generator[Batch, dict[str, UavResult], T]
"""An operation: yields batches, is sent their results, returns its result (module docstring)."""


def no_commands(fn: Callable[[], T]) -> Op[T]:
    """``fn`` as an operation that sends nothing (it keeps its place in its key's order)."""
    yield from ()
    return fn()


def run_inline(op: Op[T], sender: CommandSender) -> T:
    """Drive ``op`` on this thread: each batch is sent by ``sender`` and waited for (blocking)."""
    try:
        batch = next(op)
        while True:
            batch = op.send(sender.send_all(batch.commands, still_valid=batch.still_valid))
    except StopIteration as stop:
        result: T = stop.value
        return result


Submit: TypeAlias = Callable[[Callable[[], Any]], "Future[Any]"]
"""Runs a function on the manager thread (``ManagerWorker.submit``)."""


@dataclass(eq=False)
class _Entry:
    op: Op[Any]
    key: str | None
    future: Future[Any] = field(default_factory=Future)
    started: bool = False
    ended: bool = False


class OpRunner:
    """Runs operations on the manager thread with their batches sent elsewhere (module docstring).

    ``sender``: sends the batches. ``submit``: runs a function on the manager thread.
    ``after_step``: called on the manager thread after each step of an operation (its exceptions
    are logged). ``max_batches``: batches sent at once (each fans out to its UAVs in parallel,
    ``policy.max_parallel``). :meth:`run` and the steps belong to the manager thread; :meth:`close`
    and :meth:`busy` may be called from any.
    """

    def __init__(
        self,
        sender: CommandSender,
        submit: Submit,
        *,
        after_step: Callable[[], None] | None = None,
        max_batches: int = 8,
        name: str = "skyring-ops",
    ) -> None:
        if max_batches < 1:
            raise ValueError(f"max_batches must be >= 1, got {max_batches}")
        self.sender = sender
        self._submit = submit
        self._after_step = after_step
        self._pool = ThreadPoolExecutor(max_workers=max_batches, thread_name_prefix=name)
        self._queues: dict[str, deque[_Entry]] = {}
        """Per key: the operation running (first) and those waiting for it, in order."""
        self._open: set[_Entry] = set()
        self._lock = threading.Lock()
        self._closed = False

    # -- any thread -------------------------------------------------------------------------
    def busy(self) -> int:
        """Operations handed over and not finished (running, waiting for a batch or for their turn)."""
        with self._lock:
            return len(self._open)

    def midway(self) -> set[str]:
        """Keys whose operation has started and not ended (its mission is between two of its steps)."""
        with self._lock:
            return {k for k, q in self._queues.items() if q and q[0].started and not q[0].ended}

    def close(self) -> None:
        """Fail every operation not finished with :class:`WorkerStopped` and refuse new ones; the
        batches queued are not sent, those being sent end on their own (within one command policy)."""
        with self._lock:
            self._closed = True
            pending, self._open = list(self._open), set()
            self._queues.clear()
        for entry in pending:
            _fail(entry.future, WorkerStopped("the ground station is shutting down"))
        self._pool.shutdown(wait=False, cancel_futures=True)

    # -- the manager thread -----------------------------------------------------------------
    def run(self, key: str | None, op: Op[T]) -> Future[T]:
        """Start ``op`` now, or after the operations of ``key`` handed over before it; its future."""
        entry = _Entry(op, key)
        entry.future.set_running_or_notify_cancel()  # a caller that gives up cannot cancel it half-way
        with self._lock:
            if self._closed:
                _fail(entry.future, WorkerStopped("the ground station is shutting down"))
                return entry.future
            self._open.add(entry)
            queue = self._queues.setdefault(key, deque()) if key is not None else None
            if queue is not None:
                queue.append(entry)
                if len(queue) > 1:
                    return entry.future  # its turn comes when the one before it finishes
        self._start(entry)
        return entry.future

    def _start(self, entry: _Entry) -> None:
        """Run ``entry`` (and, as each finishes without waiting, the next ones of its key)."""
        current: _Entry | None = entry
        while current is not None:
            current.started = True
            if not self._step(current):
                return  # waiting for a batch
            current = self._next_of(current)

    def _next_of(self, done: _Entry) -> _Entry | None:
        """The operation of ``done``'s key after it (now its turn), or None."""
        if done.key is None:
            return None
        with self._lock:
            queue = self._queues.get(done.key)
            if queue is None or not queue or queue[0] is not done:
                return None  # closed meanwhile
            queue.popleft()
            if not queue:
                del self._queues[done.key]
                return None
            return queue[0]

    def _step(
        self, entry: _Entry, results: dict[str, UavResult] | None = None, error: BaseException | None = None
    ) -> bool:
        """Advance ``entry`` (sent ``results``, or ``error`` thrown in) to its next non-empty batch,
        which goes to the sender threads, or to its end; True when it ended. ``after_step`` runs
        before its result is given, so that its caller reads what it changed."""
        try:
            batch = entry.op.throw(error) if error is not None else entry.op.send(results)  # type: ignore[arg-type]
            while not batch.commands:
                batch = entry.op.send({})
        except StopIteration as stop:
            entry.ended = True
            self._settle()
            self._finish(entry, stop.value, None)
            return True
        except BaseException as e:  # the operation's own refusal or failure: its caller's
            entry.ended = True
            self._settle()
            self._finish(entry, None, e)
            return True
        self._settle()
        try:
            sent = self._pool.submit(self.sender.send_all, batch.commands, still_valid=batch.still_valid)
        except RuntimeError as e:  # the pool is shut down: the station is stopping
            entry.op.close()
            self._finish(entry, None, WorkerStopped(f"the ground station is shutting down ({e})"))
            return True
        sent.add_done_callback(lambda f: self._results_in(entry, f))
        return False

    def _results_in(self, entry: _Entry, sent: Future[dict[str, UavResult]]) -> None:
        """(A sender thread.) Resume ``entry`` with its batch's results on the manager thread."""
        job = self._submit(lambda: self._resume(entry, sent))
        job.add_done_callback(lambda j: _fail(entry.future, j.exception()))

    def _resume(self, entry: _Entry, sent: Future[dict[str, UavResult]]) -> None:
        with self._lock:
            if entry not in self._open:
                return  # failed by close()
        if sent.cancelled():
            ended = self._step(entry, error=WorkerStopped("the ground station is shutting down"))
        elif (error := sent.exception()) is not None:
            log.error("a command batch failed: %s", error, exc_info=error)
            ended = self._step(entry, error=error)
        else:
            ended = self._step(entry, sent.result())
        if ended and (nxt := self._next_of(entry)) is not None:
            self._start(nxt)

    def _finish(self, entry: _Entry, value: Any, error: BaseException | None) -> None:
        with self._lock:
            self._open.discard(entry)
        if error is None:
            _set(entry.future, value)
        else:
            _fail(entry.future, error)

    def _settle(self) -> None:
        if self._after_step is None:
            return
        try:
            self._after_step()
        except Exception:
            log.exception("after an operation's step")


def _set(future: Future[Any], value: Any) -> None:
    with contextlib.suppress(InvalidStateError):  # failed by close() meanwhile
        future.set_result(value)


def _fail(future: Future[Any], error: BaseException | None) -> None:
    if error is None:
        return
    with contextlib.suppress(InvalidStateError):  # done already
        future.set_exception(error)
