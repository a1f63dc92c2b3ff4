"""``--backend ray``: the sweep's trials as Ray tasks on actors (extra ``piflog[ray]``).

Each actor is a :class:`~piflog.sim.worker.SweepWorker`: it builds the scene once and writes its
shards into the output folder (which must be on a filesystem every node sees). The trial
function, seeds, virtual clock, saved start state and the scheduling of trials into shards are
the local backend's, so the same seed gives the same trial table. SIGINT / SIGTERM: no new task
goes out, the actors finish the ones they hold and close their shards. Connects to the
cluster in ``RAY_ADDRESS`` when set, else starts a local Ray instance on 127.0.0.1 with one CPU
per worker (and stops it afterwards).

A ``kill -9`` of the command (the driver) needs nothing of ours: Ray starts the local
instance's gcs_server and raylet with ``PR_SET_PDEATHSIG`` (SIGKILL), so they die with the
driver and the actors with the raylet, within seconds; Ray's two agents follow ~60 s later
(``tests/sim/test_pool.py``, ``docs/parts/sim.md``). On a cluster an actor dies with its
owner, the driver.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

from piflog.errors import InputError
from piflog.sim.pool import IN_FLIGHT, STOP_SIGNALS, StopFlag


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise InputError("the Ray backend needs Ray: pip install 'piflog[ray]'") from None
    return ray


def serve_on_ray(
    make_worker: Callable[[], Any],
    workers: int,
    next_task: Callable[[int], Any | None],
    on_result: Callable[[int, Any], None],
    stop: StopFlag,
) -> None:
    """:meth:`piflog.sim.pool.WorkerPool.run` on Ray actors, each holding the worker
    ``make_worker()`` builds (a picklable factory, e.g. a ``functools.partial`` of the worker
    class; the worker has ``handle(task)`` and ``close()``): ``next_task(actor)`` (None:
    nothing for it now) is handed out, each actor holding up to two tasks, and
    ``on_result(actor, rows)`` called here, until no actor holds a task and none gets one
    (a result may bring new tasks: every idle actor is asked again after each). Once ``stop``
    is set no task is sent, the ones out are awaited and every actor closes its shard."""
    ray = _import_ray()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = False
    ours = {s: signal.getsignal(s) for s in STOP_SIGNALS}  # catch_stop_signals' handlers
    if not ray.is_initialized():
        # Ray's own log (INFO "Started a local Ray instance", its workers' lines) stays off the
        # command's output: errors only, and nothing from the workers forwarded here
        quiet = {"log_to_driver": False, "logging_level": logging.ERROR}
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address, **quiet)
        else:
            # Ray's own processes join our process group, and a SIGTERM to the group (a service
            # manager stopping the command) ended them under the actors: started with SIGTERM
            # blocked (a mask is inherited), they outlive the stop until ray.shutdown()
            # (which then kills them: SIGTERM, then SIGKILL after 1 s). SIGINT Ray blocks itself.
            with _blocked(signal.SIGTERM):
                ray.init(
                    num_cpus=workers,
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    **quiet,
                )
            started = True
    if threading.current_thread() is threading.main_thread():
        for s, handler in ours.items():  # ray.init puts its own in place (SIGTERM: exit 1)
            if handler is not None:
                signal.signal(s, handler)
    try:
        actor_cls = ray.remote(num_cpus=1)(_Actor)
        actors = [actor_cls.remote(make_worker) for _ in range(workers)]
        pending: dict[Any, int] = {}  # task ref -> actor

        def feed(k: int) -> None:
            while not stop.is_set() and sum(1 for a in pending.values() if a == k) < IN_FLIGHT:
                task = next_task(k)
                if task is None:
                    return
                pending[actors[k].handle.remote(task)] = k

        for k in range(workers):
            feed(k)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.25)
            for ref in ready:
                on_result(pending.pop(ref), ray.get(ref))
            for k in range(workers):
                feed(k)
        ray.get([a.close.remote() for a in actors])
    finally:
        if started:
            ray.shutdown()


@contextlib.contextmanager
def _blocked(signum: int) -> Iterator[None]:
    """``signum`` blocked in this thread (and in the processes it starts) while inside."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signum})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class _Actor:
    """A sweep worker in a Ray worker process. A SIGTERM to the whole process group (a service
    manager stopping the command) reaches the actors too: until its shard is closed, an actor
    leaves it to the driver, which stops handing out work and closes every actor."""

    def __init__(self, make_worker: Callable[[], Any]) -> None:
        self._default_term = signal.signal(signal.SIGTERM, signal.SIG_IGN)
        self.worker = make_worker()

    def handle(self, task: Any) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = self.worker.handle(task)  # a worker is Any: say what it gives
        return rows

    def close(self) -> None:
        self.worker.close()
        signal.signal(signal.SIGTERM, self._default_term)  # Ray ends its workers with it
