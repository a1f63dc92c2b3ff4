"""How the learner picks a round's trials.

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

The endgame race: the last ``race_share`` of the exploring budget (default 0.3) is a
head-to-head between the leader's region and its rival's. The rival is the best cell (by the
decision rule, among tried cells) more than :data:`~piflog.learn.decision.RACE_FAR` kernel
widths from the leader; a region is a cell and its 8 grid neighbours. Each slot of such a round
takes the best cell of its own posterior draw, within the leader's region on even slots and the
rival's on odd ones. Top-two sampling alone spends most challenger slots on the leader's own
neighbours, which all lie within a few points of it; the decision that costs regret is between
regions (on the simulator the plateau at phi < 0 against the ridge at phi > 0), and the race
spends on that. When the posterior rules the rival out (under :data:`RACE_RIVAL_CHANCE`
probability of beating the leader's mean) the round is plain top-two sampling. Measured:
docs/parts/learn.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.special import betainc, betaincinv

from piflog.learn.decision import DecisionRule
from piflog.learn.posterior import Posterior
from piflog.model import Grid

#: Posterior draws of a Thompson round, per trial: the trial's own draw picks that sample's
#: leader; the challenger is the best cell of the next draw (in a cycle over all of the
#: round's draws) whose best cell differs.
THOMPSON_DRAWS = 3

#: A cell whose posterior probability of exceeding the leader's 1 % quantile (less the tie
#: margin) is under PRUNE is not drawn in a Thompson round: it would be a draw's best in fewer
#: than ~PRUNE of the draws (a speed-up: drawing all 585 cells cost more than the rest).
PRUNE = 1e-3

#: A rival whose posterior probability of beating the leader's pooled mean is under this is
#: ruled out: no race.
RACE_RIVAL_CHANCE = 0.01

Picks = list[tuple[int, str]]  # (flat cell, reason) per trial of a round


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


def top_two(
    post: Posterior,
    rank: np.ndarray,
    leader: int | None,
    rng: np.random.Generator,
    slots: int,
    *,
    tie_margin: float,
    rule: DecisionRule,
    race: Callable[[], Picks] | None = None,
) -> Picks:
    """Top-two Thompson sampling (the module docstring), or with ``race`` (and a leader) the
    endgame race, drawn after the round's own draws."""
    a, b = post.alpha.ravel(), post.beta.ravel()
    size = a.size
    candidates = np.arange(size)
    if leader is not None:
        floor = float(betaincinv(a[leader], b[leader], 0.01)) - tie_margin
        above = 1 - betainc(a, b, max(floor, 0.0))
        candidates = np.nonzero((above >= PRUNE) | (candidates == leader))[0]
    draws = np.full((slots * THOMPSON_DRAWS, size), -np.inf)
    draws[:, candidates] = rng.beta(
        a[candidates], b[candidates], size=(slots * THOMPSON_DRAWS, candidates.size)
    )
    best = rule(draws, rank)  # each draw's best cell
    keep = rng.random(slots) < 0.5
    count = best.size
    # slot k: its own draw k; the challenger is the first draw after k (cyclically)
    # whose best differs
    later = best[(np.arange(slots)[:, None] + 1 + np.arange(count - 1)) % count]
    differs = later != best[:slots, None]
    has = differs.any(axis=1)
    challenger = later[np.arange(slots), differs.argmax(axis=1)]
    if race is not None and leader is not None:  # drawn after the round's own draws
        return race()
    out = []
    for k in range(slots):
        if keep[k] or not has[k]:
            out.append((int(best[k]), "leader of a posterior sample"))
        else:
            out.append((int(challenger[k]), "top-two challenger"))
    return out


def lucb(ucb: np.ndarray, leader: int | None, slots: int) -> Picks:
    """LUCB: the leader (without one the highest upper bound) on even slots, the highest
    upper bounds of the others in turn on odd ones."""
    lead = leader if leader is not None else int(np.argmax(ucb))
    others = np.delete(np.arange(ucb.size), lead)
    challengers = others[np.argsort(-ucb[others], kind="stable")]
    out = []
    for k in range(slots):
        if k % 2 == 0:
            out.append((lead, "leader"))
        else:
            out.append((int(challengers[(k // 2) % len(challengers)]), "highest upper bound"))
    return out


def elimination(ucb: np.ndarray, lcb: np.ndarray, own: np.ndarray, slots: int) -> Picks:
    """Keep every cell whose upper bound reaches the best lower bound; try the least-tried of
    them (Sorensen et al. 2016's action elimination, kernel-pooled; ``own``: each cell's own
    trials)."""
    active = np.nonzero(ucb >= lcb.max())[0]
    order = active[np.lexsort((active, own[active]))]
    return [(int(order[k % len(order)]), "not eliminated, least tried") for k in range(slots)]


def race(
    post: Posterior,
    rank: np.ndarray,
    regions: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
    slots: int,
    rule: DecisionRule,
) -> Picks:
    """A race round: slot k takes its own posterior draw's best cell within the leader's
    region (even k) or the rival's (odd k); ``regions``: (the leader's, the rival's) flat
    masks, :func:`race_region`."""
    draws = rng.beta(post.alpha.ravel(), post.beta.ravel(), size=(slots, post.alpha.size))
    mine = rule(np.where(regions[0], draws, -np.inf), rank)
    theirs = rule(np.where(regions[1], draws, -np.inf), rank)
    return [
        (int(mine[k]), "race: the leader's region")
        if k % 2 == 0
        else (int(theirs[k]), "race: the rival's region")
        for k in range(slots)
    ]


def race_region(cell: int, shape: tuple[int, int]) -> np.ndarray:
    """The flat mask of a race's region: the cell and its 8 grid neighbours."""
    cx, cp = divmod(cell, shape[1])
    ix = np.arange(shape[0])[:, None]
    ip = np.arange(shape[1])[None, :]
    return np.asarray(((abs(ix - cx) <= 1) & (abs(ip - cp) <= 1)).ravel())
