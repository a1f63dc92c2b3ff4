"""The action path (piflog.sim.path): pure geometry, and `piflog path`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from piflog.model import ActionParams
from piflog.scene import DriveConfig, SceneGeometry
from piflog.sim.path import PHASES, interference_mm, plan, touch, trajectory

GEOM = SceneGeometry()


def test_straight_insertion_path() -> None:
    path = plan(ActionParams(0.0, 0.0), GEOM)
    start, _, _, final = path.waypoints
    assert [w.phase for w in path.waypoints] == list(PHASES)
    assert start.position_mm == (0.0, 0.0, GEOM.approach_height_mm)
    # fits the opening without touching: the first linear motion goes to the insertion depth
    assert path.touch.kind == "inside"
    assert final.position_mm == pytest.approx((0.0, 0.0, -GEOM.insertion_depth_mm))
    assert all(w.tilt_deg == 0 for w in path.waypoints)


def test_start_is_50_mm_above_the_rim_tilted_by_phi() -> None:
    for x, phi in [(3.5, 5.0), (-10.0, -30.0), (20.0, 44.0)]:
        start = plan(ActionParams(x, phi), GEOM).waypoints[0]
        lowest = start.position_mm[2] - GEOM.bottle_radius_mm * math.sin(math.radians(abs(phi)))
        assert lowest == pytest.approx(50.0)
        assert start.position_mm[0] == x
        assert start.tilt_deg == phi
        q = start.quaternion_xyzw  # rotation about +y by phi: the top leans towards +x
        assert q == pytest.approx(
            (0.0, math.sin(math.radians(phi) / 2), 0.0, math.cos(math.radians(phi) / 2))
        )


def test_touch_kinds_and_contact_geometry() -> None:
    r, big_r = GEOM.bottle_radius_mm, GEOM.hole_radius_mm
    # the low corner lands on the deck beyond the +x edge
    t = touch(3.5, 5.0, GEOM)
    assert t.kind == "corner_on_rim"
    assert t.pivot_x_mm == pytest.approx(3.5 + r * math.cos(math.radians(5)))
    assert t.pivot_z_mm == 0.0
    # the low corner inside, the bottle's +x side touches the +x edge: the edge lies on the side
    t = touch(0.0, 10.0, GEOM)
    assert t.kind == "side_on_edge"
    phi = math.radians(10)
    corner = (0.0 + r * math.cos(phi), t.bottom_z_mm - r * math.sin(phi))
    axis = (math.sin(phi), math.cos(phi))
    to_edge = (big_r - corner[0], 0.0 - corner[1])
    assert abs(to_edge[0] * axis[1] - to_edge[1] * axis[0]) < 1e-9  # edge on the side line
    # the bottom face reaches over the -x edge
    t = touch(-5.0, 5.0, GEOM)
    assert t.kind == "face_on_edge"
    assert (t.pivot_x_mm, t.pivot_z_mm) == (-big_r, 0.0)


def test_circular_motion_is_about_the_pivot() -> None:
    for x, phi in [(0.0, 10.0), (3.5, 5.0), (-5.0, 20.0), (10.0, -44.0)]:
        path = plan(ActionParams(x, phi), GEOM)
        t = path.touch
        before = path.waypoints[1].position_mm
        after = path.waypoints[2].position_mm
        d0 = math.hypot(before[0] - t.pivot_x_mm, before[2] - t.pivot_z_mm)
        d1 = math.hypot(after[0] - t.pivot_x_mm, after[2] - t.pivot_z_mm)
        assert d0 == pytest.approx(d1)
        assert path.waypoints[2].tilt_deg == 0.0
        # the second linear motion is straight down along the hole axis
        final = path.waypoints[3].position_mm
        assert final[0] == after[0] and final[2] <= after[2]


def test_mirror_symmetry() -> None:
    for x, phi in [(3.5, 5.0), (-10.0, 30.0), (0.0, 12.0)]:
        a = plan(ActionParams(x, phi), GEOM)
        b = plan(ActionParams(-x, -phi), GEOM)
        for wa, wb in zip(a.waypoints, b.waypoints, strict=True):
            assert wa.position_mm[0] == pytest.approx(-wb.position_mm[0])
            assert wa.position_mm[2] == pytest.approx(wb.position_mm[2])
            assert wa.tilt_deg == pytest.approx(-wb.tilt_deg)


def test_trajectory_is_continuous_and_ordered() -> None:
    drive = DriveConfig()
    path = plan(ActionParams(-10.0, -30.0), GEOM)
    traj = trajectory(path, drive)
    assert list(np.unique(traj.phase)) == [0, 1, 2, 3]
    assert np.all(np.diff(traj.phase) >= 0)
    step_mm = np.linalg.norm(np.diff(traj.position_m, axis=0), axis=1) * 1000
    assert step_mm.max() <= drive.linear_speed_mm_s * drive.timestep_s * 1.01
    assert traj.position_m[-1] * 1000 == pytest.approx(path.waypoints[3].position_mm)
    assert traj.position_m[0] * 1000 == pytest.approx(path.waypoints[0].position_mm)


def test_interference_zero_inside_positive_when_pressing() -> None:
    assert interference_mm(plan(ActionParams(0.0, 0.0), GEOM), GEOM) == 0.0
    # the straight insertion 10 mm off lands the bottom on the deck and pushes on into it: the
    # overlap is the lateral one, 10 mm less the clearance
    depth = interference_mm(plan(ActionParams(10.0, 0.0), GEOM), GEOM)
    assert depth == pytest.approx(10.0 - GEOM.hole_clearance_mm, abs=0.3)


def test_path_command_json(run_cli) -> None:
    result = run_cli("path", "--x", "3.5", "--phi", "5", "--json")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    data = json.loads(result.stdout)
    assert [w["phase"] for w in data["waypoints"]] == list(PHASES)
    expected = plan(ActionParams(3.5, 5.0), GEOM).to_dicts()
    assert data["waypoints"] == json.loads(json.dumps(expected))
    assert data["touch"] == "corner_on_rim"
    overlap = interference_mm(plan(ActionParams(3.5, 5.0), GEOM), GEOM)
    assert overlap > 0.5 and data["interference_mm"] == round(overlap, 3)
    text = run_cli("path", "--x", "3.5", "--phi", "5")
    assert text.returncode == 0 and "second_linear" in text.stdout
    assert f"overlaps the crate deck by {overlap:.1f} mm" in text.stdout
    inside = run_cli("path", "--x", "0", "--phi", "0")
    assert inside.stdout.rstrip().endswith("clear of the crate deck"), inside.stdout
    bad = run_cli("path", "--x", "abc", "--phi", "5")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
