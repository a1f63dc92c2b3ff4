"""``--backend ray``: the sweep's trials as Ray tasks on actors (extra ``piflog[ray]``).

Each actor is a :class:`~piflog.sim.sweep.SweepWorker`: it builds the scene once and writes its
own shard into the output folder (which must be on a filesystem every node sees). The trial
function, seeds, virtual clock and saved start state are the local backend's, so the same seed
gives the same trial table. Connects to the cluster in ``RAY_ADDRESS`` when set, else starts a
local Ray instance on 127.0.0.1 with one CPU per worker (and stops it afterwards).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from piflog.errors import InputError
from piflog.sim.trial import TrialSpec


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise InputError("--backend ray needs Ray: pip install 'piflog[ray]'") from None
    return ray


def run_on_ray(
    config: Any,
    todo: Sequence[TrialSpec],
    folder: Path | None,
    workers: int,
    first_shard: int,
    collect: Callable[[dict[str, Any]], None],
) -> None:
    from piflog.sim.sweep import batches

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
        actors = []
        for k in range(workers):
            shard = first_shard + k
            path = (
                None
                if folder is None or not config.record
                else str(folder / f"shard-{shard:03d}.mcap")
            )
            actors.append(actor_cls.remote(config, path, shard))
        pool = ray.util.ActorPool(actors)
        work = batches(config, todo, workers)
        for rows in pool.map_unordered(lambda actor, batch: actor.run_batch.remote(batch), work):
            for row in rows:
                collect(row)
        ray.get([a.close.remote() for a in actors])
    finally:
        if started:
            ray.shutdown()


class _Actor:
    def __init__(self, config: Any, path: str | None, shard: int) -> None:
        from piflog.sim.sweep import SweepWorker

        self.worker = SweepWorker(config, Path(path) if path else None, shard)

    def run_batch(self, specs: list[TrialSpec]) -> list[dict[str, Any]]:
        return self.worker.run_batch(specs)

    def close(self) -> None:
        self.worker.close()
