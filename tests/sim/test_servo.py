"""PBVS in simulation: render the scene camera, detect M1/M2, move the gripper until converged,
then the PiH action, all in one recorded trial."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from piflog.model import ActionParams, Perturbation
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.recording.messages import MarkerDetectionsRecord, PhaseRecord, ServoStepRecord
from piflog.scene import MarkerConfig
from piflog.sim.servo import SimServoResult, log_servo, run_sim_servo
from piflog.sim.trial import TrialResult, TrialSpec, record_trial, run_trial
from piflog.sim.world import Scene
from piflog.vision.detect import MarkerDetector

MARKERS = MarkerConfig(sizes_m={"m3": 0.06})  # the scene's markers file


def record_servo_trial(
    rec: Recorder, scene: Scene, detector: MarkerDetector, spec: TrialSpec, *, start_ns: int
) -> tuple[SimServoResult, TrialResult]:
    """One trial with the servo phase before the action: servo (frames, detections, steps),
    then the action from its start pose, both in one recorded trial."""
    servo = run_sim_servo(scene, detector, start_ns=start_ns)
    result = run_trial(scene, spec, start_ns=servo.end_ns + 1)
    record_trial(
        rec,
        result,
        prelude=lambda trial: log_servo(trial, servo, clahe=detector.settings.clahe),
        start_ns=servo.start_ns,
    )
    return servo, result


@pytest.fixture(scope="module")
def scene():
    with Scene() as s:
        yield s


def test_servo_converges_in_simulation(scene):
    detector = MarkerDetector(MARKERS, scene.intrinsics)
    for offset in ((-0.08, -0.05, 0.02), (0.03, -0.06, 0.02), (-0.05, 0.03, -0.01)):
        run = run_sim_servo(scene, detector, start_offset_m=offset)
        distances = [round(s.distance_m * 1000, 1) for s in run.steps]
        print(
            f"sim servo from {offset}: converged={run.converged} in {run.iterations} "
            f"iterations, true final gripper error {run.final_error_m * 1000:.2f} mm; "
            f"distance (mm) per iteration {distances}"
        )
        assert run.converged and run.iterations <= 15
        assert run.final_error_m < 0.004
        # crate pose updated from the final M2 reading: the crate is where it rests
        crate = scene.crate_pose()
        assert run.crate_pose is not None
        err = [a - b for a, b in zip(run.crate_pose.position_m, crate.position_m, strict=True)]
        assert max(map(abs, err)) < 0.003
    blind = run_sim_servo(scene, detector, blind=True)
    assert blind.converged and blind.crate_pose is None


def test_servo_then_action_recorded_in_one_trial(scene, tmp_path):
    detector = MarkerDetector(MARKERS, scene.intrinsics)
    spec = TrialSpec(ActionParams(3.5, 5.0), rep=1, seed=0, index=0, perturbation=Perturbation())
    path = tmp_path / "servo.mcap"
    with Recorder(
        path, SessionInfo(source="sim", markers=MARKERS.to_dict(), camera=scene.intrinsics)
    ) as rec:
        servo, result = record_servo_trial(rec, scene, detector, spec, start_ns=1_000_000_000)
    ds = open_dataset([path])
    table = ds.trials()
    assert table["trial"].to_list() == [1] and table["success"].to_list() == [
        result.outcome.success
    ]
    start, end = int(table["start_ns"][0]), int(table["end_ns"][0])
    assert start == servo.start_ns
    steps = list(ds.records(path, 1, ServoStepRecord))
    assert len(steps) == servo.iterations and steps[-1].converged and not steps[0].converged
    schemas = Path(__file__).resolve().parents[2] / "schemas"
    schema = json.loads((schemas / "ServoStep.json").read_text())
    for message in steps:
        jsonschema.validate(message.to_json(), schema)
    images = list(ds.messages(path, 1, ["/camera/image"]))
    dets = list(ds.messages(path, 1, ["/piflog/markers/detections"]))
    assert len(images) == len(dets) == len(servo.frames)
    schema = json.loads((schemas / "MarkerDetections.json").read_text())
    for record in ds.records(path, 1, MarkerDetectionsRecord):
        jsonschema.validate(record.to_json(), schema)
    poses = list(ds.messages(path, 1, ["/markers/poses"]))
    assert {tf.child_frame_id for m in poses for tf in m.foxglove.transforms} >= {
        "marker_m1",
        "marker_m2",
    }
    phases = [p.phase for p in ds.records(path, 1, PhaseRecord)]
    assert phases == ["approach", "first_linear", "circular", "second_linear"]
    every = list(ds.messages(path, 1))
    assert all(start <= m.log_time_ns <= end for m in every)
    assert max(m.log_time_ns for m in images) <= servo.end_ns < result.start_ns
