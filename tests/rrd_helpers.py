"""Reading Rerun output back in tests: .rrd chunks by entity, columns, timelines, a gRPC server."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
from rerun.chunk import RrdReader
from web_screenshot import free_port

from piflog.viz.replay import rerun_binary

Chunks = dict[str, list[tuple[bool, pa.RecordBatch]]]


def rrd_chunks(path: Path) -> Chunks:
    """entity path -> [(static, record batch)] of the recording in ``path``."""
    out: Chunks = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        out[chunk.entity_path].append((chunk.is_static, chunk.to_record_batch()))
    return out


def column(chunks: Chunks, entity: str, name: str) -> Any:
    """The values of component column ``name`` of ``entity`` (all its chunks), as Python."""
    values: list[Any] = []
    for _static, batch in chunks[entity]:
        if name in batch.schema.names:
            values += batch.column(name).to_pylist()
    assert values, f"{entity} has no column {name}"
    return values


def times_ns(chunks: Chunks, entity: str, timeline: str) -> list[int]:
    """The ``timeline`` values (ns, exact) of ``entity``'s rows."""
    out: list[int] = []
    for _static, batch in chunks[entity]:
        if timeline in batch.schema.names:
            out += batch.column(timeline).cast(pa.int64()).to_pylist()
    return out


def verify(path: Path) -> None:
    result = subprocess.run(
        [str(rerun_binary()), "rrd", "verify", str(path)], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr


@contextlib.contextmanager
def rerun_server(save: Path) -> Iterator[str]:
    """A Rerun gRPC server on loopback that saves what it receives to ``save``; yields its URL."""
    port = free_port()
    server = subprocess.Popen(
        [
            str(rerun_binary()),
            "--serve-grpc",
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--save",
            str(save),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        # SIGINT ends the server (after it writes what it has); a test run started in the
        # background of a non-interactive shell ignores SIGINT, and the server would inherit that
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 30
        while not save.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        yield f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(1.0)  # the server writes what it received
    finally:
        os.killpg(server.pid, signal.SIGINT)
        server.wait(timeout=10)
