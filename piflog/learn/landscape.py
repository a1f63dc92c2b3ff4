"""Landscapes: the true success probability and mean contact force of every cell of a grid, and
a trial runner that draws outcomes from them, so the learner runs in milliseconds.

A :class:`Landscape` is what a benchmark scores against: synthetic ones here (:func:`synthetic`),
or one measured on the simulator (many repetitions per cell) by whoever measures it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from piflog.learn.rounds import TrialObservation, TrialRequest
from piflog.model import FORCE_LIMIT_N, ActionParams, Grid


@dataclass(frozen=True)
class Landscape:
    """``success[a, b]`` and ``mean_force_n[a, b]`` at ``(grid.x_mm[a], grid.phi_deg[b])``."""

    grid: Grid
    success: np.ndarray
    mean_force_n: np.ndarray
    name: str = ""

    def index(self, params: ActionParams) -> tuple[int, int]:
        """(x index, phi index) of the grid cell nearest to a set."""
        a = min(range(len(self.grid.x_mm)), key=lambda i: abs(self.grid.x_mm[i] - params.x_mm))
        b = min(
            range(len(self.grid.phi_deg)), key=lambda j: abs(self.grid.phi_deg[j] - params.phi_deg)
        )
        return a, b

    @property
    def best(self) -> float:
        """The best cell's true success probability."""
        return float(self.success.max())

    def truth(self, params: ActionParams) -> float:
        return float(self.success[self.index(params)])

    def regret(self, params: ActionParams) -> float:
        """How much less often the set succeeds than the best cell."""
        return self.best - self.truth(params)


Runner = Callable[[Sequence[TrialRequest]], list[TrialObservation]]


def bernoulli_runner(landscape: Landscape, seed: int, *, force_sd: float = 0.25) -> Runner:
    """Trials drawn from the landscape: success ~ Bernoulli(p), force = the cell's mean times a
    lognormal factor (sd ``force_sd`` of its log). Each cell's outcomes are one fixed sequence
    drawn from (seed, cell): the r-th trial of a cell is the same whichever run, order or batch
    asks for it (as the simulator's ``trial_seed(seed, cell, rep)``), and cheap."""
    streams: dict[tuple[int, int], list[tuple[float, float]]] = {}
    cells: dict[ActionParams, tuple[int, int]] = {}

    def draws(cell: tuple[int, int], rep: int) -> tuple[float, float]:
        have = streams.get(cell)
        if have is None or len(have) < rep:
            size = max(64, 2 * rep)
            rng = np.random.default_rng([seed & 0xFFFFFFFF, *cell])
            have = streams[cell] = list(zip(rng.random(size), rng.normal(size=size), strict=True))
        return have[rep - 1]

    def run(requests: Sequence[TrialRequest]) -> list[TrialObservation]:
        out = []
        for r in requests:
            cell = cells.get(r.params)
            if cell is None:
                cell = cells[r.params] = landscape.index(r.params)
            u, z = draws(cell, r.rep)
            force = float(landscape.mean_force_n[cell] * math.exp(force_sd * z - force_sd**2 / 2))
            out.append(TrialObservation(r.params, r.rep, bool(u < landscape.success[cell]), force))
        return out

    return run


def _bump(
    x: np.ndarray,
    phi: np.ndarray,
    centre: tuple[float, float],
    radius: tuple[float, float],
    sharp: float,
) -> np.ndarray:
    """A plateau with a logistic edge: 1 inside the ellipse of the given radii, falling to 0
    over ~1/sharp of a radius outside it."""
    r = np.hypot((x - centre[0]) / radius[0], (phi - centre[1]) / radius[1])
    return np.asarray(1 / (1 + np.exp(sharp * (r - 1))))


#: The synthetic landscapes of the tests and the benchmark, by name. Each: peaks as
#: (height, centre (mm, deg), radii (mm, deg), sharpness).
SYNTHETIC: dict[str, list[tuple[float, tuple[float, float], tuple[float, float], float]]] = {
    # one plateau of 0.93 with a sharp edge, off the grid's cells
    "logistic bump": [(0.93, (3.5, 5.0), (9.0, 14.0), 8.0)],
    # the paper's two peaks: the best and a lower second one far from it
    "two peaks": [(0.92, (3.5, 5.0), (8.0, 12.0), 8.0), (0.80, (-10.0, -30.0), (8.0, 10.0), 8.0)],
    # two far peaks 0.01 apart: either is a fine answer, the learner must not dither
    "near tie": [(0.91, (12.0, 20.0), (7.0, 10.0), 6.0), (0.90, (-12.0, -25.0), (7.0, 10.0), 6.0)],
    # a broad plateau of near-ties (0.90, each cell a little rough): whichever cell wins
    # was lucky, so its own exploring counts overstate it (the certificate's hardest case)
    "plateau": [(0.90, (0.0, 0.0), (22.0, 34.0), 6.0)],
    # as the simulator looks: a 0.95 plateau with a sharp fall-off (a tight fit), a second
    # peak of 0.85, a narrow ridge of 0.6, and cell-to-cell roughness (ROUGHNESS)
    "sim-like": [
        (0.95, (0.0, -8.0), (6.0, 10.0), 12.0),
        (0.85, (-15.0, 26.0), (6.0, 8.0), 10.0),
        (0.60, (10.0, 30.0), (4.0, 6.0), 10.0),
    ],
}


#: Cell-to-cell roughness per landscape: each cell's success is multiplied by
#: 1 - r |z| with z ~ N(0, 1) fixed per cell (seed 2016), so that a plateau is many near-best
#: cells and one best, as a simulator's 40-repetition map looks; smooth maps make the
#: paper's smoothing look better than it is.
ROUGHNESS = {"sim-like": 0.05, "plateau": 0.01}


def synthetic(name: str, grid: Grid | None = None) -> Landscape:
    """One of :data:`SYNTHETIC` on ``grid`` (default the paper's). Success: the highest of the
    peaks (each a height times a :func:`_bump`) at each cell, times the roughness; force: 20 N
    where success is certain, rising to 160 N where it fails, plus a slope in phi (a tilted
    approach presses harder), so that among tied sets the force decides."""
    grid = grid if grid is not None else Grid.paper()
    x, phi = np.meshgrid(np.asarray(grid.x_mm), np.asarray(grid.phi_deg), indexing="ij")
    p = np.zeros(x.shape)
    for height, centre, radius, sharp in SYNTHETIC[name]:
        p = np.maximum(p, height * _bump(x, phi, centre, radius, sharp))
    if name in ROUGHNESS:
        z = np.random.default_rng(2016).normal(size=p.shape)
        p = p * (1 - np.minimum(ROUGHNESS[name] * np.abs(z), 0.5))
    force = 20.0 + 140.0 * (1 - p) + 0.2 * np.abs(phi)
    return Landscape(grid, p, np.minimum(force, FORCE_LIMIT_N + 10.0), name)
