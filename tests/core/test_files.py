"""piflog.files: a file or folder replaced as a whole; a new run's folder checked."""

from __future__ import annotations

from pathlib import Path

import pytest

from piflog.errors import InputError, RecordingExistsError
from piflog.files import check_new_out_dir, replacing, replacing_folder


def test_replacing_puts_the_new_file_in_place(tmp_path: Path) -> None:
    path = tmp_path / "learn.json"
    path.write_text("old", "utf-8")
    with replacing(path) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".learn.json.tmp-")
        assert not tmp.exists()  # the body creates it
        tmp.write_text("new", "utf-8")
        assert path.read_text("utf-8") == "old"  # not before the body returns
    assert path.read_text("utf-8") == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["learn.json"]


def test_replacing_leaves_the_old_file_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "plan.csv"
    path.write_text("old", "utf-8")
    with pytest.raises(RuntimeError), replacing(path) as tmp:
        tmp.write_text("half", "utf-8")
        raise RuntimeError("the writer failed")
    assert path.read_text("utf-8") == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.csv"]


def test_replacing_folder(tmp_path: Path) -> None:
    folder = tmp_path / "analysis"
    folder.mkdir()
    (folder / "stale.png").write_bytes(b"x")
    with replacing_folder(folder) as tmp:
        assert tmp.is_dir() and tmp.name.startswith(".analysis.tmp-")
        (tmp / "summary.json").write_text("{}", "utf-8")
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json"]
    with pytest.raises(RuntimeError), replacing_folder(folder) as tmp:
        (tmp / "half.json").write_text("{", "utf-8")
        raise RuntimeError("a figure failed")
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["analysis"]


def test_check_new_out_dir(tmp_path: Path) -> None:
    check_new_out_dir(tmp_path / "new")
    with pytest.raises(RecordingExistsError, match="already exists"):
        check_new_out_dir(tmp_path)
    (tmp_path / "file").write_text("", "utf-8")
    with pytest.raises(RecordingExistsError, match="is a file"):
        check_new_out_dir(tmp_path / "file")
    with pytest.raises(InputError, match="does not exist"):
        check_new_out_dir(tmp_path / "no" / "such")


def test_read_bytes_waits_for_a_pipe_in_steps_and_reads_it_to_its_end(tmp_path) -> None:
    """A FIFO's writer comes late and writes in two parts: all of it is read, and the wait
    ran in Python steps (a Ctrl-C between them is raised on the main thread)."""
    import os
    import threading
    import time

    from piflog.files import read_bytes

    fifo = tmp_path / "shot.png"
    os.mkfifo(fifo)
    regular = tmp_path / "plain.bin"
    regular.write_bytes(b"abc")
    assert read_bytes(regular) == b"abc"

    def writer() -> None:
        time.sleep(0.3)
        with open(fifo, "wb") as f:
            f.write(b"first ")
            f.flush()
            time.sleep(0.2)
            f.write(b"second")

    thread = threading.Thread(target=writer)
    thread.start()
    assert read_bytes(fifo) == b"first second"
    thread.join()
