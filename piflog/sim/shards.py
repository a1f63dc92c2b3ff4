"""The shards of a simulated run (``shard-NNN.mcap``): their names, the ones in a folder, and
how a batch's trials are handed out so that every shard holds one unbroken run of slots
(:class:`ShardScheduler`).
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from piflog.sim.trial import TrialSpec

SHARD_PATTERN = re.compile(r"^shard-(\d+)\.mcap$")
ROUNDS_PATTERN = re.compile(r"^rounds-(\d+)\.mcap$")


def shard_name(shard: int) -> str:
    return f"shard-{shard:03d}.mcap"


@dataclass(frozen=True)
class ShardTask:
    """Trials for one worker, to record into ``shard``."""

    shard: int
    specs: list[TrialSpec]


@dataclass
class _Run:
    """Trials with consecutive indexes (slots), handed out from ``next`` up to ``end``."""

    specs: Sequence[TrialSpec]
    next: int
    end: int
    shard: int = -1
    batch: int = 0  # the planner's batch it belongs to

    @property
    def left(self) -> int:
        return self.end - self.next


class ShardScheduler:
    """Hands out trials so that, within a batch, every shard holds one unbroken run of slots.

    A batch's trials are cut where their indexes jump (a resume runs the gaps an earlier run
    left) and, until there is one run per worker, the longest run is halved. Each worker takes
    a run and goes through it task by task; a worker whose run is done takes the next run, or
    the second half of what is left of the longest one, into a new shard, which keeps every
    worker busy to the end while no two shards interleave in time. A worker's first run of a
    later batch (:meth:`add`) goes on in the shard it wrote last: its slots all come after.
    """

    def __init__(
        self, todo: Sequence[TrialSpec], workers: int, batch: int, first_shard: int = 0
    ) -> None:
        self.workers = workers
        self.batch = max(1, batch)
        self.next_shard = first_shard
        self.batches = -1
        self.waiting: deque[_Run] = deque()
        self.current: dict[int, _Run] = {}
        self.add(todo)

    def add(self, todo: Sequence[TrialSpec], batch: int | None = None) -> None:
        """Queue the next batch's trials (``batch``: trials a task, else as before)."""
        self.batches += 1
        if batch is not None:
            self.batch = max(1, batch)
        runs: list[_Run] = []
        for i, spec in enumerate(todo):
            if runs and spec.index == todo[i - 1].index + 1:
                runs[-1].end = i + 1
            else:
                runs.append(_Run(todo, i, i + 1, batch=self.batches))
        while runs and len(runs) < self.workers:
            longest = max(runs, key=lambda r: r.left)
            if longest.left < 2:
                break
            mid = longest.next + longest.left // 2
            runs.insert(runs.index(longest) + 1, _Run(todo, mid, longest.end, batch=self.batches))
            longest.end = mid
        self.waiting.extend(runs)

    def next_task(self, worker: int) -> ShardTask | None:
        run = self.current.get(worker)
        if run is None or run.left <= 0:
            previous = run
            run = self._take()
            if run is None:
                return None
            if previous is not None and previous.batch < run.batch:
                run.shard = previous.shard  # the worker's shard goes on: later slots only
            else:
                run.shard = self.next_shard
                self.next_shard += 1
            self.current[worker] = run
        specs = list(run.specs[run.next : min(run.next + self.batch, run.end)])
        run.next += len(specs)
        return ShardTask(run.shard, specs)

    def _take(self) -> _Run | None:
        if self.waiting:
            return self.waiting.popleft()
        busy = [r for r in self.current.values() if r.left > 0]
        if not busy:
            return None
        victim = max(busy, key=lambda r: r.left)
        if victim.left < 2 * self.batch:  # not worth a shard: its worker ends it soon
            return None
        mid = victim.next + victim.left // 2
        stolen = _Run(victim.specs, mid, victim.end, batch=victim.batch)
        victim.end = mid
        return stolen


def existing_shards(out_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for f in out_dir.iterdir() if (m := SHARD_PATTERN.match(f.name)))
