"""Incremental learning of the best parameter set (the paper's "incremental statistical
learning"; Sørensen et al. 2016): which trials to run next from everything seen so far, when
to stop, and a certified lower bound for the answer.

Numbers only (core + analysis below it): the learner takes a "run these trials" callable, so
the simulator's process pool or a synthetic landscape drive it alike. See
:mod:`piflog.learn.learner` (the API), :mod:`piflog.learn.posterior` (the kernel-pooled
posterior), :mod:`piflog.learn.bounds` (the certificate) and :mod:`piflog.learn.landscape`
(true landscapes and a runner for tests and benchmarks); docs/parts/learn.md.
"""

from piflog.learn.config import DEFAULT_BUDGET, LearnConfig
from piflog.learn.learner import Learner, learn
from piflog.learn.rounds import Round, TrialObservation, TrialRequest

__all__ = [
    "DEFAULT_BUDGET",
    "LearnConfig",
    "Learner",
    "Round",
    "TrialObservation",
    "TrialRequest",
    "learn",
]
