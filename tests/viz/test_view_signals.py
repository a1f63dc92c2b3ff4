"""`piflog view --serve-web` stopped by a signal, as a terminal, a shell or a service manager
sends it: the real command in a process of its own, the real Rerun server on free ports. It
exits 128 + the signal, says it stopped serving, and the server's ports are free after."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from recording_samples import write_recording

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("serve") / "s.mcap"
    write_recording(path, trials=1, images=0)
    return path


def serve(
    recording: Path, *, ignore_sigint: bool = False
) -> tuple[subprocess.Popen[str], int, int]:
    """The command serving ``recording``, without a terminal and in a process group of its own
    (as a shell's job or a service), once both its ports listen."""
    web, grpc = free_port(), free_port()
    args = [sys.executable, "-m", "piflog.cli.main", "view", str(recording), "--serve-web",
            "--web-port", str(web), "--grpc-port", str(grpc)]  # fmt: skip

    def child() -> None:  # a shell starts a background job with SIGINT ignored
        signal.signal(signal.SIGINT, signal.SIG_IGN if ignore_sigint else signal.SIG_DFL)

    proc = subprocess.Popen(
        args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=ROOT, start_new_session=True, preexec_fn=child,
    )  # fmt: skip
    assert proc.stdout is not None
    try:
        for line in proc.stdout:  # "wrote ...", then "serving ...: open URL"
            if line.startswith("serving "):
                break
        else:
            pytest.fail(f"no 'serving' line: {proc.stderr.read()}")  # type: ignore[union-attr]
        deadline = time.monotonic() + 30
        while not (listening(web) and listening(grpc)):
            assert proc.poll() is None, proc.stderr.read()  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the server's ports never listened"
            time.sleep(0.1)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc, web, grpc


def stopped(proc: subprocess.Popen[str], web: int, grpc: int) -> tuple[int, str]:
    """The exit code and stderr; the ports must be free within a few seconds."""
    try:
        _, err = proc.communicate(timeout=20)
        deadline = time.monotonic() + 5
        while listening(web) or listening(grpc):
            assert time.monotonic() < deadline, f"ports {web}/{grpc} still taken: {err}"
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err


@pytest.mark.parametrize(
    ("how", "signum", "code"),
    [
        ("SIGTERM to the process", signal.SIGTERM, 143),  # left the server running
        ("SIGINT to the process group", signal.SIGINT, 130),  # exit 1, "is port in use?"
    ],
)
def test_a_signal_stops_the_server_and_frees_its_ports(recording, how, signum, code):
    proc, web, grpc = serve(recording)
    if "group" in how:
        os.killpg(proc.pid, signum)  # Ctrl-C at a terminal, a service manager's stop
    else:
        proc.send_signal(signum)
    exit_code, err = stopped(proc, web, grpc)
    assert exit_code == code, err
    view = recording.with_name(f"{recording.stem}.all.view.rrd")
    assert err.strip() == f"piflog: interrupted: stopped serving {view} (the view is kept)"
    assert "in use" not in err


def test_sigint_stops_it_where_it_was_started_with_sigint_ignored(recording):
    """A background job of a shell without a terminal has SIGINT ignored: SIGINT to its
    process was ignored, and the server went on."""
    proc, web, grpc = serve(recording, ignore_sigint=True)
    proc.send_signal(signal.SIGINT)
    exit_code, err = stopped(proc, web, grpc)
    assert exit_code == 130, err
    assert "stopped serving" in err
