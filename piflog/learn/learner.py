"""The incremental learner: which trials to run next, when to stop, and the certified answer.

::

    learner = Learner(Grid.paper(), seed=1)
    while (plan := learner.propose()).requests:       # one round: a batch of trial requests
        learner.update(run(plan.requests))            # any order, in one call or several
        write_round(plan.record)                      # the round's decision, a plain dict
    write_json(learner.result())                      # learn.json

``run`` is any callable that runs trials and returns :class:`TrialObservation` rows (the
simulator's process pool, or a synthetic landscape in tests). A round's decision depends only
on (seed, round number) and the outcomes of the earlier rounds, never on the order results
come back in or on how many workers ran them, so a run can be rebuilt from its recorded trials:
:meth:`Learner.replay` re-derives every round from (grid, seed, config) and the recorded
outcomes and stops at the first round with trials still missing (a run killed mid-round);
:meth:`Learner.missing` lists them.

Rounds. Round 0 is the initial design: one trial on each cell of a sub-grid of about
``initial_share`` of the budget (every 2nd x and 3rd phi on the paper grid: 105 cells). Every
later round draws ``round_size`` trials from the kernel-pooled posterior
(:mod:`piflog.learn.posterior`) by the acquisition rule, top-two Thompson sampling by default
(chosen by measuring against LUCB and elimination: docs/parts/learn.md). Per trial k of a
round: draw every cell's success probability from the posterior, and the draw's best cell is
the "leader of a posterior sample"; with probability 1/2 that cell is tried, else the
"top-two challenger": the best cell of the round's next draw (cyclically) whose best cell
differs. It spends trials where the decision is still open: on the cells that may be best and
on their strongest rivals. Cells with under :data:`PRUNE` posterior probability of beating the
leader's 1 % quantile are left out of the draws (they would almost never win one).

The endgame race: the last ``race_share`` of the exploring budget (default 0.3) is a head-to-head
between the leader's region and its rival's. The rival is the best cell (by the decision rule,
among tried cells) more than :data:`RACE_FAR` kernel widths from the leader; a region is a
cell and its 8 grid neighbours. Each slot of such a round takes the best cell of its own
posterior draw, within the leader's region on even slots and the rival's on odd ones. Top-two
sampling alone spends most challenger slots on the leader's own neighbours, which all lie
within a few points of it; the decision that costs regret is between regions (on the
simulator the plateau at phi < 0 against the ridge at phi > 0), and the race spends on that.
When the posterior rules the rival out (under :data:`RACE_RIVAL_CHANCE` probability of
beating the leader's mean) the round is plain top-two sampling. Measured: docs/parts/learn.md.

The control variate (:mod:`piflog.learn.control`): when every trial carries the pose
perturbation it ran under (the simulator's always do), the posterior is built on counts
corrected by those perturbations: a logistic model of success given the cell and the
perturbation, fitted to every trial so far, takes out the part of each cell's count that the
luck of its drawn noise explains (about half of its variance on the default simulator).
A trial's perturbation is drawn independently of all the learner saw before choosing it,
so the correction adds no bias beyond a small one from fitting the model to the same trials.
It sharpens the decision only: the certificate is on raw counts.

The decision rule, everywhere (the leader, each posterior draw): the highest success
probability (for the leader: the posterior mean, among cells with trials of their own); cells
within ``tie_margin`` (default 0.02) of it are tied, and among tied cells the one with the
lowest pooled mean force wins (the paper's second criterion); equal forces fall to the first
cell in x-major order. For the leader a tie is a claim of equal success, so it needs
comparable evidence: a cell ties with the best only if it has at least ``tie_evidence``
(default 3/4) of the best cell's own trials. Without that, a thinly tried cell whose pooled
mean sat just inside the margin won on a newton of force (on the simulator a 12/14 cell beat a
37/37 one).

Select, then verify (``verify_share``, default 0.3 of the budget). The rounds above explore
until the exploring share of the budget is spent, or earlier once the pick is clear (no
rival's model-based upper bound reaches the leader's bound over every cell, the
``separated`` rule below). Then the leader is the pick, and every later round runs fresh
trials at the pick only. The certificate comes from those fresh trials alone, at the full
level: the choice was made before them, so no split over the cells is needed, and the
winner's luck in exploring (on a plateau of near-ties the winner is its luckiest cell) does
not reach it. The bound is the stop rule's (:mod:`piflog.analysis.verify`): an anytime-valid
one-sided confidence sequence, so the run may stop on ``target`` after any round and a
resume is exact; its lower end's prior is centred on the pick's exploring estimate (made
before the fresh trials, so allowed). If the fresh trials refute the pick (its upper bound
below ``target``, or below the runner-up's model-based lower estimate; the runner-up is the
best tried cell far from the pick, the race's rival), the record says so and the rest of the
budget verifies the runner-up.

Stopping, checked before each round after the initial design:

- ``target``: the certificate (the verification's lower bound; without verification the
  leader's bound over every cell) reaches ``target``;
- ``refuted``: verification refuted the pick against ``target`` and no runner-up is left;
- ``separated`` (without verification only; with it, the end of exploring): no rival's upper
  bound exceeds the leader's certified lower bound by more than ``epsilon`` (default 0.02).
  The rivals' upper bounds are model-based, not certified: the (1 - (1 - confidence) / K)
  quantile of each cell's kernel-pooled posterior (K cells); certified ones from raw counts
  are 1 for every untried cell and would never separate. The record counts the rivals above
  the line (``separation.rivals_above``);
- ``budget``: ``budget`` trials were run (default 731, a quarter of the paper's 2925).

Without verification (``verify_share`` None: recordings made before it) the certificate is
the leader's own raw counts in Robbins' beta-binomial mixture confidence sequence at level
(1 - confidence) / K (:mod:`piflog.learn.bounds`): valid for a leader selected among all K
cells, and paid for twice, by the split and by the leader's few own trials.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.special import betainc, betaincinv

from piflog.analysis import verify
from piflog.analysis.kde import one_blas_thread
from piflog.errors import InputError
from piflog.learn.bounds import BOUND, certified_bounds
from piflog.learn.control import Corrected, corrected_counts, perturbation_vector
from piflog.learn.posterior import BANDWIDTH, PRIOR_WIDTH, Pooling, Posterior, posterior
from piflog.model import ActionParams, Grid, Perturbation

StopReason = Literal["target", "separated", "budget", "refuted"]
Phase = Literal["explore", "verify"]
ACQUISITIONS = ("ttts", "lucb", "elimination")

#: A quarter of the paper's 13 x 45 x 5 = 2925 trials.
DEFAULT_BUDGET = 731

#: Posterior draws of a Thompson round, per trial: the trial's own draw picks that sample's
#: leader; the challenger is the best cell of the next draw (in a cycle over all of the
#: round's draws) whose best cell differs.
THOMPSON_DRAWS = 3

#: A cell whose posterior probability of exceeding the leader's 1 % quantile (less the tie
#: margin) is under PRUNE is not drawn in a Thompson round: it would be a draw's best in fewer
#: than ~PRUNE of the draws (a speed-up: drawing all 585 cells cost more than the rest).
PRUNE = 1e-3

#: The endgame race's rival lies more than this many kernel widths from the leader (outside
#: the leader's pooling: its kernel weight there is under exp(-4.5) = 0.011).
RACE_FAR = 3.0
#: A rival whose posterior probability of beating the leader's pooled mean is under this is
#: ruled out: no race.
RACE_RIVAL_CHANCE = 0.01
#: Exploring goes on past its share of the budget (up to ``verify_min_share`` left) while the
#: best far rival still has at least this posterior probability of beating the leader's mean:
#: the pick is not clear yet, and a wrong region costs more than a looser certificate.
#: (Measured against a margin of epsilon, which lets near-ties end exploring sooner: on the
#: tests' grid the near tie's 95th-percentile regret went from 0.047 to 0.058.)
UNCLEAR_CHANCE = 0.05


@dataclass(frozen=True)
class TrialRequest:
    """Run set ``params`` once more: ``rep`` = the set's trials so far + 1 (so the noise seed
    ``trial_seed(session seed, params, rep)`` is a sweep's), chosen in ``round`` for ``reason``."""

    params: ActionParams
    rep: int
    round: int
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "x_mm": self.params.x_mm,
            "phi_deg": self.params.phi_deg,
            "rep": self.rep,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class TrialObservation:
    """What came back from one trial: its set, repetition, verdict, highest bottle-crate
    contact force (the trial table's ``max_contact_force_n``; None when not recorded) and the
    pose perturbation it ran under (None when unknown: then no control variate)."""

    params: ActionParams
    rep: int
    success: bool
    contact_force_n: float | None = None
    perturbation: Perturbation | None = None


@dataclass(frozen=True)
class LearnConfig:
    """Settings of a learning run (all but ``target`` have defaults the acceptance run uses).

    ``budget``: trials at most; ``target``: stop once the leader's certified lower bound
    reaches it (None: never); ``confidence``: of the certificate; ``epsilon``: the separation
    rule's slack; ``round_size``: trials per round after the initial design (fixed, so that the
    decisions do not depend on the number of workers); ``initial_share``: of the budget spent on
    the initial sub-grid; ``bandwidth``: the posterior's kernel (mm, deg);
    ``tie_margin``: success probabilities this close are tied (then force decides);
    ``tie_evidence``: for the leader, a cell within ``tie_margin`` is tied only if it has at
    least this share of the best cell's own trials (None: any, the rule of recordings made
    before this setting existed);
    ``acquisition``: ``ttts`` (top-two Thompson sampling), ``lucb`` or ``elimination``;
    ``race_share``: the last share of the budget spent on the endgame race (module
    docstring; ``ttts`` only; None: no race, the rule of recordings made before it existed);
    ``control_variate``: correct the decision's counts by the trials' perturbations
    (:mod:`piflog.learn.control`; only when every trial carries one; False is the rule of
    recordings made before it existed); ``rivals``: how many rivals a round record lists;
    ``verify_share``: the share of the budget kept for verification, fresh trials at the
    chosen set whose certificate needs no split over the cells (module docstring; None: no
    verification, the certificate from the leader's exploring counts over every cell, the
    rule of recordings made before it existed); ``verify_min_share``: while the pick is not
    clear (the best far rival has :data:`UNCLEAR_CHANCE` of beating it) exploring goes on
    until only this share of the budget is left."""

    budget: int = DEFAULT_BUDGET
    target: float | None = None
    confidence: float = 0.95
    epsilon: float = 0.02
    round_size: int = 16
    initial_share: float = 0.15
    bandwidth: tuple[float, float] = BANDWIDTH
    tie_margin: float = 0.02
    tie_evidence: float | None = 0.75
    acquisition: str = "ttts"
    race_share: float | None = 0.3
    control_variate: bool = True
    rivals: int = 5
    verify_share: float | None = 0.3
    verify_min_share: float = 0.25

    def __post_init__(self) -> None:
        if not isinstance(self.budget, int) or self.budget < 1:
            raise InputError(f"budget {self.budget}: expected a whole number of trials >= 1")
        if self.target is not None and not 0 < self.target < 1:
            raise InputError(
                f"target {self.target}: expected a success probability strictly between 0 and 1"
            )
        if not 0 < self.confidence < 1:
            raise InputError(
                f"confidence {self.confidence}: expected a probability strictly between 0 and 1"
            )
        if not 0 <= self.epsilon < 1:
            raise InputError(f"epsilon {self.epsilon}: expected 0 <= epsilon < 1")
        if not isinstance(self.round_size, int) or self.round_size < 1:
            raise InputError(f"round size {self.round_size}: expected a whole number >= 1")
        if not 0 < self.initial_share <= 1:
            raise InputError(f"initial share {self.initial_share}: expected 0 < share <= 1")
        if self.tie_evidence is not None and not 0 <= self.tie_evidence <= 1:
            raise InputError(
                f"tie evidence {self.tie_evidence}: expected a share of trials from 0 to 1"
            )
        if self.race_share is not None and not 0 <= self.race_share <= 1:
            raise InputError(f"race share {self.race_share}: expected a share of the budget, 0..1")
        if self.verify_share is not None and not 0 < self.verify_share < 1:
            raise InputError(
                f"verify share {self.verify_share}: expected a share of the budget, 0 < s < 1"
            )
        if self.verify_share is not None and not 0 < self.verify_min_share <= self.verify_share:
            raise InputError(
                f"verify min share {self.verify_min_share}: expected 0 < it <= the verify "
                f"share {self.verify_share}"
            )
        if len(self.bandwidth) != 2 or min(self.bandwidth) <= 0:
            raise InputError(f"bandwidth {self.bandwidth}: expected (mm, deg), both > 0")
        if self.acquisition not in ACQUISITIONS:
            raise InputError(
                f"acquisition {self.acquisition!r}: expected one of {', '.join(ACQUISITIONS)}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "budget": self.budget,
            "target": self.target,
            "confidence": self.confidence,
            "epsilon": self.epsilon,
            "round_size": self.round_size,
            "initial_share": self.initial_share,
            "bandwidth": list(self.bandwidth),
            "tie_margin": self.tie_margin,
            "tie_evidence": self.tie_evidence,
            "acquisition": self.acquisition,
            "race_share": self.race_share,
            "control_variate": self.control_variate,
            "rivals": self.rivals,
            "verify_share": self.verify_share,
            "verify_min_share": self.verify_min_share,
        }

    @property
    def explore_budget(self) -> int:
        """The trials of the exploring phase: all of the budget without verification, else
        the budget less its verification share (at least one trial each)."""
        if self.verify_share is None:
            return self.budget
        return max(1, min(self.budget - 1, round((1 - self.verify_share) * self.budget)))

    @property
    def explore_limit(self) -> int:
        """The most trials exploring may take while the pick is not clear."""
        if self.verify_share is None:
            return self.budget
        share = self.verify_min_share
        return max(self.explore_budget, min(self.budget - 1, round((1 - share) * self.budget)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearnConfig:
        """The settings :meth:`to_dict` wrote (a learning session's record)."""
        values = dict(data)
        values.setdefault("tie_evidence", None)  # recorded before it existed: the old rule
        values.setdefault("race_share", None)  # likewise: no endgame race
        values.setdefault("control_variate", False)  # likewise: raw counts
        values.setdefault("verify_share", None)  # likewise: no verification phase
        if "bandwidth" in values:
            values["bandwidth"] = tuple(values["bandwidth"])
        return cls(**values)


@dataclass(frozen=True)
class Round:
    """One round's decision: its number (0 = the initial design), the trials to run (empty
    once the learner stops), the plain record of the decision (schema
    ``schemas/LearnRound.json``), and the stop reason when it stopped."""

    number: int
    requests: tuple[TrialRequest, ...]
    record: dict[str, Any]
    stop: StopReason | None = None


def initial_design(grid: Grid, cells: int) -> list[tuple[int, int]]:
    """(x index, phi index) of a centred sub-grid of at most ``cells`` cells (at least one):
    every s_x-th x and s_p-th phi, the largest such sub-grid, ties broken towards equal spacing
    in box fractions, then towards the lower stride in x."""
    nx, npf = grid.shape
    best: tuple[int, float, int, int] | None = None
    for sx in range(1, nx + 1):
        for sp in range(1, npf + 1):
            count = math.ceil(nx / sx) * math.ceil(npf / sp)
            if count > max(cells, 1):
                continue
            balance = abs(math.log((sx / max(nx - 1, 1) + 1e-9) / (sp / max(npf - 1, 1) + 1e-9)))
            key = (count, -balance, -sx, -sp)
            if best is None or key > best:
                best = key
                stride = (sx, sp)
    sx, sp = stride
    xs = range(((nx - 1) % sx) // 2, nx, sx)
    ps = range(((npf - 1) % sp) // 2, npf, sp)
    return [(a, b) for a in xs for b in ps]


@dataclass
class _Verification:
    """The verification phase's state: the chosen cell, its exploring counts when chosen,
    the certificate's priors (centred on its exploring estimate, made before the fresh
    trials), the runner-up (the best far rival) with its model-based lower estimate, the
    fresh outcomes in order, and the picks verification refuted before this one."""

    cell: int
    selection: dict[str, Any]
    priors: verify.StopPriors
    runner_up: int | None
    runner_up_entry: dict[str, Any] | None
    outcomes: list[bool] = field(default_factory=list)
    refuted: list[dict[str, Any]] = field(default_factory=list)
    _memo: tuple[int, float, float] = (0, 0.0, 1.0)  # (trials, running lower, running upper)

    def bounds(self, confidence: float) -> tuple[float, float]:
        """The certificate's running (lower, upper) after the fresh trials so far (each
        round extends the memo by its own trials' bounds only)."""
        done, low, up = self._memo
        n = len(self.outcomes)
        if n > done:
            s = np.cumsum(self.outcomes)[done:]
            k = np.arange(done + 1, n + 1)
            alpha = 1 - confidence
            low = max(low, float(verify.lower_bound(s, k, alpha, self.priors.lower).max()))
            up = min(up, float(verify.upper_bound(s, k, alpha, self.priors.upper).min()))
            self._memo = (n, low, up)
        return low, up


@dataclass
class _Counts:
    trials: np.ndarray
    successes: np.ndarray
    force_sum: np.ndarray
    force_trials: np.ndarray


class Learner:
    """The learner for one grid, seed and config (module docstring). Not thread-safe."""

    def __init__(self, grid: Grid, *, seed: int, config: LearnConfig | None = None) -> None:
        if len(grid) < 1:
            raise InputError("grid: expected at least one cell")
        self.grid = grid
        self.seed = int(seed)
        self.config = config if config is not None else LearnConfig()
        self.shape = grid.shape
        self.size = len(grid)
        self._x = np.asarray(grid.x_mm, dtype=float)
        self._phi = np.asarray(grid.phi_deg, dtype=float)
        self._pooling = Pooling.for_axes(self._x, self._phi, self.config.bandwidth)
        wide = tuple(PRIOR_WIDTH * h for h in self.config.bandwidth)
        self._prior_pooling = Pooling.for_axes(self._x, self._phi, (wide[0], wide[1]))
        z = np.zeros(self.shape)
        self._counts = _Counts(z.astype(int), z.astype(int), z.copy(), z.astype(int))
        # every trial in the order applied, for the control variate (None: one came without
        # a perturbation, so the run has none)
        self._trials: list[tuple[int, np.ndarray, bool]] | None = []
        self._corrected: tuple[int, Corrected | None] | None = None  # (trials, counts) memo
        cx, cp = np.meshgrid(self._x, self._phi, indexing="ij")
        self._cell_x, self._cell_phi = cx.ravel(), cp.ravel()
        self.records: list[dict[str, Any]] = []
        self._pending: Round | None = None
        self._received: dict[tuple[int, int], TrialObservation] = {}
        self._final: Round | None = None
        self._verification: _Verification | None = None
        self.rounds = 0  # rounds whose trials are all in

    # ----------------------------------------------------------------- bookkeeping

    def cell_of(self, params: ActionParams) -> int:
        """The flat (x-major) index of a set of the grid."""
        cell = self.grid.cell(params)
        if cell is None:
            raise InputError(f"trial {params}: not a cell of the learner's grid")
        return cell[0] * self.shape[1] + cell[1]

    def params(self, flat: int) -> ActionParams:
        a, b = divmod(int(flat), self.shape[1])
        return ActionParams(float(self._x[a]), float(self._phi[b]))

    @property
    def trials_used(self) -> int:
        return int(self._counts.trials.sum())

    @property
    def stopped(self) -> StopReason | None:
        return None if self._final is None else self._final.stop

    @property
    def done(self) -> bool:
        return self._final is not None

    @property
    def pending(self) -> Round | None:
        """The round whose trials are not all in yet (None between rounds)."""
        return self._pending

    def missing(self) -> list[TrialRequest]:
        """The pending round's requests without a result yet."""
        if self._pending is None:
            return []
        return [
            r
            for r in self._pending.requests
            if (self.cell_of(r.params), r.rep) not in self._received
        ]

    # ----------------------------------------------------------------- the decision

    def posterior(self) -> Posterior:
        """The posterior over the grid from every trial so far (model-based: the learner's
        view, not a certificate), on the counts corrected by the control variate when it
        applies (:meth:`corrected`)."""
        c = self._counts
        trials, successes = c.trials, c.successes
        fixed = self.corrected()
        if fixed is not None:
            trials = fixed.trials.reshape(self.shape)
            successes = fixed.successes.reshape(self.shape)
        return posterior(
            self._pooling, trials, successes, c.force_sum, c.force_trials, self._prior_pooling
        )

    def corrected(self) -> Corrected | None:
        """The control variate's corrected counts (:mod:`piflog.learn.control`), None when
        it is off, a trial came without its perturbation, or there are too few trials."""
        if not self.config.control_variate or not self._trials:
            return None
        used = len(self._trials)
        if self._corrected is None or self._corrected[0] != used:
            cells = np.array([t[0] for t in self._trials])
            vectors = np.array([t[1] for t in self._trials])
            outcomes = np.array([t[2] for t in self._trials], dtype=float)
            fixed = corrected_counts(cells, vectors, outcomes, self._cell_x, self._cell_phi)
            self._corrected = (used, fixed)
        return self._corrected[1]

    def _force_rank(self, post: Posterior) -> np.ndarray:
        """Each cell's rank by pooled mean force (no force: last), ties by cell index."""
        force = np.nan_to_num(post.mean_force_n.ravel(), nan=np.inf)
        order = np.lexsort((np.arange(self.size), force))
        rank = np.empty(self.size, dtype=int)
        rank[order] = np.arange(self.size)
        return rank

    def _decide(
        self, values: np.ndarray, rank: np.ndarray, own: np.ndarray | None = None
    ) -> np.ndarray:
        """The decision rule on rows of per-cell success values (-inf: not eligible): the
        lowest force rank among the cells within ``tie_margin`` of the row's best. With
        ``own`` (each cell's own trials: the leader's rule) a cell ties with the row's best
        (its first highest) only with ``tie_evidence`` of that cell's own trials as well."""
        top = values.max(axis=-1, keepdims=True)
        tied = values >= top - self.config.tie_margin
        share = self.config.tie_evidence
        if own is not None and share is not None:
            best = values.argmax(axis=-1)
            tied &= own >= share * own[best][:, None]
            tied[np.arange(best.size), best] = True
        return np.asarray(np.where(tied, rank, self.size).argmin(axis=-1))

    def propose(self) -> Round:
        """The current round: the pending one if its trials are not all in, else the next
        decision (the final, empty round once stopped). Idempotent between updates."""
        if self._pending is not None:
            return self._pending
        if self._final is not None:
            return self._final
        with one_blas_thread():  # the pooling's small products: threads only contend
            plan = self._decide_round()
        self.records.append(plan.record)
        if plan.stop is None:
            self._pending = plan
        else:
            self._final = plan
        return plan

    def _decide_round(self) -> Round:
        number = self.rounds
        cfg = self.config
        post = self.posterior()
        rank = self._force_rank(post)
        mean = post.mean.ravel()
        counts = self._counts
        own = counts.trials.ravel()
        tested = own > 0
        alpha_k = (1 - cfg.confidence) / self.size

        leader: int | None = None
        if tested.any():
            leader = int(self._decide(np.where(tested, mean, -np.inf)[None, :], rank, own)[0])
        others = np.delete(np.arange(self.size), leader) if leader is not None else np.arange(0)
        rivals = others[np.argsort(-mean[others], kind="stable")[: cfg.rivals]]
        shown = np.concatenate([[leader], rivals]).astype(int) if leader is not None else rivals
        lows, ups = certified_bounds(
            counts.successes.ravel()[shown], own[shown], cfg.confidence, self.size
        )
        a, b = post.alpha.ravel(), post.beta.ravel()
        upper_q = betaincinv(a[shown], b[shown], 1 - alpha_k)  # posterior upper, model-based
        bounds = {
            int(c): (float(lo), float(up), float(q))
            for c, lo, up, q in zip(shown, lows, ups, upper_q, strict=True)
        }
        separation: dict[str, Any] | None = None
        lower: float | None = None
        if leader is not None:
            lower = bounds[leader][0]
            line = lower + cfg.epsilon
            # a rival's posterior upper bound exceeds the line <=> P(p > line) > alpha / K
            tail = 1 - betainc(a[others], b[others], min(line, 1.0)) if line < 1 else 0 * others
            separation = {"line": line, "rivals_above": int((tail > alpha_k).sum())}

        stop: StopReason | None = None
        used = self.trials_used
        explored = number > 0 and separation is not None and lower is not None
        if cfg.verify_share is None:
            if explored and cfg.target is not None and lower is not None and lower >= cfg.target:
                stop = "target"
            elif explored and separation is not None and separation["rivals_above"] == 0:
                stop = "separated"
        elif self._verification is None and explored and leader is not None:
            clear = separation is not None and separation["rivals_above"] == 0
            late = used >= cfg.explore_budget
            if late and used < cfg.explore_limit:
                late = self._rival_chance(post, rank, leader) < UNCLEAR_CHANCE
            if clear or late:
                self._verification = self._start_verification(post, rank, leader)
        if self._verification is not None:
            stop = self._verify_step(post)
        if stop is None and used >= cfg.budget:
            stop = "budget"

        requests: list[TrialRequest] = []
        rival = None
        if stop is None and number > 0 and cfg.acquisition == "ttts":
            rival = self._race_rival(post, rank, leader)
        if stop is None and self._verification is not None:
            rival = None
            cell = self._verification.cell
            for k in range(min(cfg.round_size, cfg.budget - used)):
                requests.append(
                    TrialRequest(self.params(cell), int(own[cell]) + k + 1, number, "verification")
                )
        elif stop is None:
            room = cfg.explore_limit - used  # exploring ends by its limit
            if number == 0:
                wanted = initial_design(self.grid, max(1, round(cfg.initial_share * cfg.budget)))
                chosen = [(ix * self.shape[1] + ip, "initial design") for ix, ip in wanted]
            else:
                rng = np.random.default_rng([self.seed, number])
                chosen = self._acquire(post, rank, leader, rng, min(cfg.round_size, room), rival)
            seen: dict[int, int] = {}
            for flat, reason in chosen[:room]:
                seen[flat] = seen.get(flat, 0) + 1
                requests.append(
                    TrialRequest(self.params(flat), int(own[flat]) + seen[flat], number, reason)
                )
        record = self._record(
            number, post, leader, rivals, bounds, separation, requests, stop, rival
        )
        return Round(number, tuple(requests), record, stop)

    def _start_verification(self, post: Posterior, rank: np.ndarray, leader: int) -> _Verification:
        """The choice is made: the leader, its exploring counts, and the runner-up."""
        selection = self._selection(leader, post)
        runner = self._far_rival(post, rank, leader)
        entry = None
        if runner is not None:
            a, b = post.alpha.ravel()[runner], post.beta.ravel()[runner]
            lower = float(betaincinv(a, b, 1 - self.config.confidence))
            entry = {**self._cell_counts(runner, post), "lower_estimate": lower}
        priors = verify.StopPriors.around(selection["estimate"])
        return _Verification(leader, selection, priors, runner, entry)

    def _verify_step(self, post: Posterior) -> StopReason | None:
        """The certificate after the fresh trials so far: stop on the target, or refute the
        pick (its upper bound below the target or the runner-up's lower estimate) and move
        the rest of the budget to the runner-up; with no runner-up left a pick refuted by
        the target stops the run."""
        v = self._verification
        assert v is not None
        cfg = self.config
        lower, upper = v.bounds(cfg.confidence)
        if cfg.target is not None and lower >= cfg.target:
            return "target"
        against = None
        if cfg.target is not None and upper < cfg.target:
            against = "target"
        elif v.runner_up_entry is not None and upper < v.runner_up_entry["lower_estimate"]:
            against = "runner-up"
        if against is None:
            return None
        refuted = {
            **self._certificate_counts(v),
            "lower_bound": lower,
            "upper_bound": upper,
            "against": against,
            "selection": v.selection,
        }
        if v.runner_up is None or self.trials_used >= cfg.budget:
            v.refuted.append(refuted)
            return "refuted" if against == "target" else None
        runner = v.runner_up
        selection = self._selection(runner, post)
        priors = verify.StopPriors.around(selection["estimate"])
        self._verification = _Verification(
            runner, selection, priors, None, None, refuted=[*v.refuted, refuted]
        )
        return None

    def _selection(self, cell: int, post: Posterior) -> dict[str, Any]:
        """A cell's exploring counts and posterior mean when it is chosen for verification."""
        return {
            "trials": int(self._counts.trials.ravel()[cell]),
            "successes": int(self._counts.successes.ravel()[cell]),
            "estimate": float(post.mean.ravel()[cell]),
        }

    def _certificate_counts(self, v: _Verification) -> dict[str, Any]:
        p = self.params(v.cell)
        return {
            "x_mm": p.x_mm,
            "phi_deg": p.phi_deg,
            "trials": len(v.outcomes),
            "successes": int(sum(v.outcomes)),
        }

    def _verification_record(self) -> dict[str, Any] | None:
        v = self._verification
        if v is None:
            return None
        lower, upper = v.bounds(self.config.confidence)
        return {
            **self._certificate_counts(v),
            "lower_bound": lower,
            "upper_bound": upper,
            "selection": v.selection,
            "prior": v.priors.to_dict(),
            "runner_up": v.runner_up_entry,
            "refuted": v.refuted,
        }

    def _acquire(
        self,
        post: Posterior,
        rank: np.ndarray,
        leader: int | None,
        rng: np.random.Generator,
        slots: int,
        rival: int | None = None,
    ) -> list[tuple[int, str]]:
        """(cell, reason) for each trial of a round, by the configured acquisition rule
        (``rival``: the endgame race's, :meth:`_race_rival`)."""
        cfg = self.config
        if cfg.acquisition == "ttts":
            a, b = post.alpha.ravel(), post.beta.ravel()
            candidates = np.arange(self.size)
            if leader is not None:
                floor = float(betaincinv(a[leader], b[leader], 0.01)) - cfg.tie_margin
                above = 1 - betainc(a, b, max(floor, 0.0))
                candidates = np.nonzero((above >= PRUNE) | (candidates == leader))[0]
            draws = np.full((slots * THOMPSON_DRAWS, self.size), -np.inf)
            draws[:, candidates] = rng.beta(
                a[candidates], b[candidates], size=(slots * THOMPSON_DRAWS, candidates.size)
            )
            best = self._decide(draws, rank)  # each draw's best cell
            keep = rng.random(slots) < 0.5
            count = best.size
            # slot k: its own draw k; the challenger is the first draw after k (cyclically)
            # whose best differs
            later = best[(np.arange(slots)[:, None] + 1 + np.arange(count - 1)) % count]
            differs = later != best[:slots, None]
            has = differs.any(axis=1)
            challenger = later[np.arange(slots), differs.argmax(axis=1)]
            if rival is not None and leader is not None:  # drawn after the round's own draws
                return self._race(post, rank, leader, rival, rng, slots)
            out = []
            for k in range(slots):
                if keep[k] or not has[k]:
                    out.append((int(best[k]), "leader of a posterior sample"))
                else:
                    out.append((int(challenger[k]), "top-two challenger"))
            return out
        q = 1 - (1 - cfg.confidence)  # a per-cell 95 % posterior bound
        ucb = post.quantile(q).ravel()
        if cfg.acquisition == "lucb":
            lead = leader if leader is not None else int(np.argmax(ucb))
            others = np.delete(np.arange(self.size), lead)
            challengers = others[np.argsort(-ucb[others], kind="stable")]
            out = []
            for k in range(slots):
                if k % 2 == 0:
                    out.append((lead, "leader"))
                else:
                    out.append(
                        (int(challengers[(k // 2) % len(challengers)]), "highest upper bound")
                    )
            return out
        # elimination: keep every cell whose upper bound reaches the best lower bound; try the
        # least-tried of them (Sorensen et al. 2016's action elimination, kernel-pooled)
        lcb = post.quantile(1 - q).ravel()
        active = np.nonzero(ucb >= lcb.max())[0]
        own = self._counts.trials.ravel()
        order = active[np.lexsort((active, own[active]))]
        return [(int(order[k % len(order)]), "not eliminated, least tried") for k in range(slots)]

    def _race_rival(self, post: Posterior, rank: np.ndarray, leader: int | None) -> int | None:
        """The endgame race's rival (module docstring), None before the endgame, without a far
        tried cell, or when the posterior rules the rival out."""
        share = self.config.race_share
        explore = self.config.explore_budget
        if leader is None or share is None or self.trials_used < (1 - share) * explore:
            return None
        rival = self._far_rival(post, rank, leader)
        if rival is None:
            return None
        return rival if self._rival_chance(post, rank, leader, rival) >= RACE_RIVAL_CHANCE else None

    def _rival_chance(
        self,
        post: Posterior,
        rank: np.ndarray,
        leader: int,
        rival: int | None = None,
    ) -> float:
        """The posterior probability that the best far rival (:meth:`_far_rival`) beats the
        leader's pooled mean (0 without one)."""
        if rival is None:
            rival = self._far_rival(post, rank, leader)
            if rival is None:
                return 0.0
        a, b = post.alpha.ravel()[rival], post.beta.ravel()[rival]
        return float(1 - betainc(a, b, post.mean.ravel()[leader]))

    def _far_rival(self, post: Posterior, rank: np.ndarray, leader: int) -> int | None:
        """The best tried cell (by the leader's decision rule) more than :data:`RACE_FAR`
        kernel widths from the leader: the race's rival and verification's runner-up."""
        lx, lp = divmod(leader, self.shape[1])
        weight = np.outer(self._pooling.kx[:, lx], self._pooling.kp[lp, :])  # the leader's kernel
        own = self._counts.trials.ravel()
        far = (weight < math.exp(-0.5 * RACE_FAR**2)).ravel() & (own > 0)
        if not far.any():
            return None
        mean = post.mean.ravel()
        return int(self._decide(np.where(far, mean, -np.inf)[None, :], rank, own)[0])

    def _race(
        self,
        post: Posterior,
        rank: np.ndarray,
        leader: int,
        rival: int,
        rng: np.random.Generator,
        slots: int,
    ) -> list[tuple[int, str]]:
        """A race round: slot k takes its own posterior draw's best cell within the leader's
        region (even k) or the rival's (odd k), :meth:`_race_region`."""
        draws = rng.beta(post.alpha.ravel(), post.beta.ravel(), size=(slots, self.size))
        mine = self._decide(np.where(self._race_region(leader), draws, -np.inf), rank)
        theirs = self._decide(np.where(self._race_region(rival), draws, -np.inf), rank)
        return [
            (int(mine[k]), "race: the leader's region")
            if k % 2 == 0
            else (int(theirs[k]), "race: the rival's region")
            for k in range(slots)
        ]

    def _race_region(self, cell: int) -> np.ndarray:
        """The flat mask of a race's region: the cell and its 8 grid neighbours."""
        cx, cp = divmod(cell, self.shape[1])
        ix = np.arange(self.shape[0])[:, None]
        ip = np.arange(self.shape[1])[None, :]
        return np.asarray(((abs(ix - cx) <= 1) & (abs(ip - cp) <= 1)).ravel())

    def _control_record(self) -> dict[str, Any] | None:
        fixed = self.corrected()
        if fixed is None:
            return None
        tried = self._counts.trials.ravel() > 0
        return {"trials": self.trials_used, "median_weight": float(np.median(fixed.weight[tried]))}

    def _cell_counts(self, flat: int, post: Posterior) -> dict[str, Any]:
        """A cell's place, own counts and posterior mean (the race rival's whole entry)."""
        p = self.params(flat)
        return {
            "x_mm": p.x_mm,
            "phi_deg": p.phi_deg,
            "trials": int(self._counts.trials.ravel()[flat]),
            "successes": int(self._counts.successes.ravel()[flat]),
            "estimate": float(post.mean.ravel()[flat]),
        }

    def _cell_entry(
        self, flat: int, post: Posterior, lower: float, upper: float, extra: dict[str, Any]
    ) -> dict[str, Any]:
        c = self._counts
        nf = int(c.force_trials.ravel()[flat])
        force = float(c.force_sum.ravel()[flat]) / nf if nf else None
        return {
            **self._cell_counts(flat, post),
            "lower_bound": lower,
            "upper_bound": upper,
            "mean_force_n": force,
            "pooled_force_n": _finite(post.mean_force_n.ravel()[flat]),
            **extra,
        }

    def _record(
        self,
        number: int,
        post: Posterior,
        leader: int | None,
        rivals: np.ndarray,
        bounds: dict[int, tuple[float, float, float]],
        separation: dict[str, Any] | None,
        requests: list[TrialRequest],
        stop: StopReason | None,
        rival: int | None = None,
    ) -> dict[str, Any]:
        """The round's decision as a plain dict (``schemas/LearnRound.json``)."""
        cfg = self.config

        def entry(flat: int) -> dict[str, Any]:
            lo, up, q = bounds[flat]
            return self._cell_entry(flat, post, lo, up, {"posterior_upper": q})

        return {
            "round": number,
            "trials": self.trials_used,
            "budget": cfg.budget,
            "leader": None if leader is None else entry(leader),
            "rivals": [entry(int(flat)) for flat in rivals],
            "separation": separation,
            "chosen": [r.to_dict() for r in requests],
            "race_rival": None if rival is None else self._cell_counts(rival, post),
            "control_variate": self._control_record(),
            "phase": "explore" if self._verification is None else "verify",
            "verification": self._verification_record(),
            "stop": stop,
            "acquisition": cfg.acquisition,
            "bound": BOUND if cfg.verify_share is None else verify.BOUND,
            "confidence": cfg.confidence,
            "epsilon": cfg.epsilon,
            "target": cfg.target,
            "seed": self.seed,
        }

    # ----------------------------------------------------------------- results in

    def update(self, observations: Iterable[TrialObservation]) -> int:
        """Take results of the pending round (any subset, any order); when the last one is in
        the round is complete. Returns how many of its trials are still missing. Raises
        :class:`InputError` for a trial the round did not request, or one given twice."""
        plan = self._pending
        if plan is None:
            raise InputError("update: no round is waiting for results (call propose() first)")
        wanted = {(self.cell_of(r.params), r.rep) for r in plan.requests}
        for obs in observations:
            key = (self.cell_of(obs.params), int(obs.rep))
            if key not in wanted:
                raise InputError(
                    f"trial {obs.params},rep={obs.rep}: not requested in round {plan.number}"
                )
            if key in self._received:
                raise InputError(f"trial {obs.params},rep={obs.rep}: given twice")
            self._received[key] = obs
        left = len(wanted) - len(self._received)
        if left == 0:  # in (cell, rep) order: float sums must not depend on arrival order
            self._apply(obs for _, obs in sorted(self._received.items()))
            self._received = {}
            self._pending = None
            self.rounds += 1
        return left

    def _apply(self, observations: Iterable[TrialObservation]) -> None:
        c = self._counts
        for obs in observations:
            flat = self.cell_of(obs.params)
            a, b = divmod(flat, self.shape[1])
            c.trials[a, b] += 1
            if obs.perturbation is None:
                self._trials = None
            elif self._trials is not None:
                self._trials.append((flat, perturbation_vector(obs.perturbation), obs.success))
            c.successes[a, b] += int(bool(obs.success))
            if self._verification is not None:  # every trial after the choice is a fresh one
                self._verification.outcomes.append(bool(obs.success))
            f = obs.contact_force_n
            if f is not None and math.isfinite(f):
                c.force_sum[a, b] += float(f)
                c.force_trials[a, b] += 1

    # ----------------------------------------------------------------- replay, result

    @classmethod
    def replay(
        cls,
        grid: Grid,
        observations: Iterable[TrialObservation],
        *,
        seed: int,
        config: LearnConfig | None = None,
    ) -> Learner:
        """The learner an uninterrupted run would be after the recorded trials: every round
        re-derived from (grid, seed, config) and fed its recorded results; stops at the first
        round with trials missing (``missing()`` lists them) or at the stop. Raises
        :class:`InputError` if a recorded trial is one this learner would never have chosen
        (another seed, grid or config)."""
        learner = cls(grid, seed=seed, config=config)
        recorded: dict[tuple[int, int], TrialObservation] = {}
        for obs in observations:
            recorded.setdefault((learner.cell_of(obs.params), int(obs.rep)), obs)
        while not learner.done:
            plan = learner.propose()
            if not plan.requests:
                break
            found = [
                recorded.pop(k)
                for r in plan.requests
                if (k := (learner.cell_of(r.params), r.rep)) in recorded
            ]
            learner.update(found)
            if learner.pending is not None:
                break
        if recorded:
            (flat, rep), *_ = sorted(recorded)
            raise InputError(
                f"{len(recorded)} recorded trial(s), e.g. {learner.params(flat)},rep={rep}, "
                f"were not chosen by a learner with seed {seed} and these settings: the "
                f"recording is from another run"
            )
        return learner

    def result(self) -> dict[str, Any]:
        """``learn.json``: the best set with its certificate, trials used, rounds, why it
        stopped (None while running), confidence, bound, seed, settings and grid.

        With verification the certificate (``best.trials``, ``successes``, ``lower_bound``,
        ``upper_bound``) is the fresh trials' at the chosen set, ``best.selection`` the
        exploring counts that chose it; ``runner_up`` the set verification would move to;
        ``refuted`` the picks it refuted; ``target_met`` true once the lower bound reaches the
        target, false when the upper bound fell below it, else None (no target, or the budget
        ended first). Without (recordings made before it): the leader's own counts in the
        bound over every cell."""
        record = self.records[-1] if self.records else None
        lead = record["leader"] if record is not None else None
        checked = record.get("verification") if record is not None else None
        best = None
        runner_up = None
        refuted: list[dict[str, Any]] = []
        target_met: bool | None = None
        target = self.config.target
        if checked is not None:
            cell = self.cell_of(ActionParams(checked["x_mm"], checked["phi_deg"]))
            c = self._counts
            nf = int(c.force_trials.ravel()[cell])
            best = {
                "x_mm": checked["x_mm"],
                "phi_deg": checked["phi_deg"],
                "trials": checked["trials"],
                "successes": checked["successes"],
                "success_rate": checked["successes"] / checked["trials"]
                if checked["trials"]
                else None,
                "lower_bound": checked["lower_bound"],
                "upper_bound": checked["upper_bound"],
                "mean_force_n": float(c.force_sum.ravel()[cell]) / nf if nf else None,
                "selection": checked["selection"],
            }
            runner_up = checked["runner_up"]
            refuted = checked["refuted"]
            if target is not None:
                if checked["lower_bound"] >= target:
                    target_met = True
                elif checked["upper_bound"] < target:
                    target_met = False
        elif lead is not None:
            best = {
                "x_mm": lead["x_mm"],
                "phi_deg": lead["phi_deg"],
                "trials": lead["trials"],
                "successes": lead["successes"],
                "success_rate": lead["successes"] / lead["trials"],
                "lower_bound": lead["lower_bound"],
                "upper_bound": lead["upper_bound"],
                "mean_force_n": lead["mean_force_n"],
            }
            if target is not None and self.done:
                target_met = lead["lower_bound"] >= target
        return {
            "best": best,
            "runner_up": runner_up,
            "refuted": refuted,
            "target": target,
            "target_met": target_met,
            "trials_used": self.trials_used,
            "rounds": self.rounds,
            "stopped": self.stopped,
            "confidence": self.config.confidence,
            "bound": BOUND if self.config.verify_share is None else verify.BOUND,
            "seed": self.seed,
            "config": self.config.to_dict(),
            "grid": self.grid.to_dict(),
        }


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


def learn(
    grid: Grid,
    run: Callable[[Sequence[TrialRequest]], Iterable[TrialObservation]],
    *,
    seed: int,
    config: LearnConfig | None = None,
    recorded: Iterable[TrialObservation] = (),
    on_round: Callable[[Round], None] | None = None,
) -> Learner:
    """Run the learner to its stop: ``run(requests)`` runs a batch and returns its
    observations; ``recorded``: trials of an earlier, interrupted run of the same (grid, seed,
    config) to continue from; ``on_round(round)`` is called once each round is complete (its
    trials all in) and for the final, empty round."""
    learner = Learner.replay(grid, recorded, seed=seed, config=config)
    while True:
        plan = learner.propose()
        if not plan.requests:
            if on_round is not None:
                on_round(plan)
            return learner
        learner.update(run(learner.missing()))
        if learner.pending is not None:
            raise InputError(
                f"run: round {plan.number} still misses {len(learner.missing())} of its trials"
            )
        if on_round is not None:
            on_round(plan)
