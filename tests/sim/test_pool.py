"""Workers die with their parent: after ``kill -9`` of the command alone (not its process group:
a crash, the OOM killer, ``kill -9 PID``), no worker is left within 5 s, and ``--resume`` of the
killed folder completes. The real CLI and real worker processes, found through /proc; the pool's
two mechanisms (the death signal for a busy worker, EOF on the pipe for an idle one) and its
deadline each on a pool of its own in a real process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import pytest

from piflog.recording import open_dataset
from piflog.sim.pool import PARENT_GONE_EXIT_S

pytestmark = pytest.mark.skipif(
    not Path("/proc/self/stat").exists(), reason="finds the workers through Linux's /proc"
)

ROOT = Path(__file__).resolve().parents[2]
GONE_WITHIN_S = 5.0
# without RAY_ADDRESS: a Ray sweep starts a local instance of its own, not a cluster's driver
ENV = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
ENV |= {"CI": "true", "RAY_USAGE_STATS_ENABLED": "0"}

Proc = tuple[int, int]  # (pid, start time in clock ticks): a pid taken again is not the same


def processes() -> dict[int, tuple[int, str, int]]:
    """Every process: pid -> (parent pid, state, start time), from /proc/*/stat."""
    table = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # ended meanwhile
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        table[int(entry.name)] = (int(fields[1]), fields[0], int(fields[19]))
    return table


def descendants(pid: int) -> set[Proc]:
    table = processes()
    found: set[Proc] = set()
    todo = [pid]
    while todo:
        parent = todo.pop()
        for child, (ppid, _, start) in table.items():
            if ppid == parent:
                found.add((child, start))
                todo.append(child)
    return found


def alive(proc: Proc) -> bool:
    """Running, and the same process (a zombie has ended: pid 1 of a container may never reap
    it)."""
    now = processes().get(proc[0])
    return now is not None and now[2] == proc[1] and now[1] not in "ZX"


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return "?"


def wait_gone(procs: set[Proc], within: float) -> tuple[float, set[Proc]]:
    """Seconds until every process of ``procs`` ended (or ``within`` passed), and those left."""
    start = time.monotonic()
    left = set(procs)
    while left and time.monotonic() - start < within:
        time.sleep(0.02)
        left = {p for p in left if alive(p)}
    return time.monotonic() - start, left


def wait_for(condition: Callable[[], bool], proc: subprocess.Popen[bytes], within: float) -> None:
    deadline = time.monotonic() + within
    while not condition():
        assert proc.poll() is None, f"ended (exit {proc.returncode}) before it could be killed"
        assert time.monotonic() < deadline, "waited too long"
        time.sleep(0.05)


def trials_on_disk(folder: Path) -> int:
    try:
        return open_dataset(folder).trials().height
    except Exception:  # the folder, or a shard's first chunk, not there yet
        return 0


@contextmanager
def started(args: list[str], log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """The command in a session of its own, its stderr in ``log`` (a pipe would stay open as long
    as a worker holds it). Afterwards whatever is left of that session is killed, by pid, so
    that nothing outlives a failing test."""
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            args, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=err,
            start_new_session=True,
        )  # fmt: skip
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        for pid in processes():
            with suppress(OSError):  # ended meanwhile
                if os.getsid(pid) == proc.pid:
                    os.kill(pid, signal.SIGKILL)


def piflog(*args: str) -> list[str]:
    return [sys.executable, "-m", "piflog.cli.main", *args]


def kill_parent_and_wait(proc: subprocess.Popen[bytes], workers: set[Proc], log: Path) -> float:
    os.kill(proc.pid, signal.SIGKILL)  # the command alone; its workers are not signalled
    proc.wait()
    took, left = wait_gone(workers, GONE_WITHIN_S)
    assert not left, (
        f"left {GONE_WITHIN_S:g} s after kill -9 of the command: "
        f"{[(pid, command_line(pid)) for pid, _ in left]}\n{log.read_text()}"
    )
    print(f"workers gone {took:.2f} s after kill -9 of the command")
    return took


def test_kill_9_of_record_sim_leaves_no_worker_and_resume_completes(tmp_path: Path) -> None:
    out, log = tmp_path / "sweep", tmp_path / "stderr.txt"
    grid = ["--grid", "x=-5:5:5,phi=-10:10:10", "--reps", "2", "--seed", "5"]  # 18 trials
    with started(piflog("record", "sim", *grid, "--workers", "2", "-o", str(out)), log) as proc:
        wait_for(lambda: trials_on_disk(out) >= 1, proc, within=60)
        workers = descendants(proc.pid)
        assert len(workers) == 2, [command_line(pid) for pid, _ in workers]
        kill_parent_and_wait(proc, workers, log)
    kept = open_dataset(out).trials().height
    assert 0 < kept < 18, kept  # killed mid-run

    r = subprocess.run(
        piflog("record", "sim", "--resume", "--workers", "2", "-o", str(out)),
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    trials = open_dataset(out).trials()
    assert trials.height == 18 and trials["key"].n_unique() == 18


def test_kill_9_of_learn_leaves_no_worker_and_resume_completes(tmp_path: Path) -> None:
    out, log = tmp_path / "learn", tmp_path / "stderr.txt"
    args = ["--grid", "x=-5:5:5,phi=-40:-28:4", "--budget", "24", "--seed", "3", "-o", str(out)]
    with started(piflog("learn", *args, "--workers", "2"), log) as proc:
        wait_for(lambda: trials_on_disk(out) >= 1, proc, within=60)
        workers = descendants(proc.pid)
        assert len(workers) == 2, [command_line(pid) for pid, _ in workers]
        kill_parent_and_wait(proc, workers, log)
    kept = open_dataset(out).trials().height
    assert 0 < kept < 24, kept

    r = subprocess.run(
        piflog("learn", *args, "--workers", "2", "--resume"),
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert open_dataset(out).trials().height == 24
    assert (out / "learn.json").is_file()


@pytest.mark.slow
def test_kill_9_of_a_ray_sweep_leaves_no_actor_and_no_raylet(tmp_path: Path) -> None:
    """Ray does it itself, for the local instance the command started: its gcs_server and
    raylet die with the driver (Ray starts them with PR_SET_PDEATHSIG, SIGKILL) and the actors
    with the raylet. Ray's two agents (ray::DashboardAgent, ray::RuntimeEnvAgent, ~125 and
    ~85 MB) see the raylet's death at once but first report it to the GCS, which is gone: they
    end ~62 s later (Ray's fixed 60 s timeout), so they are left out of the 5 s here (and
    ended by the test)."""
    pytest.importorskip("ray", reason="Ray is not installed (extra piflog[ray])")
    out, log = tmp_path / "ray", tmp_path / "stderr.txt"
    grid = ["--grid", "x=-5:5:5,phi=-10:10:10", "--reps", "4", "--seed", "5"]  # 36 trials
    args = piflog("record", "sim", *grid, "--backend", "ray", "--workers", "2", "-o", str(out))
    with started(args, log) as proc:
        wait_for(lambda: trials_on_disk(out) >= 1, proc, within=180)
        ray = descendants(proc.pid)
        names = {p: command_line(p[0]) for p in ray}
        assert sum(name.startswith("ray::_Actor") for name in names.values()) == 2, names
        assert any("raylet" in name for name in names.values()), names
        agents = {p for p, name in names.items() if name.endswith("Agent")}
        kill_parent_and_wait(proc, ray - agents, log)
    assert open_dataset(out).trials().height < 36

    r = subprocess.run(  # the folder a killed Ray sweep left resumes (here on local workers)
        piflog("record", "sim", "--resume", "--workers", "2", "-o", str(out)),
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert open_dataset(out).trials().height == 36


# A pool of two workers in a process of its own, each handed one task; the test kills that
# process. BUSY runs until the stop (ignore: never), IDLE gets no task: the parent then waits
# in next_task. A worker marks its task and its close in the folder.
POOL = """
import ctypes, os, sys, time
from pathlib import Path
from piflog.sim.pool import StopFlag, WorkerPool

folder, mode = Path(sys.argv[1]), sys.argv[2]

class Worker:
    def __init__(self):
        if mode == "idle-pipe-only":  # the death signal undone: EOF on the pipe alone
            ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)  # PR_SET_PDEATHSIG, none
        (folder / f"ready-{os.getpid()}").touch()

    def handle(self, task, stop):
        (folder / f"busy-{os.getpid()}").touch()
        while mode == "busy-ignoring-stop" or not stop.is_set():
            time.sleep(0.01)
        return task

    def close(self):
        (folder / f"closed-{os.getpid()}").touch()

given = set()

def next_task(k):
    if mode.startswith("idle"):
        time.sleep(3600)  # the workers wait for a task meanwhile
    if k in given:
        return None
    given.add(k)
    return k

WorkerPool(Worker, 2, StopFlag()).run(next_task, lambda k, rows: None)
"""


@pytest.mark.parametrize(
    ("mode", "marker", "closed"),
    [
        ("busy", "busy", True),  # the death signal stops it as SIGTERM does: closed
        ("busy-ignoring-stop", "busy", False),  # SIGALRM ends it after PARENT_GONE_EXIT_S
        ("idle", "ready", True),
        ("idle-pipe-only", "ready", True),  # as where there is no PR_SET_PDEATHSIG
    ],
)
def test_pool_workers_end_when_their_parent_is_killed(
    tmp_path: Path, mode: str, marker: str, closed: bool
) -> None:
    log = tmp_path / "stderr.txt"
    with started([sys.executable, "-c", POOL, str(tmp_path), mode], log) as proc:
        wait_for(lambda: len(list(tmp_path.glob(f"{marker}-*"))) == 2, proc, within=30)
        workers = descendants(proc.pid)
        assert {str(pid) for pid, _ in workers} == {
            f.name.split("-")[1] for f in tmp_path.glob(f"{marker}-*")
        }
        took = kill_parent_and_wait(proc, workers, log)
    assert len(list(tmp_path.glob("closed-*"))) == (2 if closed else 0), log.read_text()
    if closed:
        assert took < PARENT_GONE_EXIT_S  # closed on its own, before the alarm
    else:
        assert took >= PARENT_GONE_EXIT_S - 0.5
    assert "Traceback" not in log.read_text()
