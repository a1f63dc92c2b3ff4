"""The standard baselines of best-arm identification, as learners, for the benchmarks.

Each is a :class:`piflog.learn.learner.Learner` with one rule changed: where the exploring
trials go. Everything else is the learner's own (the initial design, the kernel-pooled
posterior and its decision rule for the pick, the verification phase and its certificate),
so a difference in the figures is the allocation's alone:

- ``uniform``: the exploring budget spread evenly, each round's trials on the least-tried
  cells (ties in a fixed shuffled order of the session seed): the uniform design;
- ``halving``: sequential halving (Karnin, Koren & Somekh 2013; the fixed-budget cousin of
  Audibert & Bubeck's successive rejects): the exploring budget cut into ceil(log2 K) equal
  phases; within a phase the trials go evenly to the surviving cells (least-tried first);
  after it, the half with the lower posterior means is dropped. With 585 cells and a few
  hundred trials a phase cannot try every survivor once, which is why such rules are poor
  at this scale without pooling; the halving here ranks by the pooled posterior, the
  kindest reading.

Both run without the endgame race (a rule of the learner's own acquisition).

    python tests/bench/bench_learn_sim.py --seeds 100 --methods direct,uniform,halving \
        --outcomes FILE
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from piflog.learn.learner import Learner
from piflog.learn.posterior import Posterior


class _Baseline(Learner):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.config = replace(self.config, race_share=None)
        self._order = np.random.default_rng([self.seed, 7]).permutation(self.size)

    def _least_tried(self, cells: np.ndarray, slots: int) -> list[tuple[int, str]]:
        """``slots`` trials over ``cells``, evenly: least-tried first, then the fixed order."""
        own = self._counts.trials.ravel().copy()
        place = np.empty(self.size, dtype=int)
        place[self._order] = np.arange(self.size)
        out = []
        for _ in range(slots):
            pick = int(cells[np.lexsort((place[cells], own[cells]))[0]])
            own[pick] += 1
            out.append((pick, self.reason))
        return out

    reason = "baseline"


class UniformLearner(_Baseline):
    reason = "uniform design"

    def _acquire(
        self, post: Posterior, rank: np.ndarray, leader: int | None, rng: Any, slots: int,
        rival: int | None = None,
    ) -> list[tuple[int, str]]:  # fmt: skip
        return self._least_tried(np.arange(self.size), slots)


class HalvingLearner(_Baseline):
    reason = "sequential halving"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._survivors = np.arange(self.size)
        self._phases = max(1, math.ceil(math.log2(self.size)))
        self._phase = 0

    def _acquire(
        self, post: Posterior, rank: np.ndarray, leader: int | None, rng: Any, slots: int,
        rival: int | None = None,
    ) -> list[tuple[int, str]]:  # fmt: skip
        start = self.records[0]["chosen"] if self.records else []
        first = len(start)  # the initial design's trials: phase 0 begins after them
        per_phase = max(1, (self.config.explore_budget - first) // self._phases)
        phase = min(self._phases - 1, (self.trials_used - first) // per_phase)
        while self._phase < phase and self._survivors.size > 1:
            mean = post.mean.ravel()[self._survivors]
            keep = self._survivors[np.argsort(-mean, kind="stable")]
            self._survivors = np.sort(keep[: math.ceil(keep.size / 2)])
            self._phase += 1
        return self._least_tried(self._survivors, slots)


BASELINES: dict[str, type[Learner]] = {"uniform": UniformLearner, "halving": HalvingLearner}
