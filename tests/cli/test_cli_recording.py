"""The recording commands as a user runs them: piflog info, doctor, label."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from recording_samples import killed_recording, write_recording

from piflog.cli.main import main
from piflog.recording import open_dataset, sidecar_path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def rec(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    return path


def piflog(capsys, *args: str) -> tuple[int, str, str]:
    """Run the command in this process (the subprocess tests below cover the real entry)."""
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize(
    ("command", "phrases"),
    [
        ("info", ["per file and in total", "--json", "linear scan"]),
        ("doctor", ["chunk's CRC", "JSON Schema", "--recover", "Exit code 0: clean"]),
        ("label", ["--trial", "--from", "trial,d[,note]", "latest wins", "0..5"]),
    ],
)
def test_help_explains_each_command(capsys, command, phrases):
    code, out, _ = piflog(capsys, command, "--help")
    assert code == 0
    prose = " ".join(out.split())  # where a line wraps depends on the terminal's width
    for phrase in phrases:
        assert phrase in prose


def test_info_text_and_json(capsys, rec, tmp_path):
    code, out, err = piflog(capsys, "info", str(rec))
    assert code == 0 and err == ""
    assert f"{rec}" in out and "indexed" in out
    assert "trials: 3 complete, 0 incomplete" in out
    assert "/camera/image" in out and "foxglove.CompressedImage" in out
    assert "protobuf / protobuf" in out and "json / jsonschema" in out

    other = tmp_path / "t.mcap"
    write_recording(other, trials=2, images=0, seed=2, first=3)
    code, out, err = piflog(capsys, "info", "--json", str(tmp_path))
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert doc["total"]["files"] == 2 and len(doc["total"]["sessions"]) == 2
    assert doc["total"]["trials_complete"] == 5 and doc["total"]["trials_in_table"] == 5
    assert doc["total"]["bytes"] == rec.stat().st_size + other.stat().st_size
    by_topic = {c["topic"]: c for c in doc["total"]["channels"]}
    assert by_topic["/camera/image"]["messages"] == 6
    assert by_topic["/piflog/trial/outcome"]["messages"] == 5
    assert by_topic["/world/tf"]["schema"] == "foxglove.FrameTransforms"
    first = doc["files"][0]
    assert first["indexed"] is True and first["start_ns"] <= first["end_ns"]
    assert doc["warnings"] == []


def test_label_by_option_and_by_csv(capsys, rec, tmp_path):
    before = digest(rec)
    code, out, _ = piflog(capsys, "label", str(rec), "--trial", "2", "--d", "4", "--note", "ok")
    assert code == 0 and "trial 2 labelled d=4 (success, with small contact force)" in out
    csv = tmp_path / "labels.csv"
    csv.write_text("trial,d,note\n2,0,fell after all\n3,5,\n")
    code, out, _ = piflog(capsys, "label", str(rec), "--from", str(csv))
    assert code == 0 and "3 in its history" in out
    table = open_dataset(rec).trials()
    assert table["label_d"].to_list() == [None, 0, 5]  # a sim trial keeps its own d
    assert table["label_note"].to_list() == ["", "fell after all", ""]
    assert digest(rec) == before


def test_doctor_clean_and_recover_of_a_clean_file(capsys, rec, tmp_path):
    code, out, _ = piflog(capsys, "doctor", str(rec))
    assert code == 0 and out.strip().endswith(f"{rec}: clean")
    out_file = tmp_path / "copy.mcap"
    code, out, _ = piflog(capsys, "doctor", str(rec), "--recover", str(out_file))
    assert code == 0 and "recovered:" in out
    assert (
        open_dataset(out_file).trials().drop("file").equals(open_dataset(rec).trials().drop("file"))
    )


def test_killed_recording_end_to_end(run_cli, tmp_path):
    """info exits 0 with a warning, doctor reports damage, --recover repairs it."""
    path = tmp_path / "killed.mcap"
    ended = killed_recording(path, "cli-kill", after=3)
    before = digest(path)
    r = run_cli("info", str(path))
    assert r.returncode == 0, r.stderr
    (warning,) = r.stderr.strip().splitlines()
    assert warning.startswith(f"piflog: warning: {path}: recording was not closed")
    assert warning.endswith(" (piflog doctor --recover repairs it)")
    assert f"trials: {ended - 1} complete, 1 incomplete" in r.stdout
    r = run_cli("doctor", str(path))
    assert r.returncode == 1 and "DAMAGE file: no footer" in r.stdout
    fixed = tmp_path / "fixed.mcap"
    r = run_cli("doctor", str(path), "--recover", str(fixed))
    assert r.returncode == 1 and f"recovered: {fixed}" in r.stdout
    assert digest(path) == before
    r = run_cli("doctor", str(fixed))
    assert r.returncode == 0 and "clean" in r.stdout
    r = run_cli("info", "--json", str(fixed))
    assert r.returncode == 0 and r.stderr == ""
    assert json.loads(r.stdout)["total"]["trials_complete"] == ended - 1


def bad_inputs(rec: Path, tmp: Path) -> list[tuple[list[str], str]]:
    text = tmp / "notes.txt"
    text.write_text("not a recording")
    csv = tmp / "bad.csv"
    csv.write_text("trial,d\n1,9\n")
    header = tmp / "header.csv"
    header.write_text("trial;d\n1;2\n")
    taken = tmp / "taken.mcap"
    taken.write_bytes(b"keep")
    missing = tmp / "missing.mcap"
    r = str(rec)
    return [
        (["info", str(missing)], f"{missing}: no such file or folder"),
        (["info", str(text)], f"{text}: not an MCAP file"),
        (["info", str(tmp / "*.nothing")], "no file matches"),
        (["doctor", str(missing)], f"{missing}: no such file"),
        (["doctor", str(text)], f"{text}: not an MCAP file"),
        (["doctor", r, "--recover", str(taken)], f"{taken}: already exists"),
        (["doctor", r, "--recover", str(tmp / "no" / "x.mcap")], "does not exist"),
        (["label", str(missing), "--trial", "1", "--d", "1"], f"{missing}: no such file"),
        (["label", str(text), "--trial", "1", "--d", "1"], "not an MCAP file"),
        (["label", r, "--trial", "9", "--d", "1"], "no trial 9 (the recording has trials 1..3)"),
        (["label", r, "--trial", "0", "--d", "1"], "no trial 0"),
        (["label", r, "--trial", "1", "--d", "6"], "--d '6': expected an integer 0..5"),
        (["label", r, "--trial", "1", "--d", "-1"], "expected an integer 0..5"),
        (["label", r, "--trial", "1", "--d", "two"], "expected an integer 0..5"),
        (["label", r, "--trial", "1"], "expected --trial N --d D"),
        (["label", r], "expected --trial N --d D"),
        (["label", r, "--from", str(csv)], f"{csv}:2: d '9': expected an integer 0..5"),
        (["label", r, "--from", str(header)], "header 'trial;d', expected trial,d[,note]"),
        (["label", r, "--from", str(tmp / "nope.csv")], "nope.csv: no such file"),
        (["label", r, "--from", str(csv), "--trial", "1"], "not both"),
        (
            ["label", r, "--trial", "x", "--d", "1"],
            "Invalid value for '--trial': 'x' is not a valid int",
        ),
        (["info", "--bogus", r], "No such option"),
    ]


def test_bad_input_gives_one_line_exit_2_and_writes_nothing(capsys, rec, tmp_path):
    before = digest(rec)
    cases = bad_inputs(rec, tmp_path)
    files_before = sorted(p.name for p in tmp_path.iterdir())
    for args, message in cases:
        code, out, err = piflog(capsys, *args)
        assert code == 2, (args, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("piflog: error: "), (args, err)
        assert message in lines[0], (args, lines[0])
        assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == files_before  # nothing written
    assert not sidecar_path(rec).exists() and digest(rec) == before


def test_bad_input_through_the_real_entry_point(run_cli, tmp_path):
    r = run_cli("label", str(tmp_path / "missing.mcap"), "--trial", "1", "--d", "1")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == f"piflog: error: {tmp_path / 'missing.mcap'}: no such file"


def all_commands() -> list[list[str]]:
    from piflog.cli.main import COMMANDS

    out: list[list[str]] = []
    for name, target in COMMANDS.items():
        out += [[name]] if isinstance(target, str) else [[name, sub] for sub in target]
    return out


@pytest.mark.parametrize("command", all_commands(), ids=" ".join)
def test_help_paragraphs_wrap_at_the_terminal_width(capsys, monkeypatch, command):
    """The docstring's own line breaks do not come through: at 80 columns every line of a prose
    paragraph but its last is filled (a ragged help had lines of 9 characters between full
    ones); paragraphs aligned by hand (runs of spaces inside a line) keep their lines."""
    monkeypatch.setenv("COLUMNS", "80")
    code, out, _ = piflog(capsys, *command, "--help")
    assert code == 0
    prose = out.split("╭")[0].splitlines()[3:]  # after the blank, usage and blank lines
    paragraphs = "\n".join(line.strip() for line in prose).split("\n\n")
    lines = [p.splitlines() for p in paragraphs if p.strip()]
    assert lines, out
    for paragraph in lines:
        if any("  " in line for line in paragraph):
            continue
        for line in paragraph[:-1]:
            assert len(line) >= 55, (command, line, paragraph)
