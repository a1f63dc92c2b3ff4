"""What the subcommands share: consoles, warnings, progress bars, the options and checks that
several commands have, the live view."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    DownloadColumn,
    MofNCompleteColumn,
    Progress,
    Task,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)

from piflog.errors import InputError, RecordingExistsError
from piflog.files import check_new_out_dir
from piflog.model import ActionParams

if TYPE_CHECKING:
    from piflog.recording.warnings import PiflogWarning

#: A live view (viz.live's LiveSweep, LiveLearn, LiveCamera): a context that closes it.
View = TypeVar("View", bound=contextlib.AbstractContextManager[Any])

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


def warn(
    messages: Iterable[PiflogWarning | str], seen: set[str] | None = None, *, kind: str = "warning"
) -> None:
    """Print library warnings on stderr, one line each and each once: a typed warning (the
    recording layer's :class:`PiflogWarning`) as its ``text``, a note of the analysis as it
    is. One whose text is repeated in ``messages`` is printed once, and with ``seen`` (a set
    the command keeps across calls, filled here) one printed before is not printed again. A
    recording that was not closed gets the command that repairs it. ``kind``: the word after
    ``piflog:`` (``detail`` for what only ``-v`` shows)."""
    # imported here: every command loads this module, and the reader loads polars and mcap
    from piflog.recording.warnings import NotClosedWarning, PiflogWarning

    printed: set[str] = set() if seen is None else seen
    for message in messages:
        line = message.text if isinstance(message, PiflogWarning) else message
        text = " ".join(line.split())  # one line, whatever the message holds
        if text in printed:
            continue
        printed.add(text)
        if isinstance(message, NotClosedWarning):
            text = f"{text} (piflog doctor --recover repairs it)"
        err_console.print(f"piflog: {kind}: {text}", markup=False, soft_wrap=True)


#: Without a terminal (a log file, ``| tee``), a progress bar is one line every this many seconds.
PROGRESS_LINE_S = 10.0


def progress(transient: bool = False, unit: str = "") -> Progress:
    """A progress bar with count, rate-derived ETA and elapsed time (on stderr). Without a
    terminal (output to a file or through ``tee``) no bar is drawn: each task goes out as one
    line every :data:`PROGRESS_LINE_S` seconds, its count, rate and ETA (``unit``: what is
    counted, e.g. ``trials``)."""
    in_bytes = unit == "bytes"  # counted in MB and MB/s, not in bytes
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        DownloadColumn(binary_units=False) if in_bytes else MofNCompleteColumn(),
        TaskProgressColumn(),
        TransferSpeedColumn() if in_bytes else TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    if not err_console.is_terminal:
        return _LineProgress(*columns, console=err_console, unit=unit)
    return _Progress(*columns, console=err_console, transient=transient)


#: The signals a command stops on; the threads it starts never take them.
STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


class _Progress(Progress):
    """A progress bar whose threads start with SIGINT and SIGTERM blocked (threads inherit the
    mask): a signal to the process then always reaches the main thread. Had the bar's refresh
    thread taken a Ctrl-C, a main thread blocked in a system call (a read from a pipe that
    never comes) would never have seen it."""

    def start(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            super().start()
            return
        before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            super().start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)


class _LineProgress(_Progress):
    """A progress bar for a log: the live display off, a thread printing one line per task
    every :data:`PROGRESS_LINE_S` seconds while it runs (nothing at the end: the command says
    what it did)."""

    def __init__(self, *columns: Any, console: Console, unit: str) -> None:
        super().__init__(*columns, console=console, disable=True)
        self.unit = unit
        self._halt = threading.Event()
        self._ticker: threading.Thread | None = None

    def start(self) -> None:
        super().start()
        if self._ticker is None:
            self._halt.clear()
            self._ticker = threading.Thread(target=self._tick, name="piflog-progress", daemon=True)
            before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            try:
                self._ticker.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, before)

    def stop(self) -> None:
        self._halt.set()
        if self._ticker is not None:
            self._ticker.join()
            self._ticker = None
        super().stop()

    def _tick(self) -> None:
        while not self._halt.wait(PROGRESS_LINE_S):
            with self._lock:
                lines = [progress_line(task, self.unit) for task in self.tasks if task.visible]
            for line in lines:
                self.console.print(line, markup=False, soft_wrap=True, highlight=False)


def progress_line(task: Task, unit: str = "") -> str:
    """One task's progress as a line: ``learn: 120/731 trials (16 %), 3.2 trials/s, elapsed
    0:38, ETA 3:11; <its rate field>`` (a field that is itself a rate, ending in ``/s``, is
    not repeated; without a total yet, no share and no ETA)."""
    done = int(task.completed)
    total = int(task.total) if task.total else None  # 0: not known yet
    elapsed = task.elapsed or 0.0
    speed = task.speed if task.speed is not None else (done / elapsed if elapsed > 0 else None)
    scale, unit = (1e6, "MB") if unit == "bytes" else (1, unit)
    what = f" {unit}" if unit else ""
    digits = 1 if scale > 1 else 0
    amount = f"{done / scale:.{digits}f}"
    count = (
        f"{amount}/{total / scale:.{digits}f}{what} ({100 * done / total:.0f} %)"
        if total
        else f"{amount}{what}"
    )
    parts = [f"{task.description}: {count}"]
    parts.append("rate not known yet" if not speed else f"{speed / scale:.1f}{what}/s")
    parts.append(f"elapsed {_clock(elapsed)}")
    if total and speed:
        parts.append(f"ETA {_clock(max(0, total - done) / speed)}")
    line = ", ".join(parts)
    field = str(task.fields.get("rate", "") or "").strip()
    if field and not field.endswith("/s"):
        line += f"; {field}"
    return line


def _clock(seconds: float) -> str:
    """``3:05`` or ``1:02:03``."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


@contextlib.contextmanager
def progress_counter(description: str, unit: str = "") -> Iterator[Callable[[int, int], None]]:
    """A transient bar for work that reports ``on_progress(done, total)`` as it goes (a total
    known only once it starts); yields that callback. Without a terminal, a line every
    :data:`PROGRESS_LINE_S` seconds (:func:`progress`)."""
    with progress(transient=True, unit=unit) as bar:
        task = bar.add_task(description, total=None, rate="")
        yield lambda done, total: bar.update(task, completed=done, total=total)


def parse_params(value: str | None) -> ActionParams | None:
    """Typer callback for a parameter set option (``x=3.5,phi=5``)."""
    if value is None:
        return None
    try:
        return ActionParams.parse(value)
    except InputError as exc:
        raise typer.BadParameter(str(exc)) from None


#: ``--rerun`` and ``--connect URL`` of the recording commands: the live view while recording.
RerunOption = Annotated[
    bool,
    typer.Option(
        "--rerun", help="Show the recording live in a spawned Rerun viewer (the maps fill in)."
    ),
]
ConnectOption = Annotated[
    str | None,
    typer.Option(
        "--connect",
        help="Stream the live view to a running Rerun viewer at this URL "
        "(e.g. rerun+http://127.0.0.1:9876/proxy).",
        show_default=False,
    ),
]


def live_view(
    stack: contextlib.ExitStack,
    rerun: bool,
    connect: str | None,
    open_view: Callable[[bool, str | None], View],
    doing: str,
) -> View | None:
    """The live view of ``--rerun`` / ``--connect``, ``open_view(spawn, url)``, closed with
    ``stack``. None when neither is given, or when the view cannot open: then a warning says
    the command goes on (``doing``) without it."""
    if not (rerun or connect):
        return None
    from piflog.viz.live import LiveViewUnavailable  # Rerun loads only for a live view

    try:
        view: View = stack.enter_context(open_view(rerun, connect))  # a view's with gives itself
        return view
    except LiveViewUnavailable as exc:
        warn([f"{exc}: {doing} without the live view"])
        return None


# The options that several commands have, each made once here (its flags, whether its default
# is shown); the help, given by the command, says what the option means there.


def out_option(help: str) -> Any:
    """``-o`` / ``--out``: what a command writes (a new run's folder, a scene file)."""
    return typer.Option("-o", "--out", help=help, show_default=False)


def output_option(help: str) -> Any:
    """``-o`` / ``--output``: the file a command writes."""
    return typer.Option("-o", "--output", help=help, show_default=False)


#: ``-o FILE`` of the commands that write a recording (record real, import rosbag).
RecordingOutputOption = Annotated[
    Path, output_option("The recording to write (.mcap); never overwritten.")
]


def scene_option(help: str) -> Any:
    """``--scene FILE``: a scene file (`piflog scene -o FILE`) instead of the built-in scene."""
    return typer.Option("--scene", help=help, show_default=False)


def grid_option(help: str) -> Any:
    """``--grid``: the parameter sets of a simulated run (``Grid.parse``)."""
    return typer.Option("--grid", help=help, show_default=False)


def seed_option(help: str) -> Any:
    """``--seed``: a simulated run's session seed (default: a random one)."""
    return typer.Option("--seed", help=help, show_default=False)


def target_option(help: str) -> Any:
    """``--target P``: the success probability a bound is to certify (checked by
    :func:`check_probabilities`)."""
    return typer.Option("--target", help=help, show_default=False)


def confidence_option(help: str) -> Any:
    """``--confidence C``: the confidence of a certified bound (checked by
    :func:`check_probabilities`)."""
    return typer.Option("--confidence", help=help, show_default=False)


def check_probabilities(target: float | None = None, confidence: float | None = None) -> None:
    """``--target`` and ``--confidence``, each when given: strictly between 0 and 1."""
    if target is not None and not 0 < target < 1:
        raise InputError(f"--target {target:g}: expected a success probability, 0 < P < 1")
    if confidence is not None and not 0 < confidence < 1:
        raise InputError(f"--confidence {confidence:g}: expected a probability, 0 < C < 1")


def workers_option(help: str) -> Any:
    """``--workers N``: the simulator's worker processes (checked by :func:`check_run_options`)."""
    return typer.Option("--workers", help=help, show_default=False)


def backend_option(local: str) -> Any:
    """``--backend local|ray`` (default local); ``local`` says what runs the trials locally."""
    return typer.Option(
        "--backend",
        help=f"local ({local}) or ray (extra piflog\\[ray]; RAY_ADDRESS selects a cluster).",
    )


def spawn_option(help: str) -> Any:
    """``--spawn``: open a written ``.rrd`` in a native Rerun viewer (:func:`spawn_viewer`)."""
    return typer.Option("--spawn", help=help)


def check_run_options(workers: int | None, backend: str) -> None:
    """``--workers`` and ``--backend`` of a simulated run (record sim, learn)."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected an integer >= 1")
    if backend not in ("local", "ray"):
        raise InputError(f"--backend {backend!r}: expected local or ray")


def new_run_folder(out: Path | None, default: Path, resume: str) -> Path:
    """The folder of a new simulated run: ``-o``, else ``default`` (its parent made). One that
    exists is refused, saying what ``--resume`` does with it (``resume``: finishes,
    continues)."""
    if out is None:
        out = default
        out.parent.mkdir(parents=True, exist_ok=True)
    try:
        check_new_out_dir(out)
    except RecordingExistsError as exc:
        hint = f"--resume {resume} it, or" if out.is_dir() else "give"
        raise RecordingExistsError(f"{exc} ({hint} another -o)") from None
    return out


def check_new_recording(output: Path) -> None:
    """A command writing a recording refuses one that exists before it opens any input."""
    if output.exists():
        raise InputError(f"{output}: already exists; piflog never overwrites a recording")


def plural(count: int, word: str, many: str | None = None) -> str:
    """``1 trial``, ``2 trials`` (``many`` for an irregular plural)."""
    return f"{count} {word if count == 1 else (many or word + 's')}"


#: On a terminal: back to the line's start and clear it (the terminal's "^C" echo, or a
#: progress bar's last frame, may hold the cursor at the end of a line).
CLEAR_LINE = "\r\x1b[2K"


def interrupted(signum: int | None, message: str) -> typer.Exit:
    """Say what an interrupted command kept (one line on stderr, starting on a line of its
    own); returns the exit to raise: 128 + the signal, as a shell reports it (SIGINT 130,
    SIGTERM 143)."""
    if err_console.is_terminal:
        err_console.file.write(CLEAR_LINE)
    err_console.print(f"piflog: interrupted: {message}", markup=False, soft_wrap=True)
    return typer.Exit(128 + int(signum or signal.SIGINT))


#: Seconds a spawned viewer is watched: one that cannot start (no display, no GPU) ends sooner.
VIEWER_START_S = 2.0


def spawn_viewer(path: Path) -> None:
    """``--spawn``: open a written ``.rrd`` in a native Rerun viewer that outlives the command.
    Without a display, or when the viewer ends at once, the error says so (and that the file
    is written); the viewer's own log goes to a file, never onto the terminal later."""
    import subprocess
    import tempfile
    import time

    from piflog.viz.live import has_display
    from piflog.viz.replay import rerun_binary

    if not has_display():
        raise InputError(
            f"--spawn: no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are "
            f"unset); {path} is written: open it with 'rerun {path}' where there is one"
        )
    log = Path(tempfile.gettempdir()) / f"piflog-viewer-{os.getpid()}.log"
    try:
        with open(log, "wb") as sink:
            viewer = subprocess.Popen(
                [str(rerun_binary()), str(path)],
                stdout=sink,
                stderr=sink,
                stdin=subprocess.DEVNULL,
                start_new_session=True,  # the viewer outlives us
            )
    except OSError as exc:
        raise InputError(f"--spawn: could not start the Rerun viewer: {exc}") from None
    deadline = time.monotonic() + VIEWER_START_S
    while time.monotonic() < deadline and viewer.poll() is None:
        time.sleep(0.1)
    if viewer.poll() is not None and viewer.returncode != 0:
        lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()]
        why = lines[-1].strip() if lines else f"exit code {viewer.returncode}"
        raise InputError(
            f"--spawn: the Rerun viewer could not start ({why}); {path} is written: open it "
            f"with 'rerun {path}'"
        )
    console.print(f"opened {path} in the Rerun viewer", markup=False, soft_wrap=True)


def print_written(target: Path, files: dict[str, Path], start: float) -> None:
    """The line of a command that wrote a folder of results (analyze, compare): where, which
    files, how long (``start``: its ``time.perf_counter()``)."""
    names = ", ".join(sorted(p.name for p in files.values()))
    console.print(
        f"wrote {target}/ ({names}) in {time.perf_counter() - start:.1f} s",
        markup=False,
        soft_wrap=True,
    )
