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

The parts, a module each: :mod:`~piflog.learn.rounds` (requests, observations, counts),
:mod:`~piflog.learn.config` (the settings), :mod:`~piflog.learn.acquisition` (the rounds'
trials: the initial design, top-two Thompson sampling, the endgame race),
:mod:`~piflog.learn.decision` (the decision rule and the far rival),
:mod:`~piflog.learn.verification` (select, then verify), :mod:`~piflog.learn.record` (the
round record and learn.json); this module holds the learner's state and puts them together.


The control variate (:mod:`piflog.learn.control`): when every trial carries the pose
perturbation it ran under (the simulator's always do), the posterior is built on counts
corrected by those perturbations: a logistic model of success given the cell and the
perturbation, fitted to every trial so far, takes out the part of each cell's count that the
luck of its drawn noise explains (about half of its variance on the default simulator).
A trial's perturbation is drawn independently of all the learner saw before choosing it,
so the correction adds no bias beyond a small one from fitting the model to the same trials.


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

import functools
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
from scipy.special import betainc, betaincinv

from piflog.analysis.kde import one_blas_thread
from piflog.errors import InputError
from piflog.learn import acquisition, decision
from piflog.learn.acquisition import RACE_RIVAL_CHANCE, Picks, initial_design
from piflog.learn.bounds import certified_bounds
from piflog.learn.config import LearnConfig
from piflog.learn.control import Corrected, corrected_counts, perturbation_vector
from piflog.learn.posterior import PRIOR_WIDTH, Pooling, Posterior, posterior
from piflog.learn.record import learn_json, round_record
from piflog.learn.rounds import Counts, Round, StopReason, TrialObservation, TrialRequest
from piflog.learn.verification import (
    Verification,
    start_verification,
    verification_record,
    verify_step,
)
from piflog.model import ActionParams, Grid

#: Exploring goes on past its share of the budget (up to ``verify_min_share`` left) while the
#: best far rival still has at least this posterior probability of beating the leader's mean:
#: the pick is not clear yet, and a wrong region costs more than a looser certificate.
#: (Measured against a margin of epsilon, which lets near-ties end exploring sooner: on the
#: tests' grid the near tie's 95th-percentile regret went from 0.047 to 0.058.)
UNCLEAR_CHANCE = 0.05


class Learner:
    """The learner for one grid, seed and config (module docstring). Not thread-safe.

    ``_decide``, ``_race_region`` and ``posterior`` are the rules a variant may change
    (tests/bench/learn_variants.py)."""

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
        self._counts = Counts(z.astype(int), z.astype(int), z.copy(), z.astype(int))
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
        self._verification: Verification | None = None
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

    def _decide(
        self, values: np.ndarray, rank: np.ndarray, own: np.ndarray | None = None
    ) -> np.ndarray:
        """The decision rule (:func:`piflog.learn.decision.decide`) with this run's settings."""
        cfg = self.config
        return decision.decide(
            values, rank, own, tie_margin=cfg.tie_margin, tie_evidence=cfg.tie_evidence
        )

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
        post = self.posterior()
        rank = decision.force_rank(post)
        leader, rivals, bounds, separation = self._standings(post, rank)
        lower = None if leader is None else bounds[leader][0]
        stop = self._stop(number, post, rank, leader, lower, separation)
        requests, rival = self._requests(number, post, rank, leader, stop)
        record = round_record(
            number=number,
            post=post,
            leader=leader,
            rivals=rivals,
            bounds=bounds,
            separation=separation,
            requests=requests,
            stop=stop,
            rival=rival,
            counts=self._counts,
            params_of=self.params,
            control=self._control_record(),
            verification=self._verification_record(),
            config=self.config,
            seed=self.seed,
        )
        return Round(number, tuple(requests), record, stop)

    def _standings(
        self, post: Posterior, rank: np.ndarray
    ) -> tuple[
        int | None, np.ndarray, dict[int, tuple[float, float, float]], dict[str, Any] | None
    ]:
        """The leader (None before any trial), its strongest rivals by posterior mean, the
        bounds of each (certified lower and upper, model-based posterior upper) and the
        separation line with the count of rivals above it (None without a leader)."""
        cfg = self.config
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
        if leader is not None:
            line = bounds[leader][0] + cfg.epsilon
            # a rival's posterior upper bound exceeds the line <=> P(p > line) > alpha / K
            tail = 1 - betainc(a[others], b[others], min(line, 1.0)) if line < 1 else 0 * others
            separation = {"line": line, "rivals_above": int((tail > alpha_k).sum())}
        return leader, rivals, bounds, separation

    def _stop(
        self,
        number: int,
        post: Posterior,
        rank: np.ndarray,
        leader: int | None,
        lower: float | None,
        separation: dict[str, Any] | None,
    ) -> StopReason | None:
        """Why the run stops before round ``number`` (None: it goes on); with verification,
        the choice made once exploring ends and the certificate's step."""
        cfg = self.config
        stop: StopReason | None = None
        used = self.trials_used
        explored = number > 0 and separation is not None and lower is not None
        if cfg.verify_share is None:
            if explored and cfg.target is not None and lower is not None and lower >= cfg.target:
                stop = "target"
            elif explored and separation is not None and separation["rivals_above"] == 0:
                stop = "separated"
        elif (
            self._verification is None
            and explored
            and leader is not None
            and self._exploring_ends(post, rank, leader, separation)
        ):
            self._verification = self._start_verification(post, rank, leader)
        if self._verification is not None:
            stop = self._verify_step(post)
        if stop is None and used >= cfg.budget:
            stop = "budget"
        return stop

    def _exploring_ends(
        self, post: Posterior, rank: np.ndarray, leader: int, separation: dict[str, Any] | None
    ) -> bool:
        """The pick is clear (no rival above the separation line), or exploring has spent its
        share and the best far rival no longer has :data:`UNCLEAR_CHANCE` (or its limit)."""
        cfg = self.config
        used = self.trials_used
        clear = separation is not None and separation["rivals_above"] == 0
        late = used >= cfg.explore_budget
        if late and used < cfg.explore_limit:
            rival = self._far_rival(post, rank, leader)
            late = decision.rival_chance(post, leader, rival) < UNCLEAR_CHANCE
        return clear or late

    def _start_verification(self, post: Posterior, rank: np.ndarray, leader: int) -> Verification:
        """The choice is made: the leader, its exploring counts, and the runner-up."""
        runner = self._far_rival(post, rank, leader)
        runner_up = None if runner is None else (runner, self.params(runner))
        return start_verification(post, self._counts, leader, runner_up, self.config.confidence)

    def _verify_step(self, post: Posterior) -> StopReason | None:
        """The certificate's step (:func:`piflog.learn.verification.verify_step`)."""
        v = self._verification
        assert v is not None
        cfg = self.config
        stop, self._verification = verify_step(
            v,
            post,
            self._counts,
            self.params(v.cell),
            target=cfg.target,
            confidence=cfg.confidence,
            budget_spent=self.trials_used >= cfg.budget,
        )
        return stop

    def _verification_record(self) -> dict[str, Any] | None:
        v = self._verification
        if v is None:
            return None
        return verification_record(v, self.params(v.cell), self.config.confidence)

    def _requests(
        self,
        number: int,
        post: Posterior,
        rank: np.ndarray,
        leader: int | None,
        stop: StopReason | None,
    ) -> tuple[list[TrialRequest], int | None]:
        """Round ``number``'s trials (none once stopped) and the endgame race's rival."""
        rival = None
        if stop is None and number > 0 and self.config.acquisition == "ttts":
            rival = self._race_rival(post, rank, leader)
        if stop is not None:
            return [], rival
        if self._verification is not None:
            return self._verification_requests(number, self._verification.cell), None
        return self._exploring_requests(number, post, rank, leader, rival), rival

    def _verification_requests(self, number: int, cell: int) -> list[TrialRequest]:
        """Fresh trials at the pick, as many as the round and the budget hold."""
        cfg = self.config
        own = int(self._counts.trials.ravel()[cell])
        return [
            TrialRequest(self.params(cell), own + k + 1, number, "verification")
            for k in range(min(cfg.round_size, cfg.budget - self.trials_used))
        ]

    def _exploring_requests(
        self, number: int, post: Posterior, rank: np.ndarray, leader: int | None, rival: int | None
    ) -> list[TrialRequest]:
        """The initial design (round 0), else the acquisition rule's trials, within the
        exploring limit."""
        cfg = self.config
        own = self._counts.trials.ravel()
        room = cfg.explore_limit - self.trials_used  # exploring ends by its limit
        if number == 0:
            wanted = initial_design(self.grid, max(1, round(cfg.initial_share * cfg.budget)))
            chosen = [(ix * self.shape[1] + ip, "initial design") for ix, ip in wanted]
        else:
            rng = np.random.default_rng([self.seed, number])
            chosen = self._acquire(post, rank, leader, rng, min(cfg.round_size, room), rival)
        requests: list[TrialRequest] = []
        seen: dict[int, int] = {}
        for flat, reason in chosen[:room]:
            seen[flat] = seen.get(flat, 0) + 1
            requests.append(
                TrialRequest(self.params(flat), int(own[flat]) + seen[flat], number, reason)
            )
        return requests

    def _acquire(
        self,
        post: Posterior,
        rank: np.ndarray,
        leader: int | None,
        rng: np.random.Generator,
        slots: int,
        rival: int | None = None,
    ) -> Picks:
        """(cell, reason) for each trial of a round, by the configured acquisition rule
        (``rival``: the endgame race's, :meth:`_race_rival`)."""
        cfg = self.config
        if cfg.acquisition == "ttts":
            race = None
            if rival is not None and leader is not None:
                regions = (self._race_region(leader), self._race_region(rival))
                race = functools.partial(
                    acquisition.race, post, rank, regions, rng, slots, self._decide
                )
            rule = self._decide
            return acquisition.top_two(
                post, rank, leader, rng, slots, tie_margin=cfg.tie_margin, rule=rule, race=race
            )
        q = 1 - (1 - cfg.confidence)  # a per-cell 95 % posterior bound
        ucb = post.quantile(q).ravel()
        if cfg.acquisition == "lucb":
            return acquisition.lucb(ucb, leader, slots)
        lcb = post.quantile(1 - q).ravel()
        return acquisition.elimination(ucb, lcb, self._counts.trials.ravel(), slots)

    def _race_rival(self, post: Posterior, rank: np.ndarray, leader: int | None) -> int | None:
        """The endgame race's rival (:mod:`piflog.learn.acquisition`), None before the endgame,
        without a far tried cell, or when the posterior rules the rival out."""
        share = self.config.race_share
        explore = self.config.explore_budget
        if leader is None or share is None or self.trials_used < (1 - share) * explore:
            return None
        rival = self._far_rival(post, rank, leader)
        return rival if decision.rival_chance(post, leader, rival) >= RACE_RIVAL_CHANCE else None

    def _far_rival(self, post: Posterior, rank: np.ndarray, leader: int) -> int | None:
        """The best far tried cell (:func:`piflog.learn.decision.far_rival`)."""
        own = self._counts.trials.ravel()
        return decision.far_rival(
            post, rank, leader, pooling=self._pooling, own=own, rule=self._decide
        )

    def _race_region(self, cell: int) -> np.ndarray:
        """The flat mask of a race's region (:func:`piflog.learn.acquisition.race_region`)."""
        return acquisition.race_region(cell, self.shape)

    def _control_record(self) -> dict[str, Any] | None:
        fixed = self.corrected()
        if fixed is None:
            return None
        tried = self._counts.trials.ravel() > 0
        return {"trials": self.trials_used, "median_weight": float(np.median(fixed.weight[tried]))}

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
        return learn_json(
            self.records[-1] if self.records else None,
            self._counts,
            self.cell_of,
            done=self.done,
            rounds=self.rounds,
            stopped=self.stopped,
            config=self.config,
            seed=self.seed,
            grid=self.grid,
        )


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
