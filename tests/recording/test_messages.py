"""The typed records of piflog's JSON channels (piflog/recording/messages/): each round
trips through its bytes, writes exactly the bytes piflog wrote before, matches its schema file
(field names, required fields, JSON types), and reports a damaged or wrong-typed message as
damage of the known kind (``schema``), never as a bug."""

from __future__ import annotations

import json
import types
import typing
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import orjson
import pytest

from piflog.learn.learner import Learner
from piflog.learn.run import round_record
from piflog.model import (
    ActionParams,
    BodyPerturbation,
    CameraIntrinsics,
    Grid,
    OutcomeLabel,
    Perturbation,
    TrialOutcome,
)
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.recording import channels as ch
from piflog.recording import messages as m
from piflog.recording.mcap.damage import DamageError
from piflog.recording.recordfile import open_reader
from piflog.recording.warnings import UndecodableWarning
from piflog.scene import NoiseModel

V1 = Path(__file__).resolve().parents[1] / "data" / "recording-v1"
CAMERA = CameraIntrinsics(640, 480, (500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0))


def examples() -> list[m.JsonRecord]:
    """A record of every channel, optional parts given and left out."""
    noise = NoiseModel().sample(np.random.default_rng(7))
    t = np.arange(5, dtype=np.int64) * 1000 + 10**9
    f = np.round(np.linspace(0.0, 3.0, 5), 4)
    plan = Learner(Grid.parse("x=0|5,phi=0|4"), seed=1).propose()
    return [
        SessionInfo(
            source="sim",
            seed=3,
            grid=Grid.coarse(),
            reps=2,
            noise=NoiseModel(),
            scene={"geometry": {"hole_mm": 80.0}, "tuple": (1, 2)},
            markers={"size_m": 0.05},
            camera=CAMERA,
            notes="n",
            shard=0,
            extra={"format": "piflog.sweep/1", "base_ns": np.int64(5)},
            created_ns=123,
        ).to_record(),
        SessionInfo(source="real", created_ns=1).to_record(),
        m.TrialStartRecord(
            trial=1,
            key="x=0,phi=0,rep=1",
            x_mm=0.0,
            phi_deg=4.5,
            rep=1,
            seed=99,
            blind=False,
            perturbation=noise,
            path=(
                m.PathPoint(phase="approach", position_m=(0, 0, 0.1), quaternion_xyzw=(0, 0, 0, 1)),
            ),
            start_ns=10**9,
        ),
        m.TrialStartRecord(trial=2, key="k", x_mm=1, phi_deg=2, rep=3, blind=True, start_ns=5),
        m.PhaseRecord(trial=1, phase="approach", index=0, start_ns=1, end_ns=2),
        m.OutcomeRecord.of(
            1,
            TrialOutcome(True, OutcomeLabel(4), max_contact_force_n=np.float64(2.5), reason="ok"),
            start_ns=1,
            end_ns=9,
        ),
        m.OutcomeRecord.of(
            2, TrialOutcome(None, None, d_suggested=OutcomeLabel(3)), start_ns=1, end_ns=9
        ),
        m.LabelRecord(trial=1, d=3, note="é", recording="s.mcap", labelled_ns=5),
        m.ContactForceRecord(
            trial=1,
            t_ns=t,
            hole_n=f,
            crate_n=f,
            hole_filtered_n=f,
            crate_filtered_n=f,
            filter="moving_average_20",
            contact_n=f,
            contact_filtered_n=f,
        ),
        m.ContactForceRecord(
            trial=1,
            t_ns=t,
            hole_n=f,
            crate_n=f,
            hole_filtered_n=f,
            crate_filtered_n=f,
            filter="moving_average_20",
        ),
        m.WrenchRecord(
            trial=1,
            t_ns=t,
            fx_n=f,
            fy_n=f,
            fz_n=f,
            tx_nm=f,
            ty_nm=f,
            tz_nm=f,
            contact_n=f,
            contact_filtered_n=f,
            frame_id="base",
            filter="moving_average_20ms_causal",
            joint_positions_rad=np.round(np.ones((5, 6)) / 3, 6),
        ),
        m.MarkerDetectionsRecord(
            trial=1,
            frame=0,
            image_ns=7,
            detections=(
                m.DetectedMarker(id=1, name="m1", corners_px=((1, 2), (3, 2), (3, 4), (1, 4))),
                m.DetectedMarker(
                    id=2,
                    name="marker_m2",
                    corners_px=((1.5, 2), (3, 2), (3, 4), (1, 4)),
                    size_m=0.05,
                    position_m=(0.0, 0.1, 0.5),
                    quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
                    reprojection_error_px=0.1,
                    alt_reprojection_error_px=None,
                    ambiguity_ratio=2.5,
                ),
            ),
        ),
        m.ServoStepRecord(trial=1, iteration=0, distance_m=0.1, converged=False),
        m.ServoStepRecord(
            trial=1,
            iteration=1,
            distance_m=0.1,
            error_position_m=(0.1, 0, 0),
            error_angle_deg=1.0,
            step_position_m=(0.01, 0, 0),
            gain=0.5,
            converged=True,
        ),
        round_record(plan.record),
    ]


EXAMPLES = examples()


def test_every_channel_has_a_record_and_every_record_an_example() -> None:
    json_channels = {c.topic for c in ch.ALL if c.is_json}
    assert set(m.RECORD_BY_TOPIC) == json_channels
    assert {type(r) for r in EXAMPLES} == set(m.RECORD_TYPES)


@pytest.mark.parametrize("record", EXAMPLES, ids=lambda r: type(r).__name__)
def test_a_record_round_trips_through_its_bytes(record: m.JsonRecord) -> None:
    data = record.encode()
    again = type(record).decode(data)
    assert again.encode() == data
    if type(record).__eq__ is not object.__eq__:  # the array records compare by their bytes
        assert again == type(record).decode(data)
    # valid against the schema file, and an unknown field (a later version's) is ignored
    jsonschema.Draft202012Validator(record.schema()).validate(json.loads(data))
    extra = {**json.loads(data), "added_later": {"x": [1, 2]}}
    assert type(record).from_json(extra).encode() == data


def _old_json(payload: dict[str, Any]) -> bytes:
    """piflog's JSON encoding before the records (session.encode_json)."""
    return json.dumps(m.plain_json(payload), separators=(",", ":"), allow_nan=False).encode()


def test_the_bytes_are_those_written_before() -> None:
    """Each record encodes as the writer encoded its dict before (same keys, same order)."""
    session, _, start, *_ = EXAMPLES
    assert isinstance(session, m.SessionRecord) and isinstance(start, m.TrialStartRecord)
    info = SessionInfo(source="sim", seed=3, grid=Grid.coarse(), noise=NoiseModel(),
                       camera=CAMERA, extra={"a": (1, 2)}, created_ns=5)  # fmt: skip
    old_session = {
        "session_id": info.session_id, "piflog_version": info.to_record().piflog_version,
        "source": "sim", "created_ns": 5, "seed": 3, "grid": Grid.coarse().to_dict(),
        "reps": None, "noise": NoiseModel().to_dict(), "scene": None, "markers": None,
        "camera": CAMERA.to_dict(), "blind": False, "notes": "", "shard": None,
        "extra": {"a": [1, 2]},
    }  # fmt: skip
    assert info.to_record().encode() == _old_json(old_session)
    assert start.perturbation is not None and start.path is not None
    old_start = {
        "trial": 1, "key": start.key, "x_mm": 0.0, "phi_deg": 4.5, "rep": 1, "seed": 99,
        "blind": False, "perturbation": start.perturbation.to_dict(),
        "path": [{"phase": "approach", "position_m": [0, 0, 0.1], "quaternion_xyzw": [0, 0, 0, 1]}],
        "start_ns": 10**9,
    }  # fmt: skip
    assert start.encode() == _old_json(old_start)
    outcome = TrialOutcome(True, OutcomeLabel(2), 1.5, np.float64(2.0), 3.0, 0.1, 0.2, "r",
                           OutcomeLabel(3))  # fmt: skip
    record = m.OutcomeRecord.of(4, outcome, start_ns=1, end_ns=2)
    assert record.encode() == _old_json(
        {"trial": 4, **outcome.to_dict(), "start_ns": 1, "end_ns": 2}
    )
    label: dict[str, Any] = {"trial": 1, "d": 3, "note": "é", "recording": "s.mcap",
                             "labelled_ns": 5}  # fmt: skip
    assert m.LabelRecord(**label).encode() == json.dumps(label).encode()  # the sidecar's own
    wrench = next(r for r in EXAMPLES if isinstance(r, m.WrenchRecord))
    old_wrench = {name: getattr(wrench, name) for name in (
        "trial", "t_ns", "fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm", "contact_n",
        "contact_filtered_n", "frame_id", "filter", "joint_positions_rad")}  # fmt: skip
    assert wrench.encode() == orjson.dumps(old_wrench, option=orjson.OPT_SERIALIZE_NUMPY)
    plan = Learner(Grid.parse("x=0|5,phi=0|4"), seed=1).propose()
    assert round_record(plan.record).encode() == _old_json(plan.record)
    servo = {"trial": 1, "iteration": 1, "distance_m": 0.1, "error_position_m": [0.001, 0, 0.002],
             "error_angle_deg": 0.2, "converged": False}  # fmt: skip
    assert m.ServoStepRecord.from_json(servo).encode() == _old_json(servo)


def test_recordings_made_before_re_encode_to_their_own_bytes() -> None:
    """Every JSON message of the fixture recorded by older code (tests/data/recording-v1/),
    labels included, decodes to a record that encodes to the very bytes stored."""
    seen: set[str] = set()
    for path in sorted(V1.rglob("*.mcap")):
        with open_reader(path) as rec:
            for raw in rec.messages():
                record_type = m.RECORD_BY_TOPIC.get(raw.topic)
                if record_type is not None:
                    assert record_type.decode(raw.data).encode() == raw.data, raw.topic
                    seen.add(raw.topic)
    assert seen == {c.topic for c in ch.ALL if c.is_json} - {ch.LEARN_ROUND.topic}


# --------------------------------------------------------------------------- the schema files


def _json_types(annotation: Any) -> set[str]:
    """The JSON types a field's annotation allows."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return set().union(*(_json_types(a) for a in typing.get_args(annotation)))
    if origin is typing.Literal:
        return {"enum"}
    if annotation is type(None):
        return {"null"}
    simple = {int: "integer", float: "number", str: "string", bool: "boolean"}
    if annotation in simple:
        return {simple[annotation]}
    if origin in (tuple, list) or annotation is np.ndarray:
        return {"array"}
    if origin is dict or is_dataclass(annotation):
        return {"object"}
    raise AssertionError(f"no JSON type for {annotation!r}")


def _schema_types(prop: dict[str, Any], schema: dict[str, Any]) -> set[str] | None:
    """The JSON types a schema property allows (None: any); an enum counts as enum (+ null)."""
    if "enum" in prop:
        return {"enum"} | ({"null"} if None in prop["enum"] else set())
    if "type" in prop:
        t = prop["type"]
        return set(t) if isinstance(t, list) else {t}
    if "$ref" in prop:
        return _schema_types(schema["$defs"][prop["$ref"].rsplit("/", 1)[1]], schema)
    if "oneOf" in prop:
        found = [_schema_types(p, schema) for p in prop["oneOf"]]
        return None if None in found else set().union(*found)  # type: ignore[arg-type]
    return None


def _check(cls: type, props: dict[str, Any], required: set[str], schema: dict[str, Any]) -> None:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    assert set(names) == set(props), cls.__name__
    no_default = {
        f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING
    }
    assert no_default == required, cls.__name__
    for name in names:
        wanted = _schema_types(props[name], schema)
        got = _json_types(hints[name])
        if name not in required and wanted is not None and "null" not in wanted:
            got -= {"null"}  # None: the optional field is left out, not written as null
        if "integer" in got and wanted is not None and "number" in wanted:
            wanted |= {"integer"}
        if "string" in got and wanted is not None and "enum" in wanted:
            # a string field may hold a schema's enum (a later version may add values)
            assert all(isinstance(v, str | None) for v in props[name]["enum"])
            wanted = (wanted - {"enum"}) | {"string"}
        if wanted is not None:
            assert got == wanted, (cls.__name__, name, got, wanted)


@pytest.mark.parametrize("record_type", m.RECORD_TYPES, ids=lambda r: r.__name__)
def test_a_record_has_the_fields_required_fields_and_types_of_its_schema(
    record_type: type[m.JsonRecord],
) -> None:
    schema = record_type.schema()
    assert schema["$id"] == record_type.CHANNEL.schema
    _check(record_type, schema["properties"], set(schema["required"]), schema)


def test_the_nested_records_match_their_schema_parts() -> None:
    start = m.TrialStartRecord.schema()["properties"]
    body = start["perturbation"]["properties"]["crate"]
    assert [f.name for f in fields(BodyPerturbation)] == list(body["properties"])
    assert [f.name for f in fields(Perturbation)] == list(start["perturbation"]["properties"])
    item = m.MarkerDetectionsRecord.schema()["properties"]["detections"]["items"]
    _check(m.DetectedMarker, item["properties"], set(item["required"]), item)
    session = m.SessionRecord.schema()["properties"]
    assert [f.name for f in fields(Grid)] == list(session["grid"]["properties"])
    assert [f.name for f in fields(NoiseModel)] == list(session["noise"]["properties"])


# --------------------------------------------------------------------------- damage


def _wrong_value(prop: dict[str, Any], schema: dict[str, Any]) -> Any:
    """A value of a JSON type the property does not allow."""
    allowed = _schema_types(prop, schema) or set()
    return 5 if {"string", "enum"} & allowed else "x"


@pytest.mark.parametrize("record", EXAMPLES, ids=lambda r: type(r).__name__)
def test_a_missing_or_wrong_typed_field_is_damage_of_the_schema_kind(
    record: m.JsonRecord,
) -> None:
    record_type = type(record)
    schema = record_type.schema()
    data = json.loads(record.encode())
    for name in schema["required"]:
        missing = {k: v for k, v in data.items() if k != name}
        with pytest.raises(m.Undecodable, match=name):
            record_type.from_json(missing)
        wrong = {**data, name: _wrong_value(schema["properties"][name], schema)}
        with pytest.raises(m.Undecodable, match=name) as caught:
            record_type.decode(json.dumps(wrong))
        assert isinstance(caught.value, DamageError) and caught.value.kind == "schema"
    for payload in (b"{not json", b"[1, 2]", b'"text"', b"\xff\xfe"):
        with pytest.raises(m.Undecodable, match=record_type.CHANNEL.topic):
            record_type.decode(payload)


def test_a_wrong_typed_record_in_a_recording_is_a_warning_not_an_error(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with Recorder(path, SessionInfo(source="real", created_ns=1)) as rec:
        for n in (1, 2):
            with rec.trial(ActionParams(0, n), time_ns=n * 10**9) as t:
                t.log_phase("servo", index=0, start_ns=n * 10**9 + 1, end_ns=n * 10**9 + 2)
                if n == 2:  # a phase, then an outcome, whose fields do not fit their schema
                    bad = b'{"trial":2,"phase":7,"index":0,"start_ns":1,"end_ns":2}'
                    t._log(ch.PHASE, bad, n * 10**9 + 3)
                    bad = b'{"trial":2,"success":"yes","d":1,"start_ns":1,"end_ns":2}'
                    t._log(ch.OUTCOME, bad, n * 10**9 + 5)
                else:
                    t.set_outcome(TrialOutcome(True, OutcomeLabel(5)), end_ns=n * 10**9 + 5)
    ds = open_dataset(path)
    assert ds.trials()["trial"].to_list() == [1]  # trial 2 has no outcome that reads
    assert ds.trials(include_incomplete=True)["trial"].to_list() == [1, 2]
    phases = [msg.data for msg in ds.messages(path, 2, [ch.PHASE.topic])]
    assert phases == [m.PhaseRecord(trial=2, phase="servo", index=0, start_ns=2 * 10**9 + 1,
                                    end_ns=2 * 10**9 + 2)]  # fmt: skip
    # each undecodable record is a warning where it is read (the trial table came from the
    # trial summary, which the recorder wrote with trial 2 incomplete)
    assert list(ds.messages(path, 2, [ch.OUTCOME.topic])) == []
    undecodable = [w for w in ds.warnings if isinstance(w, UndecodableWarning)]
    assert len(undecodable) == 2
    assert "phase 7" in undecodable[0].text and "success 'yes'" in undecodable[1].text
