"""``--backend ray``: the sweep's trials as Ray tasks on actors (extra ``piflog[ray]``).

Each actor is a :class:`~piflog.sim.sweep.SweepWorker`: it builds the scene once and writes its
shards into the output folder (which must be on a filesystem every node sees). The trial
function, seeds, virtual clock, saved start state and the scheduling of trials into shards are
the local backend's, so the same seed gives the same trial table. SIGINT / SIGTERM: no new task
goes out, the actors finish the ones they hold and close their shards. Connects to the
cluster in ``RAY_ADDRESS`` when set, else starts a local Ray instance on 127.0.0.1 with one CPU
per worker (and stops it afterwards).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from piflog.errors import InputError
from piflog.sim.pool import IN_FLIGHT, StopFlag
from piflog.sim.trial import TrialSpec


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise InputError("the Ray backend needs Ray: pip install 'piflog[ray]'") from None
    return ray


def run_on_ray(
    config: Any,
    todo: Sequence[TrialSpec],
    folder: Path | None,
    workers: int,
    first_shard: int,
    collect: Callable[[dict[str, Any]], None],
    stop: StopFlag,
) -> None:
    """The local backend's scheduling (:class:`~piflog.sim.sweep.ShardScheduler`) on actors:
    each actor holds up to two tasks; once ``stop`` is set no task is sent, the ones out are
    awaited and every actor closes its shard."""
    from piflog.sim.sweep import ShardScheduler, batch_size

    ray = _import_ray()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                _node_ip_address="127.0.0.1",
            )
            started = True
    try:
        actor_cls = ray.remote(num_cpus=1)(_Actor)
        out = None if folder is None or not config.record else str(folder)
        actors = [actor_cls.remote(config, out) for _ in range(workers)]
        scheduler = ShardScheduler(
            todo, workers, batch_size(config, len(todo), workers), first_shard
        )
        pending: dict[Any, int] = {}  # task ref -> actor

        def feed(k: int) -> None:
            while not stop.is_set() and sum(1 for a in pending.values() if a == k) < IN_FLIGHT:
                task = scheduler.next_task(k)
                if task is None:
                    return
                pending[actors[k].handle.remote(task)] = k

        for k in range(workers):
            feed(k)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.25)
            for ref in ready:
                k = pending.pop(ref)
                for row in ray.get(ref):
                    collect(row)
                feed(k)
        ray.get([a.close.remote() for a in actors])
    finally:
        if started:
            ray.shutdown()


class _Actor:
    def __init__(self, config: Any, out_dir: str | None) -> None:
        from piflog.sim.sweep import SweepWorker

        self.worker = SweepWorker(config, Path(out_dir) if out_dir else None)

    def handle(self, task: Any) -> list[dict[str, Any]]:
        return self.worker.handle(task)

    def close(self) -> None:
        self.worker.close()
