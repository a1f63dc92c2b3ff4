"""A trial's verdict (piflog.sim.trial.verdict) from a final pose and forces, without physics."""

from __future__ import annotations

import numpy as np

from piflog.model import OutcomeLabel, Pose
from piflog.scene import SceneGeometry
from piflog.sim.trial import verdict

GEOM = SceneGeometry()
QUIET = np.zeros(10)


def outcome(bottom_mm: tuple[float, float, float], forces=QUIET, *, gripped: bool = True):
    x, y, z = bottom_mm
    return verdict(
        GEOM,
        Pose((x * 1e-3, y * 1e-3, z * 1e-3)),
        gripped=gripped,
        hole_filtered_n=forces,
        crate_filtered_n=np.zeros_like(forces),
        contact_filtered_n=forces,
        crate_disp_m=0.0012345,
        crate_rot_rad=np.radians(0.5),
    )


def test_inside_the_hole_is_a_success_labelled_by_its_peak_force():
    depth = -GEOM.inside_depth_mm - 1
    clean = outcome((1.0, 0.0, depth))
    assert clean.success and clean.d == OutcomeLabel.SUCCESS_NO_FORCE
    assert clean.reason == "bottom 11.0 mm inside, 1.0 mm off the hole axis"
    assert (clean.crate_disp_mm, clean.crate_rot_deg) == (1.2345, 0.5)
    forces = np.array([0.0, 12.0, 25.0, 3.0])
    scraped = outcome((1.0, 0.0, depth), forces)
    assert scraped.d == OutcomeLabel.SUCCESS_MEDIUM_FORCE and scraped.max_contact_force_n == 25.0


def test_too_shallow_or_off_the_axis_is_stuck():
    off_mm = GEOM.hole_clearance_mm + GEOM.inside_tolerance_mm + 0.1
    for bottom in ((0.0, 0.0, -GEOM.inside_depth_mm + 0.5), (0.0, off_mm, -20.0)):
        stuck = outcome(bottom)
        assert not stuck.success and stuck.d == OutcomeLabel.FAILURE
        assert stuck.reason.startswith("stuck: bottom ")


def test_a_lost_grip_is_d_zero_wherever_the_bottle_ended():
    fell = outcome((0.0, 0.0, -20.0), gripped=False)
    assert not fell.success and fell.d == OutcomeLabel.FELL
    assert fell.reason == "bottle left the gripper"
