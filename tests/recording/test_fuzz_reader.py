"""A seeded fuzz test of every reading command on damaged recordings (issue 12).

Damaged copies of real recordings of a few trials, of the four kinds (truncations, 1-19
flipped bits, a zeroed run of up to 4 KiB, random bytes over bytes 8-72), and damaged label
sidecars, go through the library (trial table, every trial's messages, doctor and
``--recover``) and through the command line in this process (``info`` and ``doctor`` on
each, ``analyze`` and ``view`` on every twentieth). Asserted: no exception but piflog's own
errors; exit codes 0, 1 or 2; every trial the damage did not touch (worked out from the
pristine file's chunk byte ranges) reads as in the pristine file and is recovered; the
recovered file passes doctor and mcap's own reader reads it.

Damage and bugs are told apart (issue 28): every warning is a typed
:class:`~piflog.recording.warnings.PiflogWarning`, every damaged byte range a full read reports
is of a known cause (:data:`~piflog.recording.mcap.damage.DAMAGE_CAUSES`: a bad CRC, length, opcode,
field, a decompression error, ...), and where the test knows what was hit, the cause fits it: a
chunk read through its index fails its CRC, its decompression or its framing; a truncated file
is torn, not damaged; a hit on the leading magic says so. Any other exception fails the test.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import pytest
from damage_samples import KINDS, Layout, Mutation, layout, mutate, touched_trials, write_pristine
from mcap.reader import make_reader

from piflog.cli.main import main
from piflog.errors import PiflogError
from piflog.model import OutcomeLabel
from piflog.recording import Label, add_labels, open_dataset, sidecar_path
from piflog.recording.doctor import check_recording
from piflog.recording.mcap.damage import DAMAGE_CAUSES, Damage
from piflog.recording.recordfile import open_reader
from piflog.recording.recover import recover_recording
from piflog.recording.sidecar import read_sidecar
from piflog.recording.warnings import DamageWarning, PiflogWarning

SEED = 12
FILES_PER_KIND = 55  # 4 kinds x 55 = 220 damaged recordings
SIDECARS = 24


def trial_rows(path: Path) -> dict[int, dict[str, Any]]:
    table = open_dataset(path).trials().drop("file")
    return {row["trial"]: row for row in table.iter_rows(named=True)}


def trials_in_messages(path: Path) -> int:
    """How many trials the messages of ``path`` hold (a file's trial summary may keep a row
    more: a trial whose start or outcome message was damaged)."""
    try:
        return open_dataset(path, summaries=False).trials().height
    except PiflogError:
        return 0


def trial_messages(path: Path, trials) -> dict[int, list[tuple[str, int, str]]]:
    ds = open_dataset(path)
    return {
        t: [(m.topic, m.log_time_ns, str(m.data)) for m in ds.messages(path, t)] for t in trials
    }


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """Two real recordings of three trials: with camera frames and without."""
    folder = tmp_path_factory.mktemp("pristine")
    out = []
    for images in (2, 0):
        path = folder / f"rec{images}.mcap"
        write_pristine(path, trials=3, images=images)
        out.append((path, layout(path), trial_rows(path), trial_messages(path, (1, 2, 3))))
    return out


#: what a chunk read through its index can fail on (the summary and the magic intact)
CHUNK_CAUSES = frozenset({"crc", "compression", "length", "opcode"})


def full_read(path: Path) -> list[Damage]:
    """Every damaged byte range a read of all the file's messages meets."""
    with open_reader(path) as rec:
        for _ in rec.messages():
            pass
        return list(rec.damage)


def check_causes(lay: Layout, m: Mutation, damage: list[Damage], why: str) -> None:
    """Every damage of a known cause; where the test knows what the mutation hit, the right
    one."""
    assert all(d.cause in DAMAGE_CAUSES for d in damage), (why, damage)

    def within(start: int, end: int) -> bool:
        return all(start <= a and b <= end for a, b in m.ranges)

    if m.kind == "truncate":
        assert damage == [], (why, damage)  # a torn tail, not damage
    elif any(a < 8 for a, _ in m.ranges):
        assert any(d.cause == "magic" and d.kind == "magic" for d in damage), (why, damage)
    elif within(lay.summary_start, lay.size - 8):  # the summary or footer, the magic intact
        assert all(d.kind == "summary" or d.cause == "index" for d in damage), (why, damage)
    else:
        for start, end, _trials, _session in lay.chunks:
            if m.ranges and within(start, end):  # one chunk, read through its index
                assert damage, why
                assert all(d.offset == start and d.kind == "chunk" for d in damage), (why, damage)
                assert all(d.cause in CHUNK_CAUSES for d in damage), (why, damage)


def run(capsys, *argv: str) -> tuple[int, str]:
    capsys.readouterr()
    code = main(list(argv))
    return code, capsys.readouterr().err


def test_damaged_recordings_lose_only_what_is_damaged(pristine, tmp_path, capsys):
    rng = random.Random(SEED)
    checked = 0
    seen = {"trials read": 0, "files warned": 0, "files unreadable": 0, "trials lost": 0}
    causes: dict[str, int] = {}
    for n in range(FILES_PER_KIND * len(KINDS)):
        kind = KINDS[n % len(KINDS)]
        source, lay, rows, messages = pristine[n % len(pristine)]
        data, mutation = mutate(source.read_bytes(), kind, rng)
        path = tmp_path / f"damaged{n:03d}.mcap"
        path.write_bytes(data)
        untouched = sorted(lay.trials - touched_trials(lay, mutation))
        why = f"file {n}: {mutation}"

        # the damage: each of a known cause, the one that fits where the test knows it
        try:
            damage = full_read(path)
        except PiflogError:  # not MCAP any more (its magic), or not begun
            pass
        else:
            check_causes(lay, mutation, damage, why)
            for d in damage:
                causes[d.cause] = causes.get(d.cause, 0) + 1

        # the library: no exception but piflog's own, every untouched trial as it was
        try:
            ds = open_dataset(path)
            table = ds.trials()
        except PiflogError:
            assert not untouched, why
            table = None
        seen["files unreadable"] += table is None
        if table is not None:
            seen["files warned"] += bool(ds.warnings)
            seen["trials read"] += len(untouched)
            seen["trials lost"] += 3 - table.height
            got = {row["trial"]: row for row in table.drop("file").iter_rows(named=True)}
            for t in untouched:
                assert got.get(t) == rows[t], f"{why}: trial {t}"
                read = [(m.topic, m.log_time_ns, str(m.data)) for m in ds.messages(path, t)]
                assert read == messages[t], f"{why}: messages of trial {t}"
            for t in got:
                list(ds.messages(path, t))  # touched ones too: no exception
            assert all(isinstance(w, PiflogWarning) for w in ds.warnings), why
            assert all(w.path == path.resolve() for w in ds.warnings), why
            assert all(w.text.startswith(f"{path.resolve()}: ") for w in ds.warnings), why
            warned = [w.cause for w in ds.warnings if isinstance(w, DamageWarning)]
            assert all(c in DAMAGE_CAUSES for c in warned), (why, warned)

        # doctor and --recover: at least what the reader reads, and a clean, readable file
        out = tmp_path / f"recovered{n:03d}.mcap"
        try:
            report, _ = recover_recording(path, out)
        except PiflogError:
            assert not untouched, why
            continue
        if untouched or table is not None:
            assert not check_recording(out).damaged, why
            recovered = trial_rows(out)
            assert set(untouched) <= set(recovered), why
            assert len(recovered) >= trials_in_messages(path), why
            for t in untouched:
                assert recovered[t] == rows[t], f"{why}: recovered trial {t}"
            with open(out, "rb") as f:
                list(make_reader(f, validate_crcs=True).iter_messages())
        if table is not None and not ds.warnings and report.findings:
            # doctor may find damage the reader never reads: indexes, the summary's records, and
            # (a file read through its trial summary, whose session copy stands in) the chunk of
            # the session record; never a chunk that cost a trial
            costly = [
                f
                for f in report.findings
                if "chunk" in f.where
                and "no trial" not in f.cost
                and f.cost != "the session record"
            ]
            assert not costly, (why, costly)

        # the command line: exit codes 0, 1, 2 only; analyze and view on every 20th file
        code, err = run(capsys, "info", str(path))
        assert code == (2 if table is None else 0), f"{why}: {err}"
        assert "Traceback" not in err
        code, err = run(capsys, "doctor", str(path))
        assert code in (1, 2) or (code == 0 and not report.findings), f"{why}: {err}"
        if n % 20 == 0:
            code, err = run(capsys, "analyze", str(path), "-o", str(tmp_path / f"an{n}"))
            assert code in (0, 2), f"{why}: {err}"
        if n % 20 == 10:
            code, err = run(capsys, "view", str(path), "-o", str(tmp_path / f"v{n}.rrd"))
            assert code in (0, 2), f"{why}: {err}"
        checked += 1
    assert checked >= 200
    # the damage was real, and so was what survived it
    assert seen["files warned"] > 100 and seen["files unreadable"] > 5, seen
    # and of several causes: the checks that find it are each met
    assert {"crc", "length", "opcode", "compression"} <= set(causes), causes
    # (how many trials the seeded damage costs depends on the pristine files' bytes, which
    # move with the JPEG encoder's version: OpenCV 5.1 gives 50 of 509; the point is that the
    # damage costs trials and leaves most of them readable)
    assert seen["trials read"] > 300 and seen["trials lost"] >= 40, seen


def test_damaged_sidecars_never_stop_the_recording_and_are_never_lost(pristine, tmp_path, capsys):
    rng = random.Random(SEED + 1)
    source = pristine[0][0]
    rows = pristine[0][2]
    damaged = 0
    for n in range(SIDECARS):
        rec = tmp_path / f"s{n}.mcap"
        rec.write_bytes(source.read_bytes())
        add_labels(rec, [Label(1, OutcomeLabel(4), "first"), Label(2, OutcomeLabel(0))])
        sidecar = sidecar_path(rec)
        data, mutation = mutate(sidecar.read_bytes(), KINDS[n % len(KINDS)], rng)
        sidecar.write_bytes(data)
        damage = read_sidecar(sidecar).damage
        damaged += damage is not None

        ds = open_dataset(rec)
        table = ds.trials()
        assert set(table["trial"]) == set(rows)  # the recording reads whatever the sidecar
        assert (damage is not None) == any(w.path == sidecar for w in ds.warnings), mutation

        code, err = run(capsys, "label", str(rec), "--trial", "3", "--d", "5")
        assert code == 0, err
        kept = sorted(tmp_path.glob(f"{sidecar.name}.damaged-*"))
        if damage is None:
            assert kept == []
        else:
            assert len(kept) == 1 and kept[0].read_bytes() == data, mutation
            assert f"kept it as {kept[0]}" in err
            kept[0].unlink()
        after = open_dataset(rec)
        assert after.warnings == []
        assert after.trials().filter(after.trials()["trial"] == 3)["label_d"].to_list() == [5]
        code, err = run(capsys, "info", str(sidecar))
        assert code == 0 and err == ""
    assert damaged >= SIDECARS // 2
