"""Learner variants that were measured and not taken, kept so that their figures can be re-made.

Each is a subclass of :class:`piflog.learn.learner.Learner` that changes one rule, reaching
into its private state where it must: measurements, not API. Run them with

    python tests/bench/bench_learn.py --grid tests --landscapes "logistic bump,two peaks,near tie" \
        --methods learn,learn-loo-bandwidth          # the tests' grid, 100 seeds, ~1 min
    python tests/bench/bench_learn_sim.py --seeds 160 --methods direct --outcomes FILE \
        --variant loo-bandwidth                      # the simulator, seeds 100-259

Their figures are in docs/parts/learn.md ("On the simulator itself").
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from piflog.learn.config import LearnConfig
from piflog.learn.learner import Learner
from piflog.learn.posterior import PRIOR_WIDTH, Pooling, Posterior, posterior
from piflog.model import Grid

#: The phi bandwidths (deg) the leave-one-out rule chooses from; x stays at 5 mm (narrower in
#: x let single lucky cells win, wider smeared the synthetic peaks).
LOO_PHI_DEG = (2.0, 3.0, 4.0, 6.0)


class LooBandwidthLearner(Learner):
    """The posterior's phi bandwidth chosen before each round, from :data:`LOO_PHI_DEG`, by
    the leave-one-out predictive log-likelihood of every trial so far: each trial predicted by
    its cell's posterior without it. Wide where the data are smooth (the simulator's plateau),
    narrow at sharp edges."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        hx = self.config.bandwidth[0]
        self._candidates = [
            (
                Pooling.for_axes(self._x, self._phi, (hx, hp)),
                Pooling.for_axes(self._x, self._phi, (PRIOR_WIDTH * hx, PRIOR_WIDTH * hp)),
            )
            for hp in LOO_PHI_DEG
        ]

    def posterior(self) -> Posterior:
        c = self._counts
        n, s = c.trials.astype(float), c.successes.astype(float)
        tried = n > 0
        best: tuple[float, Posterior] | None = None
        for pooling, prior in self._candidates:
            post = posterior(pooling, c.trials, c.successes, c.force_sum, c.force_trials, prior)
            a, b = post.alpha[tried], post.beta[tried]
            # one own success (failure) left out: (a - 1) / (a + b - 1) ((b - 1) / ...)
            hit = np.clip((a - 1) / (a + b - 1), 1e-9, 1)
            miss = np.clip((b - 1) / (a + b - 1), 1e-9, 1)
            score = float(np.sum(s[tried] * np.log(hit) + (n[tried] - s[tried]) * np.log(miss)))
            if best is None or score > best[0] + 1e-9:
                best = (score, post)
        assert best is not None
        return best[1]


class TieEvidenceBothWaysLearner(Learner):
    """The leader's tie rule with the evidence bar set by the most-tried cell within the
    margin, not by the highest mean: a cell at the top of the posterior with 8 trials of its
    own no longer wins on force over a 105/107 one 0.003 below it (seed 166)."""

    def _decide(
        self, values: np.ndarray, rank: np.ndarray, own: np.ndarray | None = None
    ) -> np.ndarray:
        share = self.config.tie_evidence
        if own is None or share is None:
            return super()._decide(values, rank, own)
        top = values.max(axis=-1, keepdims=True)
        tied = values >= top - self.config.tie_margin
        most = np.where(tied, own, -1).max(axis=-1, keepdims=True)
        tied &= own >= share * most
        return np.asarray(np.where(tied, rank, self.size).argmin(axis=-1))


class NoRaceLearner(Learner):
    """The learner before the endgame race (``race_share`` None), for the benchmarks that take
    no ``--learn-config`` (bench_learn.py)."""

    def __init__(self, grid: Grid, *, seed: int, config: LearnConfig | None = None) -> None:
        config = replace(config if config is not None else LearnConfig(), race_share=None)
        super().__init__(grid, seed=seed, config=config)


class CellRaceLearner(Learner):
    """The endgame race (the learner's module docstring) between the leader's cell and the
    rival's, not their regions: every race slot goes to one of the two cells, alternately. On
    the simulator it certified higher bounds (median 0.785 against the region race's 0.702) but
    on the tests' synthetic near tie it locked onto whichever cell of a peak led when the race
    began (95th percentile 0.058 against 0.030)."""

    def _race_region(self, cell: int) -> np.ndarray:
        region = np.zeros(self.size, dtype=bool)  # the cell alone: every draw's best is it
        region[cell] = True
        return region


VARIANTS: dict[str, type[Learner]] = {
    "loo-bandwidth": LooBandwidthLearner,
    "tie-evidence-both-ways": TieEvidenceBothWaysLearner,
    "cell-race": CellRaceLearner,
    "no-race": NoRaceLearner,
}
