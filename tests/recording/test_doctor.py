"""piflog doctor: damage found where it is, and --recover salvages everything intact."""

from __future__ import annotations

import hashlib
import io
import json
import random
import struct
import zlib
from pathlib import Path

import jsonschema
import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Footer, SummaryOffset
from mcap.stream_reader import StreamReader
from recording_samples import SECOND, killed_recording, session, write_recording

from piflog.errors import NotARecordingError, RecordingExistsError
from piflog.model import OutcomeLabel
from piflog.recording import Label, Recorder, add_labels, open_dataset
from piflog.recording import channels as ch
from piflog.recording.doctor import Finding, _compiled, check_recording
from piflog.recording.mcap.chunks import chunk_topics
from piflog.recording.recordfile import open_reader
from piflog.recording.recover import recover_recording
from piflog.recording.session import SESSION_METADATA
from piflog.recording.sidecar import sidecar_path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def same_table(a: Path, b: Path, **kw: bool) -> bool:
    ta = open_dataset(a).trials(**kw).drop("file")
    tb = open_dataset(b).trials(**kw).drop("file")
    return ta.height > 0 and ta.equals(tb)


def summary_of(path: Path):
    with open_reader(path) as rec:
        summary = rec.summary
    assert summary is not None
    return summary


def test_a_clean_recording_is_clean(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    report = check_recording(path)
    assert not report.damaged and report.findings == [] and report.indexed
    summary = summary_of(path)
    assert report.chunks_checked == len(summary.chunk_indexes)
    assert summary.statistics is not None
    assert report.messages_checked == summary.statistics.message_count


def test_a_killed_recording_is_damage_and_recovers_to_the_same_trial_table(tmp_path):
    path = tmp_path / "killed.mcap"
    ended = killed_recording(path, "kill-doctor", after=3)
    before = digest(path)
    report = check_recording(path)
    assert report.damaged and not report.indexed
    assert any("no footer" in f.problem for f in report.findings)
    assert any("trial(s) began and have no outcome" in n for n in report.notes)  # trial 2

    out = tmp_path / "recovered.mcap"
    report2, recovery = recover_recording(path, out)
    assert report2.findings == report.findings
    assert digest(path) == before  # the input is never modified
    assert recovery.out == out and recovery.messages == report.messages_checked
    fixed = check_recording(out)
    assert not fixed.damaged and fixed.indexed
    assert same_table(path, out) and same_table(path, out, include_incomplete=True)
    assert open_dataset(out).trials().height == ended - 1
    ds = open_dataset(out)
    assert ds.warnings == [] and ds.recorded(out) is not None  # the trial summary rebuilt
    assert ds.trials().equals(open_dataset(out, summaries=False).trials())
    ds = open_dataset(out, summaries=False)
    ds.trials()  # read through the indexes: the table chunks only, as in a recorded file
    summary = summary_of(out)
    table_chunks = [
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) & set(ch.TABLE_TOPICS)
    ]
    assert ds.read_stats.chunks == len(table_chunks)
    for ci in table_chunks:
        assert ch.CAMERA_IMAGE.topic not in chunk_topics(summary, ci)
    assert {c.compression for c in table_chunks} == {"zstd"}
    image_chunks = [ci for ci in summary.chunk_indexes if ci not in table_chunks]
    assert "" in {c.compression for c in image_chunks}  # images stay uncompressed


def test_a_damaged_chunk_is_found_and_the_rest_recovered(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=4, images=3)
    summary = summary_of(path)
    image_chunk = next(
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) == {ch.CAMERA_IMAGE.topic}
    )
    data = bytearray(path.read_bytes())
    data[image_chunk.chunk_start_offset + image_chunk.chunk_length - 40] ^= 0xFF  # in a frame
    path.write_bytes(bytes(data))
    report = check_recording(path)
    assert report.damaged
    (finding,) = report.findings
    assert finding.where == f"chunk at byte {image_chunk.chunk_start_offset}"
    assert "CRC" in finding.problem
    out = tmp_path / "fixed.mcap"
    _, recovery = recover_recording(path, out)
    assert recovery.chunks == len(summary.chunk_indexes) - 1
    assert not check_recording(out).damaged
    assert same_table(path, out)


def test_json_messages_that_break_their_schema_are_damage(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, session()) as rec:
        bad = b'{"trial": 1, "phase": 5, "index": 0, "start_ns": 1, "end_ns": 2}'
        rec.log(ch.PHASE, bad, time_ns=SECOND, trial=1)
        rec.log(ch.SERVO, b"not json", time_ns=SECOND, trial=1)
        servo = b'{"trial": 2, "iteration": 0, "distance_m": 0.1, "converged": true}'
        rec.log(ch.SERVO, servo, time_ns=SECOND, trial=3)  # valid, but in the wrong trial
        rec.log(ch.CAMERA_IMAGE, b"\xff\xff\xff", time_ns=SECOND)  # not a protobuf message
    report = check_recording(path)
    problems = {f.where: f.problem for f in report.findings}
    assert set(problems) == {
        ch.PHASE.topic + " trial 1",
        ch.SERVO.topic + " trial 1",
        ch.SERVO.topic + " trial 3",
        ch.CAMERA_IMAGE.topic,
    }
    assert problems[ch.SERVO.topic + " trial 3"] == "trial field 2 but MCAP sequence 3"
    assert problems[ch.PHASE.topic + " trial 1"] == "phase: 5 is not of type 'string'"
    assert "not JSON" in problems[ch.SERVO.topic + " trial 1"]
    assert "does not parse" in problems[ch.CAMERA_IMAGE.topic]


def test_bad_input(tmp_path):
    with pytest.raises(NotARecordingError, match="no such file"):
        check_recording(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(NotARecordingError, match="not an MCAP file"):
        check_recording(text)
    path = tmp_path / "s.mcap"
    write_recording(path, trials=1, images=0)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep")
    with pytest.raises(RecordingExistsError):
        recover_recording(path, taken)
    assert taken.read_bytes() == b"keep"


@pytest.fixture
def killed_sweep(tmp_path: Path) -> Path:
    """A sweep folder as a kill leaves it: a closed shard, a killed one (no summary), one
    with a damaged image chunk, one created but not begun (0 bytes), and the run's other
    files."""
    folder = tmp_path / "sweep"
    folder.mkdir()
    write_recording(folder / "shard-000.mcap", trials=3, session_id="sweep-1")
    killed_recording(folder / "shard-001.mcap", "sweep-1", after=3)
    damaged = folder / "shard-002.mcap"
    write_recording(damaged, trials=3, images=3, session_id="sweep-1", first=3)
    summary = summary_of(damaged)
    image_chunk = next(
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) == {ch.CAMERA_IMAGE.topic}
    )
    data = bytearray(damaged.read_bytes())
    data[image_chunk.chunk_start_offset + image_chunk.chunk_length - 40] ^= 0xFF
    damaged.write_bytes(bytes(data))
    (folder / "shard-003.mcap").write_bytes(b"")
    (folder / "markers.yaml").write_text("dictionary: DICT_4X4_50\n")
    (folder / "learn.json").write_text('{"best": null}\n')
    return folder


def doctor(capsys, *args: str) -> tuple[int, str, str]:
    from piflog.cli.main import main

    capsys.readouterr()
    code = main(["doctor", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_doctor_checks_every_shard_of_a_folder_and_recovers_them_all(
    capsys, killed_sweep: Path, tmp_path: Path
) -> None:
    before = {p.name: digest(p) for p in killed_sweep.iterdir()}
    shards = [killed_sweep / f"shard-00{i}.mcap" for i in range(4)]
    code, out, err = doctor(capsys, str(killed_sweep))
    assert code == 1 and err == "", err
    verdicts = [x for x in out.splitlines() if x.endswith(("clean", "found"))]
    assert [x.split(": ")[0] for x in verdicts[:4]] == [str(s) for s in shards]
    assert verdicts[0].endswith("clean") and verdicts[3].endswith(": 1 problem found")
    assert all(x.endswith("found") for x in verdicts[1:4]), out
    assert "DAMAGE file: no footer" in out and "DAMAGE file: 0 bytes, no record yet" in out
    n = sum(len(check_recording(s).findings) for s in shards[:3]) + 1
    assert out.splitlines()[-1] == (
        f"total: 4 recordings in {killed_sweep}: 1 clean, 3 damaged ({n} problems)"
    )

    out_dir = tmp_path / "fixed"
    code, out, err = doctor(capsys, str(killed_sweep), "--recover", str(out_dir))
    assert code == 1 and err == "", err
    assert f"recovered: 3 recordings into {out_dir}" in out
    assert f"not recovered: {shards[3]}" in out
    assert "copied as they are: learn.json, markers.yaml" in out
    assert {p.name: digest(p) for p in killed_sweep.iterdir()} == before  # input untouched
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "learn.json", "markers.yaml", "shard-000.mcap", "shard-001.mcap", "shard-002.mcap"
    ]  # fmt: skip
    assert (out_dir / "learn.json").read_text() == '{"best": null}\n'
    code, out, _ = doctor(capsys, str(out_dir))
    assert code == 0 and out.splitlines()[-1] == f"total: 3 recordings in {out_dir}: 3 clean"
    fixed = open_dataset(out_dir)
    assert fixed.warnings == []
    assert (
        fixed.trials()["key"].sort().to_list()
        == open_dataset(shards[:3]).trials()["key"].sort().to_list()
    )

    # again into the same folder: refused before anything is written
    after = {p.name: digest(p) for p in out_dir.iterdir()}
    code, out, err = doctor(capsys, str(killed_sweep), "--recover", str(out_dir))
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert f"{out_dir / 'shard-000.mcap'}: already exists (and 4 more)" in err
    assert {p.name: digest(p) for p in out_dir.iterdir()} == after


def test_doctor_folder_bad_input(capsys, killed_sweep: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no recordings here")
    code, _, err = doctor(capsys, str(empty))
    assert code == 2 and err == f"piflog: error: {empty}: folder holds no .mcap recording\n"
    inside = killed_sweep / "fixed"
    code, _, err = doctor(capsys, str(killed_sweep), "--recover", str(inside))
    assert code == 2 and "inside" in err and err.count("\n") == 1, err
    assert not inside.exists()
    taken = tmp_path / "taken"
    taken.write_text("keep")
    code, _, err = doctor(capsys, str(killed_sweep), "--recover", str(taken))
    assert code == 2 and "already exists" in err and taken.read_text() == "keep"


# --------------------------------------------------------------- the records outside chunks
# Each test damages exactly one record outside the chunks, found through the mcap package's
# reader (the metadata index, the summary offsets, the footer); where the damage would fail
# the summary's CRC and hide the record behind it, the CRC is made right again, as a writer's
# bug would leave it.

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "recording-v1"
FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, crc


def layout(data: bytes) -> tuple[int, Footer, list[SummaryOffset]]:
    """The footer's offset, the footer, and the summary offset records (in file order)."""
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True).records)
    footer = records[-1]
    assert isinstance(footer, Footer)
    return len(data) - 8 - FOOTER.size, footer, [r for r in records if isinstance(r, SummaryOffset)]


def fix_crc(data: bytearray) -> None:
    """The summary's CRC made right for the summary as it now is."""
    at, footer, _ = layout(bytes(data))
    crc = zlib.crc32(bytes(data[footer.summary_start : at + FOOTER.size - 4]))
    struct.pack_into("<I", data, at + FOOTER.size - 4, crc)


def group(offsets: list[SummaryOffset], opcode: int) -> SummaryOffset:
    return next(o for o in offsets if o.group_opcode == opcode)


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    return path


def damaged(path: Path, data: bytearray) -> Path:
    out = path.with_name("damaged.mcap")
    out.write_bytes(bytes(data))
    return out


def only_finding(path: Path) -> Finding:
    report = check_recording(path)
    assert report.damaged and len(report.findings) == 1, [str(f) for f in report.findings]
    return report.findings[0]


def session_copy_at(path: Path) -> tuple[int, int]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (index,) = [m for m in summary.metadata_indexes if m.name == SESSION_METADATA]
    return index.offset, index.length


@pytest.mark.parametrize("made", ["now", "by the mcap library's writer"])
def test_a_zeroed_session_copy_is_named_with_its_offset(
    recording: Path, tmp_path: Path, made: str
) -> None:
    """The issue's case: 1,357 zeroed bytes inside the copy's JSON (of a simulated sweep's
    shard: tests/data/recording-v1) read clean before."""
    if made != "now":
        recording = tmp_path / "shard-000.mcap"
        recording.write_bytes((FIXTURE / "sim" / "shard-000.mcap").read_bytes())
    data = bytearray(recording.read_bytes())
    offset, length = session_copy_at(recording)
    start = data.index(b'{"', offset)  # the JSON of the copy, inside the record
    end = offset + length - 30  # short of the CRC's key and value at the record's end
    n = 1357 if made != "now" else min(1357, end - start - 2)
    assert start + 1 + n < end
    data[start + 1 : start + 1 + n] = bytes(n)
    path = damaged(recording, data)
    finding = only_finding(path)
    assert finding.where == f"metadata at byte {offset}" and finding.offset == offset
    assert "copy (piflog.session) is damaged: its CRC32 does not match" in finding.problem
    assert finding.cost == "no trial lost"
    assert same_table(recording, path)


def test_a_session_copy_unlike_the_session_message_is_named(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    offset, length = session_copy_at(recording)
    record = bytes(data[offset : offset + length])
    old_json = record[record.index(b'{"') : record.index(b"}\x05\x00\x00\x00crc32") + 1]
    new_json = old_json.replace(b"test session", b"test sessiom")
    assert new_json != old_json
    old_crc = f"{zlib.crc32(old_json):08x}".encode()
    new_crc = f"{zlib.crc32(new_json):08x}".encode()
    data[offset : offset + length] = record.replace(old_json, new_json).replace(old_crc, new_crc)
    finding = only_finding(damaged(recording, data))
    assert finding.offset == offset and finding.cost == "no trial lost"
    assert "differs from the /piflog/session message" in finding.problem


def test_a_copy_that_does_not_parse_is_named(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    offset, _ = session_copy_at(recording)
    struct.pack_into("<I", data, offset + 9, 1 << 30)  # the name's length, past the record
    finding = only_finding(damaged(recording, data))
    assert finding.offset == offset and "does not parse" in finding.problem


def test_a_summary_crc_mismatch_is_named_at_the_summary(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    at, footer, _ = layout(bytes(data))
    data[at + FOOTER.size - 4] ^= 0x01  # the CRC field itself
    path = damaged(recording, data)
    finding = only_finding(path)
    assert finding.where == f"summary at byte {footer.summary_start}"
    assert finding.offset == footer.summary_start and "CRC" in finding.problem
    assert finding.cost == "no trial lost"
    assert not check_recording(path).indexed and same_table(recording, path)


def test_a_summary_without_crc_is_named_at_the_footer(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    at, _, _ = layout(bytes(data))
    struct.pack_into("<I", data, at + FOOTER.size - 4, 0)
    finding = only_finding(damaged(recording, data))
    assert finding.offset == at and "no summary CRC" in finding.problem


@pytest.mark.parametrize(
    ("field", "where", "said"),
    [
        (0, "Q", "messages, the chunks hold"),  # message_count
        (22, "I", "chunks, the file holds"),  # chunk_count
        (26, "Q", "messages from"),  # message_start_time
        (8, "H", "schemas, the summary lists"),  # schema_count
    ],
)
def test_statistics_unlike_the_counted_messages_are_named(
    recording: Path, field: int, where: str, said: str
) -> None:
    data = bytearray(recording.read_bytes())
    _, _, offsets = layout(bytes(data))
    stats_at = group(offsets, Opcode.STATISTICS).group_start
    at = stats_at + 9 + field
    (value,) = struct.unpack_from("<" + where, data, at)
    struct.pack_into("<" + where, data, at, value + 1)
    fix_crc(data)
    path = damaged(recording, data)
    finding = only_finding(path)
    assert finding.where == f"statistics at byte {stats_at}" and finding.offset == stats_at
    assert said in finding.problem and finding.cost == "no trial lost"
    assert check_recording(path).indexed and same_table(recording, path)


def test_a_channel_count_unlike_the_chunks_is_named(recording: Path) -> None:
    data = bytearray(recording.read_bytes())
    _, _, offsets = layout(bytes(data))
    stats_at = group(offsets, Opcode.STATISTICS).group_start
    count_at = stats_at + 9 + 46 + 4 + 8  # the first channel's message count
    (value,) = struct.unpack_from("<Q", data, count_at)
    struct.pack_into("<Q", data, count_at, value + 1)
    struct.pack_into(
        "<Q", data, count_at + 10, struct.unpack_from("<Q", data, count_at + 10)[0] - 1
    )
    fix_crc(data)
    finding = only_finding(damaged(recording, data))
    assert finding.offset == stats_at and "messages on channel" in finding.problem


@pytest.mark.parametrize(
    ("change", "said"),
    [
        ("start+1", "not on a record"),
        ("length+1", "inside a record"),
        ("opcode", "holds another record"),
        ("outside", "outside the summary"),
    ],
)
def test_a_damaged_summary_offset_is_named(recording: Path, change: str, said: str) -> None:
    data = bytearray(recording.read_bytes())
    _, footer, offsets = layout(bytes(data))
    i = [o.group_opcode for o in offsets].index(Opcode.CHANNEL)
    at = footer.summary_offset_start + i * (9 + 17)  # the channel group's summary offset
    body = at + 9
    if change == "start+1":
        struct.pack_into("<Q", data, body + 1, offsets[i].group_start + 1)
    elif change == "length+1":
        struct.pack_into("<Q", data, body + 9, offsets[i].group_length + 1)
    elif change == "opcode":
        data[body] = Opcode.SCHEMA
    else:
        struct.pack_into("<Q", data, body + 1, len(data))
    fix_crc(data)
    finding = only_finding(damaged(recording, data))
    assert finding.where == f"summary offset at byte {at}" and finding.offset == at
    assert said in finding.problem and finding.cost == "no trial lost"


def test_every_file_piflog_writes_is_clean_with_every_record_checked(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_recording(path, trials=2, images=2)
    add_labels(path, [Label(1, OutcomeLabel(4))])
    recovered = tmp_path / "recovered.mcap"
    recover_recording(path, recovered)
    files = [*sorted(FIXTURE.rglob("*.mcap")), path, sidecar_path(path), recovered]
    assert len(files) == 6
    for file in files:
        report = check_recording(file)
        assert not report.damaged, (file, [str(f) for f in report.findings])


def _errors(validator, instance) -> list[tuple[str, str]]:
    return sorted(
        ("/".join(map(str, e.absolute_path)), e.message) for e in validator.iter_errors(instance)
    )


def test_number_series_fast_path_gives_jsonschema_s_verdicts_and_messages() -> None:
    # doctor checks the force and wrench series in one pass; every verdict and message must
    # be the one plain jsonschema gives, on lists that pass and lists that fail
    item_schemas = [
        {"type": "number"},
        {"type": "integer"},
        {"type": "integer", "minimum": 0},
        {"type": "number", "minimum": 0, "description": "newtons"},
        {"type": "number", "maximum": 1},  # says more: never takes the fast path
        {"type": "string"},
        {"type": ["number", "null"]},
    ]
    pool: list[object] = [
        0,
        1,
        -1,
        2.5,
        -0.5,
        1.0,
        3.0,
        float("nan"),
        True,
        False,
        None,
        "x",
        [1],
        {},
    ]
    rng = random.Random(7)
    checked = 0
    for item in item_schemas:
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "type": "object",
            "properties": {"values": {"type": "array", "items": item}},
        }
        fast = _compiled(json.dumps(schema).encode())
        plain = jsonschema.Draft202012Validator(schema)
        for _ in range(300):
            values = [rng.choice(pool) for _ in range(rng.randint(0, 6))]
            if rng.random() < 0.5:  # many lists that are all numbers: the fast path's case
                values = [v for v in values if type(v) in (int, float)]
            instance = {"values": values}
            assert _errors(fast, instance) == _errors(plain, instance), (item, values)
            checked += 1
    assert checked == 2100


def test_a_force_series_with_a_bad_sample_is_named_where_it_is(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    series = (
        '"t_ns": [1, 2, 3], "crate_n": [0.0, 0.1, 0.2], "hole_filtered_n": [0.5, 1.0, 1.5], '
        '"crate_filtered_n": [0.0, 0.1, 0.1], "filter": "moving_average_20ms"'
    )
    with Recorder(path, session()) as rec:
        good = f'{{"trial": 1, "hole_n": [0.5, 1.5, 2.5], {series}}}'.encode()
        bad = f'{{"trial": 2, "hole_n": [0.5, "1.5", 2.5], {series}}}'.encode()
        negative = f'{{"trial": 3, "hole_n": [0.5, 1.5, 2.5], {series}}}'.replace(
            '"t_ns": [1, 2, 3]', '"t_ns": [1, -2, 3]'
        ).encode()
        rec.log(ch.CONTACT_FORCE, good, time_ns=SECOND, trial=1)
        rec.log(ch.CONTACT_FORCE, bad, time_ns=SECOND, trial=2)
        rec.log(ch.CONTACT_FORCE, negative, time_ns=SECOND, trial=3)
    problems = {f.where: f.problem for f in check_recording(path).findings}
    assert problems == {
        ch.CONTACT_FORCE.topic + " trial 2": "hole_n/1: '1.5' is not of type 'number'",
        ch.CONTACT_FORCE.topic + " trial 3": "t_ns/1: -2 is less than the minimum of 0",
    }
