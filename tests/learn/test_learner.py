"""The incremental learner on synthetic landscapes: regret and certificate coverage over 100
seeds, replay after an interruption, order independence, the round records' schema, stopping
rules, and bad input (the bound's anytime validity: test_bounds.py)."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from piflog.errors import InputError
from piflog.learn import LearnConfig, Learner, TrialObservation, learn
from piflog.learn.acquisition import initial_design
from piflog.learn.decision import RACE_FAR
from piflog.learn.landscape import Landscape, bernoulli_runner, synthetic
from piflog.model import ActionParams, Grid

SCHEMAS = Path(__file__).parents[2] / "schemas"
ROUND_SCHEMA = json.loads((SCHEMAS / "LearnRound.json").read_text())

#: The tests' grid: the paper's x values and every other phi value (13 x 23 cells), with a
#: quarter of its 5-repetition sweep as the budget, as the default is for the paper grid (the
#: benchmark runs the paper grid itself: 40 rounds a run there, too slow for 300 runs here).
GRID = Grid.parse("x=-30:30:5,phi=-44:44:4")
BUDGET = len(GRID) * 5 // 4


def run_to_stop(learner: Learner, landscape: Landscape, seed: int) -> Learner:
    run = bernoulli_runner(landscape, seed)
    while (plan := learner.propose()).requests:
        learner.update(run(plan.requests))
    return learner


# --------------------------------------------------------------------------- the learner


@pytest.mark.parametrize("name", ["logistic bump", "two peaks", "near tie"])
def test_regret_and_certificate_coverage_over_100_seeds(name: str) -> None:
    landscape = synthetic(name, GRID)
    regrets, covered = [], []
    for seed in range(100):
        learner = run_to_stop(
            Learner(GRID, seed=seed, config=LearnConfig(budget=BUDGET)), landscape, seed
        )
        best = learner.result()["best"]
        pick = ActionParams(best["x_mm"], best["phi_deg"])
        assert learner.trials_used <= BUDGET
        regrets.append(landscape.regret(pick))
        covered.append(landscape.truth(pick) >= best["lower_bound"])
    regret = np.array(regrets)
    # on this coarser grid with half the paper grid's budget: median within 0.03 of the best
    # cell and 95 % of the seeds within 0.06 (the benchmark holds the paper grid to the issue's
    # 0.03 median / 0.05 worst); the certificate covers the truth in >= 95 % of the seeds.
    # The bar was 0.05 before verification took 25-30 % of the budget: since, the near tie
    # (two peaks 0.01 apart) ends on a peak's flank (regret 0.058) in more than 5 % of the
    # seeds, here and over 1,000 (docs/parts/learn.md, "Select, then verify: the figures").
    assert np.median(regret) <= 0.03
    assert np.quantile(regret, 0.95) <= 0.06
    assert np.mean(covered) >= 0.95


def test_the_paper_grid_at_the_defaults() -> None:
    landscape = synthetic("sim-like")
    for seed in range(3):
        learner = run_to_stop(Learner(Grid.paper(), seed=seed), landscape, seed)
        result = learner.result()
        pick = ActionParams(result["best"]["x_mm"], result["best"]["phi_deg"])
        assert result["trials_used"] == 731 and result["stopped"] == "budget"
        assert landscape.regret(pick) <= 0.03
        best = result["best"]
        assert landscape.truth(pick) >= best["lower_bound"]
        # the certificate is the verification's: fresh trials at the pick after the choice
        # (tests/learn/test_verification.py holds it against the stop rule)
        final = learner.records[-1]["verification"]
        assert (best["lower_bound"], best["upper_bound"]) == (
            final["lower_bound"],
            final["upper_bound"],
        )
        assert 0.25 * 731 <= best["trials"] <= 0.3 * 731 + 16
        assert learner.records[0]["chosen"][0]["reason"] == "initial design"
        assert len(learner.records[0]["chosen"]) == 105  # every 2nd x, every 3rd phi


def test_the_initial_design_is_a_centred_sub_grid() -> None:
    cells = initial_design(Grid.paper(), 110)
    xs = sorted({a for a, _ in cells})
    ps = sorted({b for _, b in cells})
    assert len(cells) == 105 and xs == list(range(0, 13, 2)) and ps == list(range(1, 45, 3))
    assert initial_design(Grid.paper(), 0) == [(6, 22)]  # at least one: the centre


def test_replay_after_an_interruption_continues_as_the_uninterrupted_run() -> None:
    landscape = synthetic("two peaks", GRID)
    config = LearnConfig(budget=BUDGET)
    whole = run_to_stop(Learner(GRID, seed=7, config=config), landscape, 7)
    run = bernoulli_runner(landscape, 7)
    # the trials recorded before a kill -9 in the middle of round 6: rounds 0-5 and 5 of its 16
    partial = Learner(GRID, seed=7, config=config)
    recorded: list[TrialObservation] = []
    for _ in range(6):
        results = run(partial.propose().requests)
        partial.update(results)
        recorded += results
    recorded += run(partial.propose().requests[:5])
    resumed = Learner.replay(GRID, recorded[::-1], seed=7, config=config)  # any order
    assert resumed.pending is not None and resumed.pending.number == 6
    assert len(resumed.missing()) == 11
    resumed.update(run(resumed.missing()))
    run_to_stop(resumed, landscape, 7)
    assert resumed.records == whole.records
    assert resumed.result() == whole.result()
    # learn() does the same from the recorded trials
    again = learn(GRID, run, seed=7, config=config, recorded=recorded)
    assert again.result() == whole.result()


def test_the_order_of_results_does_not_change_a_decision() -> None:
    landscape = synthetic("near tie", GRID)
    config = LearnConfig(budget=200)
    a = run_to_stop(Learner(GRID, seed=3, config=config), landscape, 3)
    b = Learner(GRID, seed=3, config=config)
    run = bernoulli_runner(landscape, 3)
    rng = np.random.default_rng(0)
    while (plan := b.propose()).requests:
        results = run(plan.requests)
        order = rng.permutation(len(results))
        half = len(order) // 2
        assert b.update([results[i] for i in order[:half]]) == len(results) - half
        assert b.update([results[i] for i in order[half:]]) == 0
    assert a.records == b.records
    other = run_to_stop(Learner(GRID, seed=4, config=config), landscape, 4)
    assert other.records[1]["chosen"] != a.records[1]["chosen"]  # the seed does matter


def test_reps_count_each_sets_trials_and_records_follow_the_schema() -> None:
    landscape = synthetic("logistic bump", GRID)
    learner = run_to_stop(
        Learner(GRID, seed=1, config=LearnConfig(budget=240, target=0.99)), landscape, 1
    )
    seen: dict[tuple[float, float], list[int]] = {}
    for record in learner.records:
        jsonschema.validate(record, ROUND_SCHEMA)
        for trial in record["chosen"]:
            seen.setdefault((trial["x_mm"], trial["phi_deg"]), []).append(trial["rep"])
    # every set's reps are 1, 2, 3, ... in the order they were asked for
    assert all(reps == list(range(1, len(reps) + 1)) for reps in seen.values())
    assert sum(len(r) for r in seen.values()) == learner.trials_used <= 240
    final = learner.records[-1]
    # a 0.93 landscape cannot meet 0.99: the fresh trials refute the pick (its upper bound
    # below the target), and with no runner-up left the run stops on it
    assert final["stop"] == "refuted" and final["chosen"] == []
    assert final["leader"]["trials"] > 0 and len(final["rivals"]) == 5
    result = learner.result()
    keys = {"best", "trials_used", "rounds", "stopped", "confidence", "bound", "seed"}
    assert keys <= set(result) and result["bound"] == "one-sided-beta-mixture-confidence-sequence"
    assert result["target_met"] is False and result["refuted"]
    assert all(r["upper_bound"] < 0.99 for r in result["refuted"])
    assert result["rounds"] == len(learner.records) - 1
    best = result["best"]
    assert best["success_rate"] == best["successes"] / best["trials"]
    assert best["lower_bound"] <= best["success_rate"] <= best["upper_bound"]


def plateau(grid: Grid, height: float) -> Landscape:
    """``height`` on a 3 x 3 plateau at the grid's centre, 0.05 elsewhere."""
    x, phi = np.meshgrid(np.asarray(grid.x_mm), np.asarray(grid.phi_deg), indexing="ij")
    p = np.where((np.abs(x) <= 5) & (np.abs(phi) <= 4), height, 0.05)
    return Landscape(grid, p, 150 * (1 - p), "plateau")


def test_the_target_stop_keeps_its_coverage() -> None:
    """Stopping as soon as the bound reaches the target is optional stopping: only an
    anytime-valid bound keeps its coverage then. A 0.85 plateau, target 0.7, 100 seeds."""
    grid = Grid.parse("x=-20:20:5,phi=-20:20:4")
    landscape = plateau(grid, 0.85)
    stops, covered = [], []
    for seed in range(100):
        config = LearnConfig(budget=2000, target=0.7, round_size=32)
        learner = run_to_stop(Learner(grid, seed=seed, config=config), landscape, seed)
        best = learner.result()["best"]
        stops.append(learner.stopped)
        covered.append(landscape.truth(ActionParams(best["x_mm"], best["phi_deg"])) >= 0.7)
        assert learner.stopped != "target" or best["lower_bound"] >= 0.7
    assert stops.count("target") >= 90 and all(covered)


def test_the_separation_stop() -> None:
    grid = Grid.parse("x=0|5,phi=0|2")
    landscape = Landscape(grid, np.array([[0.97, 0.05], [0.05, 0.05]]), np.full((2, 2), 10.0))
    old_rule = LearnConfig(budget=2000, epsilon=0.3, verify_share=None)  # recordings before it
    learner = run_to_stop(Learner(grid, seed=2, config=old_rule), landscape, 2)
    # with verification a clear pick ends exploring early: the rest verifies it
    verifying = run_to_stop(
        Learner(grid, seed=2, config=LearnConfig(budget=2000, epsilon=0.3)), landscape, 2
    )
    first = next(r for r in verifying.records if r["phase"] == "verify")
    assert first["trials"] < LearnConfig(budget=2000).explore_budget
    assert first["separation"]["rivals_above"] == 0
    assert verifying.result()["best"]["trials"] == 2000 - first["trials"]
    final = learner.records[-1]
    assert learner.stopped == "separated" and learner.trials_used < 2000
    assert final["leader"]["x_mm"] == 0 and final["leader"]["phi_deg"] == 0
    assert final["separation"]["rivals_above"] == 0
    assert all(r["posterior_upper"] <= final["separation"]["line"] for r in final["rivals"])


def test_force_breaks_ties_in_success() -> None:
    """Three sets of equal success, 20 N at the middle one: with the estimates within the tie
    margin (0.05 here: ~500 trials a set have a standard error of 0.013), the lowest force
    wins. (The sets lie 20 mm apart: the pooled force smooths over the 5 mm kernel.)"""
    grid = Grid.parse("x=0|20|40,phi=0")
    force = np.array([[90.0], [20.0], [60.0]])
    landscape = Landscape(grid, np.full((3, 1), 0.9), force)
    for seed in range(3):
        config = LearnConfig(budget=1500, round_size=64, tie_margin=0.05)
        learner = run_to_stop(Learner(grid, seed=seed, config=config), landscape, seed)
        assert learner.result()["best"]["x_mm"] == 20.0


def test_a_tie_in_success_needs_comparable_evidence() -> None:
    """Within the tie margin the lower force wins only for a cell with at least tie_evidence
    (3/4) of the best cell's own trials: 14/14 at 10 N does not beat 37/37 at 30 N, 30/30 does;
    with tie_evidence None (recordings made before it) any cell within the margin ties. (The
    cells lie 40 mm apart, so neither pools the other's trials.)"""
    grid = Grid.parse("x=0|40,phi=0")

    def leader(config: LearnConfig, trials_at_40: int) -> float:
        learner = Learner(grid, seed=0, config=config)
        at_0 = [TrialObservation(ActionParams(0.0, 0.0), k, True, 30.0) for k in range(1, 38)]
        at_40 = [
            TrialObservation(ActionParams(40.0, 0.0), k, True, 10.0)
            for k in range(1, trials_at_40 + 1)
        ]
        learner._apply(at_0 + at_40)  # the counts of a run so far, without its rounds
        return float(learner.propose().record["leader"]["x_mm"])

    assert leader(LearnConfig(), 14) == 0.0
    assert leader(LearnConfig(), 30) == 40.0
    assert leader(LearnConfig(tie_evidence=None), 14) == 40.0
    recorded = {k: v for k, v in LearnConfig().to_dict().items() if k != "tie_evidence"}
    assert LearnConfig.from_dict(recorded).tie_evidence is None


def test_the_endgame_race_spends_on_the_leaders_region_and_a_far_rivals() -> None:
    """Two peaks: from the last race_share of the exploring budget on, a round races: its
    record names the rival, more than RACE_FAR kernel widths from the leader, and its even
    slots lie in the leader's region (the cell and its 8 grid neighbours), its odd slots in the
    rival's. Before that, top-two sampling; once verifying, fresh trials at the pick only.
    Without race_share (recordings made before the race) no round races."""
    landscape = synthetic("two peaks", GRID)
    config = LearnConfig(budget=BUDGET)
    assert config.race_share is not None
    learner = run_to_stop(Learner(GRID, seed=4, config=config), landscape, 4)
    hx, hp = config.bandwidth

    # the tests' grid steps: 5 mm, 4 deg
    def within_a_step(c: dict[str, float], centre: dict[str, float]) -> bool:
        return abs(c["x_mm"] - centre["x_mm"]) <= 5 and abs(c["phi_deg"] - centre["phi_deg"]) <= 4

    raced = 0
    for record in learner.records[1:]:
        rival, lead, chosen = record["race_rival"], record["leader"], record["chosen"]
        jsonschema.validate(record, ROUND_SCHEMA)
        if record["trials"] < (1 - config.race_share) * config.explore_budget:
            assert rival is None
        if record["phase"] == "verify":
            assert rival is None and all(c["reason"] == "verification" for c in chosen)
        if rival is None:
            assert not any(c["reason"].startswith("race") for c in chosen)
            continue
        raced += 1
        far = math.hypot(
            (rival["x_mm"] - lead["x_mm"]) / hx, (rival["phi_deg"] - lead["phi_deg"]) / hp
        )
        assert far > RACE_FAR and rival["trials"] > 0
        assert all(c["reason"] == "race: the leader's region" for c in chosen[0::2])
        assert all(c["reason"] == "race: the rival's region" for c in chosen[1::2])
        assert all(within_a_step(c, lead) for c in chosen[0::2])
        assert all(within_a_step(c, rival) for c in chosen[1::2])
    assert raced >= 3
    recorded = {k: v for k, v in config.to_dict().items() if k != "race_share"}
    old = LearnConfig.from_dict(recorded)
    assert old.race_share is None
    before = run_to_stop(Learner(GRID, seed=4, config=old), landscape, 4)
    assert all(r["race_rival"] is None for r in before.records)
    assert not any(c["reason"].startswith("race") for r in before.records for c in r["chosen"])


@pytest.mark.parametrize(
    ("settings", "words"),
    [
        ({"budget": 0}, "budget 0: expected a whole number of trials >= 1"),
        ({"target": 1.5}, "target 1.5: expected a success probability strictly between 0 and 1"),
        ({"target": 0.0}, "target 0.0: expected"),
        ({"confidence": 1.0}, "confidence 1.0: expected a probability strictly between 0 and 1"),
        ({"confidence": 0}, "confidence 0: expected"),
        ({"acquisition": "random"}, "acquisition 'random': expected one of ttts, lucb"),
        ({"tie_evidence": 1.5}, "tie evidence 1.5: expected a share of trials from 0 to 1"),
        ({"race_share": -0.1}, "race share -0.1: expected a share of the budget, 0..1"),
    ],
)
def test_bad_settings_are_one_line_input_errors(settings: dict[str, Any], words: str) -> None:
    with pytest.raises(InputError) as err:
        LearnConfig(**settings)
    assert str(err.value).startswith(words) and "\n" not in str(err.value)


def test_results_it_did_not_ask_for_are_refused() -> None:
    learner = Learner(GRID, seed=1, config=LearnConfig(budget=50))
    plan = learner.propose()
    stray = TrialObservation(ActionParams(0.0, 0.0), 9, True, 10.0)
    with pytest.raises(InputError, match="not requested in round 0"):
        learner.update([stray])
    first = TrialObservation(plan.requests[0].params, 1, True, 10.0)
    learner.update([first])
    with pytest.raises(InputError, match="given twice"):
        learner.update([first])
    with pytest.raises(InputError, match="not a cell of the learner's grid"):
        learner.update([TrialObservation(ActionParams(1.0, 0.0), 1, True)])
    with pytest.raises(InputError, match="not chosen by a learner with seed 2"):
        Learner.replay(GRID, [first, stray], seed=2, config=LearnConfig(budget=50))


def test_the_learner_imports_only_core_and_analysis() -> None:
    """The learner's modules are numbers only; run.py, which drives them on the simulator's
    workers, sits above sim (tests/test_layers.py holds the layers of the whole package)."""
    folder = Path(__file__).parents[2] / "piflog" / "learn"
    allowed = ("piflog.learn", "piflog.model", "piflog.errors", "piflog.analysis")
    for source in (f for f in folder.glob("*.py") if f.name != "run.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            module = node.module if isinstance(node, ast.ImportFrom) else None
            if module and module.startswith("piflog"):
                assert module.startswith(allowed), f"{source.name}: {module}"
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert not alias.name.startswith("piflog") or alias.name.startswith(allowed)
