"""Worker processes that stop cleanly: what `record sim` (and any later command driving the
same workers) runs its trials on.

::

    stop = StopFlag()
    with catch_stop_signals(stop):
        pool = WorkerPool(make_worker, workers=2, stop=stop)
        pool.run(next_task, on_result)
    if stop.signal is not None:
        ...  # interrupted: every result handed to on_result is kept

Each worker process builds its worker object once (``make_worker()``, after the fork: the
pybullet scene is connected inside the process), then handles the tasks it is sent,
``worker.handle(task, stop)`` -> a result, until it is told to close; ``worker.close()`` then
runs (a sweep worker closes its shard: summary and indexes).

SIGINT and SIGTERM, in the parent or in a worker (a terminal's Ctrl-C reaches the whole
process group), set one shared :class:`StopFlag`: no new task is sent, each worker finishes
or drops the task it holds (``handle`` checks the flag between trials), every worker closes,
and :meth:`WorkerPool.run` returns. A second SIGINT in the parent stops at once (the workers
are killed, as by ``kill -9``: their files stay readable and ``piflog doctor --recover``
repairs them).

Workers die with their parent. Should the parent die without closing them (``kill -9``, the
OOM killer, a crash), each worker notices at once and ends within
:data:`PARENT_GONE_EXIT_S` seconds: the parent holds the only copies of its ends of the
workers' pipes (each worker closes the copies a fork gave it), so an idle worker's ``recv``
sees EOF; on Linux each worker also asks the kernel for a SIGTERM when its parent dies
(``prctl(PR_SET_PDEATHSIG)``), which stops a busy one as a SIGTERM does (the trial in hand is
finished and recorded, the shard closed). An alarm set when the death is seen kills a worker
that is not gone by then (its shard is then left without a summary, as after its own
``kill -9``: read by the linear scan, repaired by ``piflog doctor --recover``).
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

from piflog.errors import PiflogError, RecordingError

#: Tasks a worker holds at once: the one it runs and the next, so it never waits for the parent.
IN_FLIGHT = 2
#: Seconds a worker may take to close (its shard's summary) before it is killed.
CLOSE_TIMEOUT_S = 120.0
#: Seconds an orphaned worker (its parent died without closing it) has to finish the trial in
#: hand and close its shard before SIGALRM ends it.
PARENT_GONE_EXIT_S = 3
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class StopFlag:
    """Set once a stop was asked for; ``signal`` is the first signal that asked (or None).
    Shared by the parent and its workers (forked processes). One shared integer and no lock:
    it is set from signal handlers, which must never wait for a lock the interrupted code
    holds."""

    _ERROR = -1  # stopped without a signal (a worker failed)

    def __init__(self) -> None:
        self._value = mp.get_context("fork").RawValue("i", 0)

    def is_set(self) -> bool:
        return bool(self._value.value)

    def set(self, signum: int = 0) -> None:
        if not self._value.value:
            self._value.value = int(signum) or self._ERROR

    @property
    def signal(self) -> signal.Signals | None:
        """The signal that stopped the run; None when it ran to the end or stopped on an
        error."""
        value = int(self._value.value)
        return signal.Signals(value) if value > 0 else None


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def catch_stop_signals(stop: StopFlag) -> Iterator[StopFlag]:
    """While inside: SIGINT and SIGTERM set ``stop`` instead of ending the process; a second
    SIGINT raises KeyboardInterrupt (stop now). Off the main thread (where Python cannot take
    signals) nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    seen: list[int] = []  # this process's own signals: a worker may have set ``stop`` first

    def on_signal(signum: int, _frame: Any) -> None:
        if seen and signum == signal.SIGINT:
            raise KeyboardInterrupt
        seen.append(signum)
        stop.set(signum)

    previous = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class Worker(Protocol):
    def handle(self, task: Any, stop: StopFlag) -> Any: ...

    def close(self) -> None: ...


def _worker_main(
    make_worker: Callable[[], Worker],
    conn: Connection,
    stop: StopFlag,
    parent: int,
    inherited: Sequence[Connection],
) -> None:
    """A worker process: build the worker, handle tasks until told to close (None) or the
    parent is gone, close. Errors go back to the parent as ("error", exception, traceback).
    ``parent`` is the parent's pid; ``inherited`` the parent's ends of the pipes, which the fork
    copied into this process and which only the parent may hold (see :func:`_die_with_parent`).
    """
    for end in inherited:
        end.close()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set(signum)  # finish or drop the trial in hand; the parent then closes us
        if os.getppid() != parent:  # no parent to close us: the death signal, or one like it
            _parent_gone(stop)

    for s in STOP_SIGNALS:
        signal.signal(s, on_signal)
    _die_with_parent(parent, stop)
    worker: Worker | None = None
    try:
        worker = make_worker()
        conn.send(("ready", None))
        while True:
            try:
                task = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                _parent_gone(stop)
                break
            if task is None:
                break
            result = None if stop.is_set() else worker.handle(task, stop)
            try:
                conn.send(("done", result))
            except OSError:  # the parent is gone (EPIPE): nobody to take the rows
                _parent_gone(stop)
                break
    except BaseException as exc:  # the parent re-raises it
        _send_error(conn, exc)
    finally:
        if worker is not None:
            try:
                worker.close()
            except BaseException as exc:
                _send_error(conn, exc)
        conn.close()


def _die_with_parent(parent: int, stop: StopFlag) -> None:
    """On Linux: SIGTERM this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``, kept
    by the kernel for the life of the process; it fires when the parent's thread that forked
    ends, which :class:`WorkerPool`'s outlives its workers: it joins them before it returns).
    The parent may have died before the call: then ``parent`` is no longer our parent. Elsewhere
    EOF on the pipe alone tells a worker its parent is gone."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:
        _parent_gone(stop)


def _parent_gone(stop: StopFlag) -> None:
    """The parent died without closing this worker: stop (nothing more is handed out, the trial
    in hand is finished) and end the process within :data:`PARENT_GONE_EXIT_S` seconds of the
    first notice, closed or not (SIGALRM's default action ends it)."""
    stop.set(signal.SIGTERM)
    earlier = signal.alarm(PARENT_GONE_EXIT_S)
    if earlier:  # noticed before (the death signal, then EOF): that deadline holds
        signal.alarm(earlier)


def _send_error(conn: Connection, exc: BaseException) -> None:
    text = "".join(traceback.format_exception(exc))
    try:
        conn.send(("error", exc, text))
    except Exception:  # not picklable, or the parent is gone
        with contextlib.suppress(Exception):
            conn.send(("error", None, text))


@dataclass
class _Slot:
    process: Any
    conn: Connection
    in_flight: int = 0
    ready: bool = False
    open: bool = True  # False once it ended (closed, failed or died)
    idle: bool = False  # asked for a task and got none
    results: list[Any] = field(default_factory=list)


class WorkerPool:
    """``workers`` processes, each holding one ``make_worker()`` object (forked: the factory
    needs no pickling)."""

    def __init__(self, make_worker: Callable[[], Worker], workers: int, stop: StopFlag) -> None:
        if workers < 1:
            raise ValueError(f"workers {workers}: expected >= 1")
        self.stop = stop
        self.error: BaseException | None = None
        ctx = mp.get_context("fork")
        self._slots: list[_Slot] = []
        for k in range(workers):
            parent_end, child_end = ctx.Pipe()
            # the fork copies the parent's ends of every pipe so far into the worker, which
            # closes them: held by the parent alone, they tell a worker when the parent is gone
            ours = [slot.conn for slot in self._slots] + [parent_end]
            process = ctx.Process(
                target=_worker_main,
                args=(make_worker, child_end, stop, os.getpid(), ours),
                name=f"piflog-worker-{k}",
                daemon=True,
            )
            process.start()
            child_end.close()
            self._slots.append(_Slot(process, parent_end))

    def run(
        self,
        next_task: Callable[[int], Any | None],
        on_result: Callable[[int, Any], None],
    ) -> None:
        """Hand out ``next_task(worker)`` (None: nothing for that worker now) until no worker
        holds a task and none gets one; ``on_result(worker, result)`` in this process. Then
        close every worker. Returns early (after closing) when ``stop`` is set; raises a
        worker's error after the others closed."""
        try:
            self._loop(next_task, on_result)
        except BaseException:
            self._kill()
            raise
        self._close()
        if self.error is not None:
            raise self.error

    def _feed(self, k: int, next_task: Callable[[int], Any | None]) -> None:
        slot = self._slots[k]
        while slot.open and slot.ready and slot.in_flight < IN_FLIGHT and not self.stop.is_set():
            task = next_task(k)
            if task is None:
                slot.idle = True
                return
            slot.idle = False
            slot.conn.send(task)
            slot.in_flight += 1

    def _loop(
        self, next_task: Callable[[int], Any | None], on_result: Callable[[int, Any], None]
    ) -> None:
        while True:
            live = [s for s in self._slots if s.open]
            busy = [s for s in live if s.in_flight or not s.ready]
            if not busy:
                # every worker idle: ask again (a task may have come up), else done
                for k in range(len(self._slots)):
                    self._feed(k, next_task)
                if not any(s.in_flight for s in self._slots if s.open):
                    return
                continue
            for conn in wait([s.conn for s in busy], timeout=0.25):
                k = next(i for i, s in enumerate(self._slots) if s.conn is conn)
                self._receive(k, on_result)
                self._feed(k, next_task)
            if self.stop.is_set():  # finish what the workers hold, hand out nothing more
                continue
            for k, slot in enumerate(self._slots):
                if slot.idle and slot.open:
                    self._feed(k, next_task)

    def _receive(self, k: int, on_result: Callable[[int, Any], None]) -> None:
        slot = self._slots[k]
        try:
            message = slot.conn.recv()
        except (EOFError, OSError):
            slot.open = False
            slot.process.join(timeout=5)
            self._fail(
                RecordingError(
                    f"worker {k} ended unexpectedly (exit code {slot.process.exitcode}); "
                    "the trials it had finished are kept"
                )
            )
            return
        kind = message[0]
        if kind == "ready":
            slot.ready = True
        elif kind == "done":
            slot.in_flight -= 1
            if message[1] is not None:
                on_result(k, message[1])
        else:  # ("error", exception or None, traceback text)
            slot.open = False
            exc, text = message[1], message[2]
            if not isinstance(exc, PiflogError):
                exc = RecordingError(f"worker {k} failed:\n{text}")
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
        self.stop.set()  # the other workers stop after the trial in hand

    def _close(self) -> None:
        for slot in self._slots:
            if slot.open:
                with contextlib.suppress(OSError):
                    slot.conn.send(None)
        for k, slot in enumerate(self._slots):
            slot.process.join(timeout=CLOSE_TIMEOUT_S)
            if slot.process.is_alive():
                slot.process.kill()
                slot.process.join()
                self._fail(RecordingError(f"worker {k} did not close in {CLOSE_TIMEOUT_S:g} s"))
            # an error sent while closing (the shard could not be finished)
            while slot.open and slot.conn.poll():
                try:
                    message = slot.conn.recv()
                except (EOFError, OSError):
                    break
                if message[0] == "error":
                    exc = message[1]
                    self._fail(
                        exc
                        if isinstance(exc, PiflogError)
                        else RecordingError(f"worker {k} failed:\n{message[2]}")
                    )
            slot.conn.close()

    def _kill(self) -> None:
        for slot in self._slots:
            if slot.process.is_alive():
                slot.process.kill()
        for slot in self._slots:
            slot.process.join()
            slot.conn.close()
