"""The simulated trial against the geometry and the paper's sensitivities (real pybullet)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from piflog.model import ActionParams, Axis, BodyPerturbation, OutcomeLabel, Perturbation
from piflog.scene import NoiseModel, SceneConfig
from piflog.sim.path import interference_mm, plan
from piflog.sim.trial import TrialResult, TrialSpec, run_trial
from piflog.sim.world import Scene


@pytest.fixture(scope="module")
def scene():
    with Scene() as s:
        yield s


@pytest.fixture(scope="module")
def crate_pivot_scene():
    with Scene(SceneConfig(noise=NoiseModel(crate_pivot="crate"))) as s:
        yield s


def run(scene: Scene, x: float, phi: float, crate: BodyPerturbation | None = None) -> TrialResult:
    pert = Perturbation(crate=crate or BodyPerturbation())
    spec = TrialSpec(ActionParams(x, phi), rep=1, seed=0, index=0, perturbation=pert)
    return run_trial(scene, spec, start_ns=0, ground_truth=False)


def peak_n(result: TrialResult) -> float:
    """The hole's peak force, which every simulated trial has."""
    force = result.outcome.max_hole_force_n
    assert force is not None, result.outcome
    return force


def geometric_verdict(x: float, phi: float, scene: Scene) -> bool | None:
    """What the path and the clearance say, computed here from the path's waypoints and the
    swept outline: True (clear success), False (clear failure), None (too close to call)."""
    g = scene.geom
    path = plan(ActionParams(x, phi), g)
    off = abs(path.upright_x_mm) - g.hole_clearance_mm  # > 0: upright bottle overlaps the rim
    press = interference_mm(path, g)
    if off <= 1e-9 and press <= 1e-9:  # touching the wall at most (the tilted paths end so)
        return True
    if off > 2.0 or press > 2.0:
        return False
    return None


# cells across the map: inside the band (straight, tilted both ways, the wide part at large
# |phi|) and outside it (lands on the rim, face on the near edge, far off)
CELLS = [
    (0.0, 0.0),
    (0.0, 10.0),
    (0.0, -24.0),
    (-5.0, -40.0),
    (10.0, 44.0),
    (5.0, 0.0),
    (-10.0, 4.0),
    (15.0, 20.0),
    (-20.0, -30.0),
    (30.0, -10.0),
]


def test_noise_free_success_band_matches_geometry(scene: Scene) -> None:
    verdicts = {cell: geometric_verdict(*cell, scene) for cell in CELLS}
    assert None not in verdicts.values(), verdicts  # the chosen cells are clear-cut
    assert sum(bool(v) for v in verdicts.values()) >= 4
    assert sum(not v for v in verdicts.values()) >= 4
    for (x, phi), expected in verdicts.items():
        outcome = run(scene, x, phi).outcome
        assert outcome.success is expected, (x, phi, outcome)


def jam_threshold(
    scene: Scene, values: list[float], make: Callable[[float], BodyPerturbation]
) -> float:
    """The first value at which the straight insertion fails; every value below succeeds."""
    results = [(v, bool(run(scene, 0.0, 0.0, make(v)).outcome.success)) for v in values]
    failing = [v for v, ok in results if not ok]
    assert failing, results
    first = failing[0]
    assert all(ok for v, ok in results if v < first), results
    assert all(not ok for v, ok in results if v >= first), results  # no success beyond
    return first


def test_straight_insertion_jams_at_about_2_5_mm_lateral(scene: Scene) -> None:
    values = [2.0 + 0.125 * i for i in range(10)]  # 2.0 .. 3.125 mm
    for sign in (1, -1):

        def lateral(v: float, s: int = sign) -> BodyPerturbation:  # mypy types no lambda default
            return BodyPerturbation(pos_axis="x", pos_mm=s * v)

        t = jam_threshold(scene, values, lateral)
        assert abs(t - 2.5) <= 0.2 * 2.5, t


@pytest.mark.parametrize("axis", ["y", "z"])  # pitch and yaw about the crate's own origin
def test_straight_insertion_jams_at_about_0_8_deg_pitch_yaw_about_the_crate_origin(
    crate_pivot_scene: Scene, axis: Axis
) -> None:
    """Turned about the crate origin, 187.5 mm away, the corner hole also moves sideways: the
    paper's 0.8 deg sensitivity (measured 0.8-1.0 deg; docs/parts/fidelity.md)."""
    values = [0.5 + 0.1 * i for i in range(9)]  # 0.5 .. 1.3 deg
    t = jam_threshold(
        crate_pivot_scene, values, lambda v: BodyPerturbation(rot_axis=axis, rot_deg=v)
    )
    assert abs(t - 0.8) <= 0.5 * 0.8, t


def test_straight_insertion_tolerates_degrees_of_tilt_about_the_hole(scene: Scene) -> None:
    """Turned about the hole's own centre (the default pivot) the hole stays where it was and
    only tilts: the straight insertion jams only beyond ~5 deg of pitch, and the round hole's
    yaw never matters (measured: 5.6-16 deg pitch/roll; docs/parts/fidelity.md)."""
    values = [1.0, 2.0, 3.0, 4.0, 20.0]
    pitch = jam_threshold(scene, values, lambda v: BodyPerturbation(rot_axis="y", rot_deg=v))
    assert pitch == 20.0
    assert run(scene, 0.0, 0.0, BodyPerturbation(rot_axis="z", rot_deg=20.0)).outcome.success


def test_forces_grade_failure_above_scraping_above_clean(scene: Scene) -> None:
    clean = run(scene, 0.0, 0.0)
    scraping = [run(scene, 0.0, phi) for phi in (10.0, 20.0, -30.0)]
    failing = run(scene, -5.0, 5.0)
    assert clean.outcome.success and clean.outcome.d == OutcomeLabel.SUCCESS_NO_FORCE
    assert clean.outcome.max_hole_force_n == 0.0
    assert not failing.outcome.success and failing.outcome.d == OutcomeLabel.FAILURE
    for s in scraping:  # the tilted path ends with the bottle against the far wall
        o = s.outcome
        assert o.success
        assert peak_n(clean) < peak_n(s) < peak_n(failing)
        assert o.d in (OutcomeLabel.SUCCESS_SMALL_FORCE, OutcomeLabel.SUCCESS_MEDIUM_FORCE)
    # newtons from the contact reports, finite and near the drive's press (not 0-or-limit)
    f = peak_n(failing)
    assert 60.0 < f < 200.0
    for r in [clean, failing, *scraping]:
        assert np.isfinite(r.hole_n).all() and np.isfinite(r.crate_n).all()
        assert len(r.hole_n) == len(r.t_ns)


def test_force_grades_with_how_far_the_path_presses(scene: Scene) -> None:
    """A jam's force is the drive's spring pressed by the rest of the path: the same bottle
    landing on the rim with less of the path left gives a smaller force, not one limit."""
    deep = run(scene, 5.0, 0.0)
    # the crate 15 mm lower than the robot believes: the path presses 15 mm less past the rim
    shallow = run(scene, 5.0, 0.0, BodyPerturbation(pos_axis="z", pos_mm=-15.0))
    assert not deep.outcome.success and not shallow.outcome.success
    assert 20.0 < peak_n(shallow) < 0.8 * peak_n(deep)


def test_the_filter_and_the_raw_series(scene: Scene) -> None:
    r = run(scene, 3.5, 5.0)
    window = round(scene.drive.force_filter_ms / 1000 / scene.drive.timestep_s)
    k = int(np.argmax(r.hole_n))
    lo = max(0, k - window + 1)
    assert r.hole_filtered_n[k] == pytest.approx(r.hole_n[lo : k + 1].mean())
    assert r.outcome.max_hole_force_n == pytest.approx(r.hole_filtered_n.max(), abs=1e-3)
    assert "moving_average_20ms" in r.filter
    assert r.outcome.crate_disp_mm is not None and math.isfinite(r.outcome.crate_disp_mm)


def test_hooks_for_servoing(scene: Scene) -> None:
    """What the vision part's closed loop uses: render, intrinsics, incremental arm steps."""
    from piflog import transforms as tf
    from piflog.model import Pose

    scene.reset()
    start = tf.compose(scene.hole_rest, Pose((0.0, 0.0, 0.25)))  # gripper 250 mm above the rim
    scene.hold(start, Pose((0.0, 0.0, 0.0)))
    img, t = scene.render(time_ns=123)
    k = scene.intrinsics
    assert img.shape == (k.height, k.width, 3) and img.dtype == np.uint8 and t == 123
    assert k.matrix[0, 0] == pytest.approx(scene.camera.focal_px)
    for _ in range(3):
        end = scene.move_gripper((0.01, -0.005, 0.0), duration_s=0.1)
    assert end.position_m == pytest.approx(np.add(start.position_m, (0.03, -0.015, 0.0)))
    assert scene.gripper_pose() == end
    for _ in range(24):  # let the spring settle on the last set point
        scene.move_gripper((0.0, 0.0, 0.0), duration_s=1 / 240)
    bottle = scene.bottle_pose()
    expected = tf.compose(end, Pose((0.0, 0.0, -scene.geom.grip_height_mm / 1000)))
    assert math.dist(bottle.position_m, expected.position_m) < 0.001  # follows within 1 mm
    truth = scene.ground_truth(scene.gripper_pose())
    assert truth["marker_m1"].position_m == pytest.approx(
        tf.compose(end, scene.marker_offsets()["m1"][1]).position_m
    )
