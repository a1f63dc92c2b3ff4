"""The experiment's vocabulary: parameter sets, grids, noise, seeds, labels."""

from __future__ import annotations

import numpy as np
import pytest

from piflog.errors import InputError
from piflog.model import (
    AXES,
    D_THRESHOLDS_N,
    ActionParams,
    Grid,
    OutcomeLabel,
    TrialOutcome,
    label_for,
    trial_seed,
)
from piflog.scene import NoiseModel


def test_params_parse_and_print_round_trip():
    p = ActionParams.parse("x=3.5,phi=5")
    assert p == ActionParams(3.5, 5.0)
    assert str(p) == "x=3.5,phi=5"
    assert ActionParams.parse(" phi=-44 , x=-30 ") == ActionParams(-30.0, -44.0)
    assert ActionParams.parse(str(ActionParams(-12.25, 0.5))) == ActionParams(-12.25, 0.5)


@pytest.mark.parametrize(
    "text", ["", "x=3.5", "x=3.5,phi=", "x=a,phi=5", "x=1,y=2", "x=1,x=2,phi=3", "3.5,5"]
)
def test_params_parse_rejects(text):
    with pytest.raises(InputError, match="parameter set"):
        ActionParams.parse(text)


def test_paper_grid_is_13_by_45():
    g = Grid.paper()
    assert g.shape == (13, 45) and len(g) == 585 and len(g) * 5 == 2925
    assert g.x_mm[0] == -30 and g.x_mm[-1] == 30 and g.x_mm[1] - g.x_mm[0] == 5
    assert g.phi_deg[0] == -44 and g.phi_deg[-1] == 44 and g.phi_deg[1] - g.phi_deg[0] == 2
    assert Grid.parse("x=-30:30:5,phi=-44:44:2") == g
    assert Grid.parse("paper") == g


def test_coarse_grid_is_7_by_12():
    g = Grid.coarse()
    assert g.shape == (7, 12)
    assert g.x_mm == (-30, -20, -10, 0, 10, 20, 30)
    assert g.phi_deg[0] == -44 and g.phi_deg[-1] == 44
    assert Grid.parse("coarse") == g


def test_grid_spec_forms():
    one = Grid.parse("x=3.5,phi=5")
    assert one.cells() == [ActionParams(3.5, 5.0)]
    mixed = Grid.parse("x=-10|0|3.5,phi=-30:30:10")
    assert mixed.x_mm == (-10.0, 0.0, 3.5)
    assert mixed.phi_deg == (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
    assert mixed.cells()[:2] == [ActionParams(-10.0, -30.0), ActionParams(-10.0, -20.0)]


def test_grid_cell_of_a_set():
    grid = Grid.parse("x=-10|0|3.5,phi=-30:30:10")
    assert grid.cell(ActionParams(3.5, -20.0)) == (2, 1)
    assert grid.cell(ActionParams(3.5004, -20.0)) == (2, 1)  # to the thousandth, as trial_seed
    assert grid.cell(ActionParams(3.501, -20.0)) is None
    assert grid.cell(ActionParams(0.0, 35.0)) is None
    a, b = grid.cell(ActionParams(0.0, 30.0)) or (-1, -1)
    assert grid.cells()[a * len(grid.phi_deg) + b] == ActionParams(0.0, 30.0)  # x-major


def test_grid_range_includes_stop_only_when_a_step_lands_on_it():
    assert Grid.parse("x=0:10:5,phi=0").x_mm == (0.0, 5.0, 10.0)
    assert Grid.parse("x=0:9:5,phi=0").x_mm == (0.0, 5.0)  # never past STOP
    # decimal steps land exactly (no float drift dropping the last value)
    assert Grid.parse("x=0:0.3:0.1,phi=0").x_mm == (0.0, 0.1, 0.2, 0.3)


@pytest.mark.parametrize(
    "spec",
    [
        "x=0:10,phi=0",  # two parts
        "x=0:10:0,phi=0",  # zero step
        "x=0:10:-1,phi=0",  # negative step
        "x=10:0:1,phi=0",  # STOP < START
        "x=a,phi=0",
        "x=1|1,phi=0",  # a value twice
        "x=nan,phi=0",
        "x=0:100000:1,phi=0",  # too many values
        "x=1",
        "y=1,phi=2",
        "huge",
    ],
)
def test_bad_grid_specs_are_input_errors(spec):
    with pytest.raises(InputError, match="grid spec"):
        Grid.parse(spec)


def test_noise_model_defaults_are_the_papers_sigmas():
    n = NoiseModel()
    assert (n.crate_pos_sigma_mm, n.crate_rot_sigma_deg) == (3.5, 3.0)
    assert (n.bottle_pos_sigma_mm, n.bottle_rot_sigma_deg) == (1.0, 0.5)


def test_noise_draws_are_reproducible_and_follow_the_sigmas():
    n = NoiseModel()
    a = n.sample(np.random.default_rng(42))
    b = n.sample(np.random.default_rng(42))
    assert a == b
    assert a != n.sample(np.random.default_rng(43))
    draws = [n.sample(np.random.default_rng(s)) for s in range(2000)]
    crate_pos = np.array([d.crate.pos_mm for d in draws])
    bottle_rot = np.array([d.bottle.rot_deg for d in draws])
    assert abs(crate_pos.std() - 3.5) < 0.25
    assert abs(bottle_rot.std() - 0.5) < 0.04
    axes = [d.crate.pos_axis for d in draws]
    assert {ax: axes.count(ax) > 550 for ax in AXES} == {"x": True, "y": True, "z": True}
    none = NoiseModel.none().sample(np.random.default_rng(1))
    assert none.crate.pos_mm == 0 and none.bottle.rot_deg == 0


def test_trial_seed_depends_on_its_inputs_only():
    cells = Grid.coarse().cells()
    forward = {(c, r): trial_seed(7, c, r) for c in cells for r in (1, 2)}
    backward = {(c, r): trial_seed(7, c, r) for c in reversed(cells) for r in (2, 1)}
    assert forward == backward
    assert len(set(forward.values())) == len(forward)  # no two trials share noise
    assert trial_seed(7, cells[0], 1) != trial_seed(8, cells[0], 1)
    # the same cell of another grid gets the same seed
    assert trial_seed(7, ActionParams(-30.0, -44.0), 1) == forward[(cells[0], 1)]


def test_outcome_label_meanings_and_parsing():
    assert [int(d) for d in OutcomeLabel] == [0, 1, 2, 3, 4, 5]
    assert not OutcomeLabel.FELL.is_success and not OutcomeLabel.FAILURE.is_success
    assert all(OutcomeLabel(d).is_success for d in (2, 3, 4, 5))
    assert OutcomeLabel.parse("4") is OutcomeLabel.SUCCESS_SMALL_FORCE
    for bad in ("6", "-1", "2.5", "x", ""):
        with pytest.raises(InputError, match=r"0\.\.5"):
            OutcomeLabel.parse(bad)


def test_trial_outcome_dict_round_trip():
    o = TrialOutcome(
        True,
        OutcomeLabel.SUCCESS_MEDIUM_FORCE,
        max_hole_force_n=41.5,
        max_crate_force_n=3.0,
        max_contact_force_n=42.0,
        crate_disp_mm=0.8,
        crate_rot_deg=0.1,
        reason="seated",
    )
    assert TrialOutcome.from_dict(o.to_dict()) == o
    assert o.to_dict()["d"] == 3
    assert o.to_dict()["max_contact_force_n"] == 42.0


def test_label_for_grades_successes_by_contact_force():
    assert label_for(True, 0.5) is OutcomeLabel.SUCCESS_NO_FORCE
    assert label_for(True, 1.0) is OutcomeLabel.SUCCESS_SMALL_FORCE
    assert label_for(True, 9.9) is OutcomeLabel.SUCCESS_SMALL_FORCE
    assert label_for(True, 10.0) is OutcomeLabel.SUCCESS_MEDIUM_FORCE
    assert label_for(True, 40.0) is OutcomeLabel.SUCCESS_BIG_FORCE
    assert label_for(False, 0.0) is OutcomeLabel.FAILURE
    assert label_for(True, 0.0, gripped=False) is OutcomeLabel.FELL
    assert D_THRESHOLDS_N == (1.0, 10.0, 40.0)
