"""Damaged recordings lose only what is damaged (issue 12): each kind of damage by hand, with
the warnings and doctor's findings it gives; bounded work; a full disk; reading while a sweep
records; what info says about labels (issue 13.15, 13.17)."""

from __future__ import annotations

import json
import resource
import struct
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest
from damage_samples import layout, write_pristine
from recording_samples import write_recording

from piflog.cli.main import main
from piflog.errors import NotARecordingError
from piflog.model import OutcomeLabel
from piflog.recording import Label, add_labels, label_trials, open_dataset, sidecar_path
from piflog.recording import channels as ch
from piflog.recording.doctor import check_recording
from piflog.recording.mcap.chunks import MAX_CHUNK_BYTES, chunk_topics
from piflog.recording.recordfile import open_reader
from piflog.recording.recover import recover_recording
from piflog.recording.session import SESSION_METADATA, session_from_copy
from piflog.recording.sidecar import read_sidecar
from piflog.recording.warnings import (
    DamageWarning,
    NotClosedWarning,
    SessionCopyWarning,
    SidecarDamageWarning,
    UnreadableFileWarning,
)

ROOT = Path(__file__).resolve().parents[2]


def piflog(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def chunks_by_topic(path: Path) -> dict[str, list[tuple[int, int]]]:
    """topic -> [(offset, length)] of the chunks holding it."""
    with open_reader(path) as rec:
        assert rec.summary is not None
        out: dict[str, list[tuple[int, int]]] = {}
        for ci in rec.summary.chunk_indexes:
            for topic in chunk_topics(rec.summary, ci):
                out.setdefault(topic, []).append((ci.chunk_start_offset, ci.chunk_length))
    return out


def damage(path: Path, at: int, n: int = 1) -> None:
    data = bytearray(path.read_bytes())
    for i in range(at, at + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture
def rec(tmp_path):
    path = tmp_path / "s.mcap"
    write_pristine(path, trials=4, images=2)
    return path


def table_without_file(path: Path) -> pl.DataFrame:
    return open_dataset(path).trials().drop("file")


def test_a_damaged_table_chunk_costs_its_trial_and_names_it(rec, tmp_path, capsys):
    pristine = table_without_file(rec)
    offset, length = chunks_by_topic(rec)[ch.OUTCOME.topic][2]  # trial 3's table chunk
    damage(rec, offset + length - 30)
    # the trial summary keeps trial 3's row (the damage is in its table chunk alone) ...
    kept = open_dataset(rec)
    assert kept.trials().drop("file").equals(pristine) and kept.warnings == []
    # ... read from its messages (a file without a summary), trial 3 is lost, and named
    ds = open_dataset(rec, summaries=False)
    assert ds.trials()["trial"].to_list() == [1, 2, 4]
    assert ds.trials().drop("file").equals(pristine.filter(pl.col("trial") != 3))
    (warning,) = ds.warnings
    assert isinstance(warning, DamageWarning) and warning.path == rec.resolve()
    assert warning.damage.offset == offset and warning.cost == "trial 3 lost"
    assert warning.cause in ("crc", "compression")  # a byte of its zstd frame flipped
    assert warning.text.startswith(f"{rec.resolve()}: damaged chunk at byte {offset} skipped (")
    assert warning.text.endswith("): trial 3 lost")
    code, out, err = piflog(capsys, "info", str(rec))
    assert code == 0 and "trials: 4 complete" in out and "warning" not in err
    report = check_recording(rec)
    (finding,) = report.findings
    assert finding.offset == offset and finding.cost == "trial 3 lost"
    code, out, _ = piflog(capsys, "doctor", str(rec))
    assert code == 1
    assert f"DAMAGE chunk at byte {offset}: damaged (" in out
    assert "; cost: trial 3 lost" in out and out.strip().endswith("1 problem found")


def test_a_damaged_image_chunk_costs_some_messages_of_its_trial(rec, tmp_path):
    offset, length = chunks_by_topic(rec)[ch.CAMERA_IMAGE.topic][1]  # trial 2's frames
    damage(rec, offset + length - 40)
    ds = open_dataset(rec)
    assert ds.trials().height == 4 and ds.warnings == []  # the table chunks are intact
    topics = [m.topic for m in ds.messages(rec, 2)]
    assert ch.CAMERA_IMAGE.topic not in topics and ch.OUTCOME.topic in topics
    (warning,) = ds.warnings
    assert isinstance(warning, DamageWarning) and warning.cause == "crc"  # uncompressed JPEG
    assert f"damaged chunk at byte {offset} skipped" in warning.text
    assert warning.text.endswith("trial 2 kept in the trial table, some of its messages lost")
    assert len([m for m in ds.messages(rec, 3) if m.topic == ch.CAMERA_IMAGE.topic]) == 2
    out = tmp_path / "fixed.mcap"
    report, _ = recover_recording(rec, out)
    assert [f.cost for f in report.findings] == [
        "trial 2 kept in the trial table, some of its messages lost"
    ]
    assert not check_recording(out).damaged
    assert table_without_file(out).equals(ds.trials().drop("file"))


def test_a_damaged_first_chunk_reads_the_session_from_its_copy(rec, tmp_path, capsys):
    pristine = table_without_file(rec)
    session = open_dataset(rec).sessions()
    data = bytearray(rec.read_bytes())
    data[8:72] = bytes(range(64))  # the header and the first chunk's head
    rec.write_bytes(bytes(data))
    assert open_dataset(rec).sessions() == session  # the trial summary has it too
    ds = open_dataset(rec, summaries=False)  # the message path: the first chunk is met
    assert ds.sessions() == session and ds.trials().drop("file").equals(pristine)
    texts = [w.text for w in ds.warnings]
    assert any("the session record in the file is damaged; read its copy" in w for w in texts)
    assert any(isinstance(w, SessionCopyWarning) for w in ds.warnings)
    assert any(w.endswith(": the session record") for w in texts)
    out = tmp_path / "fixed.mcap"
    report, _ = recover_recording(rec, out)
    assert any("copy in the summary is intact" in f.problem for f in report.findings)
    fixed = open_dataset(out)
    assert fixed.warnings == [] and fixed.sessions() == session
    assert table_without_file(out).equals(pristine)
    code, _, _ = piflog(capsys, "doctor", str(out))
    assert code == 0


def test_a_damaged_summary_falls_back_to_the_linear_scan(rec):
    pristine = table_without_file(rec)
    lay = layout(rec)
    damage(rec, lay.summary_start + 100)
    ds = open_dataset(rec)
    assert ds.trials().drop("file").equals(pristine)
    (warning,) = ds.warnings
    assert isinstance(warning, DamageWarning) and warning.cause == "crc"
    assert warning.text == f"{rec.resolve()}: summary CRC mismatch: read by linear scan instead"
    assert not ds.index(rec).indexed


def test_the_linear_scan_resynchronises_after_a_bad_record(rec, tmp_path):
    """No summary (as after a kill) and a damaged chunk in the middle: the scan goes on at
    the next intact chunk, and every other trial reads."""
    pristine = table_without_file(rec)
    lay = layout(rec)
    offset, length = chunks_by_topic(rec)[ch.CONTACT_FORCE.topic][1]  # trial 2's bulk chunk
    data = bytearray(rec.read_bytes()[: lay.summary_start - 20])  # summary and footer gone
    data[offset + 1 : offset + 9] = struct.pack("<Q", 2**63)  # its length field
    rec.write_bytes(bytes(data))
    ds = open_dataset(rec)
    assert ds.trials().drop("file").equals(pristine)
    damaged, torn = ds.warnings
    assert isinstance(damaged, DamageWarning) and isinstance(torn, NotClosedWarning)
    # the scan finds the damage at the record before it (no record head follows that one)
    at, length = damaged.damage.offset, damaged.damage.length
    assert f"{length} damaged bytes at byte {at}" in damaged.text
    assert at <= offset < at + length and damaged.cause == "length"
    assert damaged.text.endswith("trial 2 kept in the trial table, may miss some of its data")
    assert "recording was not closed" in torn.text and torn.complete == 4
    assert ch.CONTACT_FORCE.topic not in {m.topic for m in ds.messages(rec, 2)}
    assert ch.CONTACT_FORCE.topic in {m.topic for m in ds.messages(rec, 3)}
    out = tmp_path / "fixed.mcap"
    recover_recording(rec, out)
    assert table_without_file(out).equals(pristine)


def test_huge_length_fields_are_bounded_work(tmp_path):
    """A chunk claiming 2^62 bytes uncompressed, a record claiming 2^63 bytes: skipped at
    once with a clear problem, nothing allocated for them."""
    path = tmp_path / "s.mcap"
    write_pristine(path, trials=2, images=0)
    offset, _ = chunks_by_topic(path)[ch.OUTCOME.topic][0]
    data = bytearray(path.read_bytes())
    data[offset + 9 + 16 : offset + 9 + 24] = struct.pack("<Q", 2**62)  # uncompressed size
    path.write_bytes(bytes(data))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    ds = open_dataset(path, summaries=False)  # the message path meets the chunk
    assert ds.trials()["trial"].to_list() == [2]
    assert f"more than piflog reads ({MAX_CHUNK_BYTES})" in ds.warnings[0].text
    assert time.perf_counter() - start < 5
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss < 200_000  # KiB


def test_nothing_readable_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    write_pristine(path, trials=2, images=0)
    lay = layout(path)
    data = bytearray(path.read_bytes()[: lay.summary_start])
    data[40:3000] = bytes(2960)  # the first chunk (schemas, channels, session) zeroed
    path.write_bytes(bytes(data))
    with pytest.raises(NotARecordingError, match="damaged beyond reading"):
        open_dataset(path)
    for command in ("info", "analyze", "view"):
        code, out, err = piflog(capsys, command, str(path))
        assert code == 2, (command, out, err)
        (line,) = err.strip().splitlines()
        assert line.startswith(f"piflog: error: {path}: damaged beyond reading")
    code, out, _ = piflog(capsys, "doctor", str(path))
    assert code == 1 and "DAMAGE" in out
    # with another, readable file the damaged one is left out with a warning
    other = tmp_path / "t.mcap"
    write_pristine(other, trials=2, images=0)
    ds = open_dataset([path, other])
    assert ds.files == (other.resolve(),) and ds.trials().height == 2
    (warning,) = [w for w in ds.warnings if isinstance(w, UnreadableFileWarning)]
    assert warning.path == path.resolve() and "damaged beyond reading" in warning.text
    assert warning.text.startswith(f"{path.resolve()}: ") and warning.text.endswith("left out")


def test_a_damaged_sidecar_is_kept_and_the_recording_reads(rec, capsys):
    add_labels(rec, [Label(1, OutcomeLabel(4), "first"), Label(2, OutcomeLabel(0))])
    sidecar = sidecar_path(rec)
    damaged = bytearray(sidecar.read_bytes())
    damaged[100:110] = bytes(10)  # inside its one chunk
    sidecar.write_bytes(damaged)
    ds = open_dataset(rec)
    assert ds.trials().height == 4 and ds.labels().height == 0
    (warning,) = ds.warnings
    assert isinstance(warning, SidecarDamageWarning) and warning.path == sidecar
    assert warning.text.startswith(f"{sidecar}: labels sidecar damaged")
    assert "0 labels read" in warning.text
    code, out, err = piflog(capsys, "label", str(rec), "--trial", "3", "--d", "5")
    assert code == 0
    (copy,) = sidecar.parent.glob("s.labels.mcap.damaged-*")
    assert copy.read_bytes() == damaged
    assert err.strip() == f"piflog: warning: {warning.text}; kept it as {copy}"
    assert "1 in its history" in out
    assert read_sidecar(sidecar).damage is None and open_dataset(rec).warnings == []
    written = label_trials(rec, [Label(4, OutcomeLabel(2))])
    assert written.damaged_copy is None and written.history == 2


def test_info_names_a_sidecar_and_shows_the_labels_of_a_recording(rec, capsys):
    add_labels(rec, [Label(2, OutcomeLabel(1), "crate slid")])
    add_labels(rec, [Label(2, OutcomeLabel(5)), Label(3, OutcomeLabel(0), "fell")])
    sidecar = sidecar_path(rec)
    code, out, err = piflog(capsys, "info", str(sidecar))
    assert code == 0 and err == ""
    assert out.splitlines()[0] == f"{sidecar}: labels of {rec}"
    assert "3 labels of 2 trials (the latest wins)" in out and "trial 3  d=0  fell" in out
    code, out, err = piflog(capsys, "info", str(rec))
    assert code == 0 and f"labels in {sidecar}:" in out and "3 labels of 2 trials" in out
    assert out.index("trial 2  d=1  crate slid") < out.index("trial 2  d=5")
    code, out, _ = piflog(capsys, "info", "--json", str(rec))
    doc = json.loads(out)
    labels = doc["files"][0]["labels"]
    assert labels["labels"] == 3 and labels["trials"] == 2 and doc["total"]["labels"] == 3
    assert [(h["trial"], h["d"]) for h in labels["history"]] == [(2, 1), (2, 5), (3, 0)]
    code, out, _ = piflog(capsys, "info", "--json", str(sidecar))
    assert json.loads(out)["sidecars"][0]["recording"] == str(rec)
    code, _, err = piflog(capsys, "analyze", str(sidecar))
    assert code == 2 and f"the labels of {rec.name} (a labels sidecar), not a recording" in err


def test_info_says_a_resumed_trial_once_only_when_one_was(tmp_path, capsys):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_pristine(a, trials=2, images=0)
    write_pristine(b, trials=2, images=0)  # the same session and keys: a resumed copy
    code, out, _ = piflog(capsys, "info", str(a), str(b))
    assert "4 complete / 0 incomplete (2 in the trial table, a resumed trial once)" in out
    c = tmp_path / "c" / "c.mcap"
    c.parent.mkdir()
    write_pristine(c, trials=2, images=0, session_id="another")
    code, out, _ = piflog(capsys, "info", str(a), str(tmp_path / "c"))
    assert code == 0 and "(4 in the trial table);" in out and "a resumed trial" not in out


def test_doctor_lists_no_empty_torn_tail(tmp_path):
    """A killed writer whose last record is complete: no footer is the one problem, no
    '0 bytes torn'."""
    path = tmp_path / "s.mcap"
    write_pristine(path, trials=2, images=0)
    lay = layout(path)
    path.write_bytes(path.read_bytes()[: lay.chunks[-1][1]])  # ends after the last chunk
    report = check_recording(path)
    assert [f.problem for f in report.findings] == [
        "no footer: the writer did not close it (killed?)"
    ]


GRID = "x=-10:10:10,phi=-20:20:20"  # 3 x 3 cells


def sweep(
    out: Path, *extra: str, limit: int | None = None, timeout: float = 600
) -> subprocess.CompletedProcess[str]:
    def file_size_limit() -> None:  # as a full disk: every write past it fails (EFBIG)
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim", "--grid", GRID, "--reps", "3",
         "--seed", "4", "--workers", "1", "-o", str(out), *extra],
        capture_output=True, text=True, cwd=ROOT, timeout=timeout, preexec_fn=file_size_limit,
    )  # fmt: skip


def sim_table(folder: Path) -> pl.DataFrame:
    columns = ["key", "x_mm", "phi_deg", "rep", "seed", "success", "d", "max_contact_force_n"]
    return open_dataset(folder).trials().select(columns).sort("key")


@pytest.mark.slow
def test_a_full_disk_keeps_every_ended_trial_and_resume_completes(tmp_path):
    """A file-size limit stands in for a full disk: one clear line, every ended trial
    readable, and --resume gives the uninterrupted run's table."""
    full = tmp_path / "full"
    # a hang guard, not a speed target: a write failing on a closing trial's thread once left
    # the writer thread waiting forever, and the worker was killed after 120 s
    r = sweep(full, limit=200_000, timeout=90)
    assert r.returncode == 1, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.startswith("piflog:")]
    assert lines == [
        f"piflog: error: {full}/shard-000.mcap: writing failed: [Errno 27] File too large"
    ]
    assert "Traceback" not in r.stderr
    ds = open_dataset(full)
    kept = ds.trials().height
    assert 0 < kept < 27 and len(ds.warnings) == 1 and "not closed" in ds.warnings[0].text
    r = sweep(full, "--resume")
    assert r.returncode == 0, r.stderr
    reference = tmp_path / "reference"
    assert sweep(reference).returncode == 0
    assert sim_table(full).equals(sim_table(reference))


@pytest.mark.slow
def test_reading_while_a_sweep_records(tmp_path, capsys):
    """info and the trial table on a sweep that is still recording: never an exception, the
    trials already ended, more and more of them."""
    out = tmp_path / "live"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim",
         "--grid", "x=-30:30:5,phi=-20:20:10", "--reps", "2", "--seed", "5", "--workers", "2",
         "-o", str(out)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    seen: list[int] = []
    try:
        while proc.poll() is None:
            code, _, err = piflog(capsys, "info", str(out))
            assert code in (0, 2) and "Traceback" not in err, err
            if code == 0:
                ds = open_dataset(out)
                table = ds.trials()
                seen.append(table.height)
                for row in table.head(2).iter_rows(named=True):
                    assert list(ds.messages(row["file"], row["trial"]))
            time.sleep(0.1)
    finally:
        proc.wait(timeout=600)
    assert proc.returncode == 0
    assert len([n for n in seen if 0 < n < 130]) >= 2, seen  # read mid-sweep, more than once
    assert seen == sorted(seen)
    assert open_dataset(out).trials().height == 130 and open_dataset(out).warnings == []


def test_two_files_records_in_one_reuse_channel_ids(tmp_path):
    """Found by tests/bench/fuzz_reader.py: a labels sidecar's chunk spliced in front of a
    recording whose summary is gone. Both define channel id 1 (label, then session): the
    recovery must map each definition, and validate each against its own schema."""
    rec = tmp_path / "s.mcap"
    write_pristine(rec, trials=2, images=0)
    add_labels(rec, [Label(1, OutcomeLabel(4))])
    sidecar = sidecar_path(rec).read_bytes()
    lay = layout(rec)
    with open_reader(sidecar_path(rec)) as side:
        assert side.summary is not None
        (ci,) = side.summary.chunk_indexes
        label_chunk = sidecar[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]
    data = rec.read_bytes()
    spliced = tmp_path / "spliced.mcap"
    spliced.write_bytes(data[:8] + label_chunk + data[8 : lay.summary_start])
    assert open_dataset(spliced).trials().height == 2
    out = tmp_path / "fixed.mcap"
    recover_recording(spliced, out)
    assert not check_recording(out).damaged
    sidecar_path(rec).unlink()  # compare the recordings' own tables
    assert table_without_file(out).equals(table_without_file(rec))


@pytest.mark.parametrize("start", [b"", b"\x89MC", b"\x89MCAP0\r\n"])
def test_a_shard_just_created_leaves_its_folder_readable(tmp_path, capsys, start) -> None:
    """A sweep's folder read while a worker has only just created its next shard (empty, or
    the magic half written): the other shards read, one warning names it; alone it is one
    line and exit 2 (seen as a race of test_reading_while_a_sweep_records)."""
    folder = tmp_path / "live"
    folder.mkdir()
    write_recording(folder / "shard-000.mcap", trials=3, images=0)
    new = folder / "shard-001.mcap"
    new.write_bytes(start)
    ds = open_dataset(folder)
    assert ds.trials().height == 3
    (warning,) = [w.text for w in ds.warnings if "shard-001" in w.text]
    assert f"{len(start)} bytes, no record yet (a recording being created" in warning
    code, out, _ = piflog(capsys, "info", str(folder))
    assert code == 0 and "3 trials" in out.replace("\n", " ")
    code, _, err = piflog(capsys, "info", str(new))
    assert code == 2 and err.count("\n") == 1 and "no record yet" in err and "Traceback" not in err


def test_a_shard_before_its_session_record_leaves_its_folder_readable(tmp_path) -> None:
    """The header written, the session record not yet: left out with a warning, not an error."""
    from mcap.writer import Writer

    folder = tmp_path / "live"
    folder.mkdir()
    write_recording(folder / "shard-000.mcap", trials=2, images=0)
    with open(folder / "shard-001.mcap", "wb") as f:
        Writer(f).start(profile="", library="piflog")  # never finished: no footer
    ds = open_dataset(folder)
    assert ds.trials().height == 2
    (warning,) = [w.text for w in ds.warnings if "shard-001" in w.text]
    assert "no piflog session record yet (a recording being created" in warning


def test_the_session_copy_of_a_file_read_linearly_is_found_before_any_chunk_is_read(
    tmp_path: Path,
) -> None:
    # a summary that does not parse: the file is read by the linear scan, which alone meets
    # the Metadata records; asking for one before reading any chunk must run it, not say None
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3)
    data = bytearray(path.read_bytes())
    _, _, summary_start, _, _ = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
    struct.pack_into("<Q", data, summary_start + 1, 10**12)  # the first summary record's length
    path.write_bytes(bytes(data))
    with open_reader(path) as rec:
        assert not rec.indexed and rec.fallback is None
        copy = rec.metadata(SESSION_METADATA)
    assert session_from_copy(copy) is not None
