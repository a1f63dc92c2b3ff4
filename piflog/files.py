"""Files on disk: a file or a folder replaced as a whole, a new run's folder checked, and a
file read so that Ctrl-C interrupts the wait for a pipe.

One way to put a result in place, for every writer of piflog (learn.json, a plan CSV, a view
``.rrd``, the labels sidecar, the analysis and comparison folders): write it beside its place
under a temporary name (:func:`temporary_beside`: ``.NAME.tmp-<8 hex>``, a hidden name of its
own per call, so two writers never share one), then ``os.replace`` it there. A reader sees the
old file or the new one, never half of one; a failure leaves the old one untouched and no
temporary behind. In the core (stdlib only), so that every layer can use it::

    with replacing(path) as tmp:
        tmp.write_text(text, "utf-8")         # or any writer given the path
    # here: path holds the new text (and was fsync'ed before it took the old one's place)
"""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import stat
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from piflog.errors import InputError, RecordingExistsError


def temporary_beside(path: Path, kind: str = "tmp") -> Path:
    """A hidden name of its own beside ``path``: ``.NAME.KIND-<8 hex>``."""
    return path.with_name(f".{path.name}.{kind}-{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` for the body to write; when the body returns, the file
    is fsync'ed and takes the place of ``path`` (atomically, ``os.replace``). When the body
    raises, the temporary file is removed and ``path`` untouched. The body may create the file
    (``open(tmp, "xb")``: it does not exist yet) or hand the name to a writer."""
    path = Path(path)
    tmp = temporary_beside(path)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def replacing_folder(folder: Path) -> Iterator[Path]:
    """A temporary folder beside ``folder`` (made) for the body to fill; when the body returns
    it takes the place of ``folder`` as a whole (an earlier ``folder`` is moved aside, then
    removed). When the body raises, nothing is left behind and an earlier ``folder`` is
    untouched."""
    folder = Path(folder)
    tmp = temporary_beside(folder)
    tmp.mkdir()
    try:
        yield tmp
        old = None
        if folder.exists():
            old = temporary_beside(folder, "old")
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def check_new_out_dir(folder: Path) -> None:
    """A new run's folder must not exist (piflog never overwrites) and needs its parent."""
    if folder.is_dir():
        raise RecordingExistsError(
            f"{folder}: already exists; piflog never overwrites a recording folder"
        )
    if folder.exists():
        raise RecordingExistsError(
            f"{folder}: is a file; a run writes a new folder of shards, and piflog never overwrites"
        )
    if not folder.parent.is_dir():
        raise InputError(f"{folder}: folder {folder.parent} does not exist")


#: How long a read from a pipe or a device waits at a time before it lets Python run its
#: signal handlers (Ctrl-C) and waits again.
PIPE_WAIT_S = 0.1


def read_bytes(path: str | os.PathLike[str]) -> bytes:
    """A file's bytes. A regular file is read at once. A pipe or a device, where a read may
    wait without end for a writer, is read in short waits: a Ctrl-C may be taken by one of the
    threads libraries start (numpy's, polars', OpenCV's), and then only the main thread's next
    Python step raises it, never a system call it is blocked in."""
    p = Path(path)
    mode = os.stat(p).st_mode
    if not (stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)):
        return p.read_bytes()
    fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
    try:
        chunks: list[bytes] = []
        while True:
            ready, _, _ = select.select([fd], [], [], PIPE_WAIT_S)
            if not ready:
                continue
            try:
                chunk = os.read(fd, 1 << 16)
            except BlockingIOError:
                continue
            if chunk:
                chunks.append(chunk)
            elif chunks:  # the writer closed: the end
                return b"".join(chunks)
            else:  # no writer yet (a FIFO opened without blocking reads as at its end)
                time.sleep(PIPE_WAIT_S)
    finally:
        os.close(fd)
