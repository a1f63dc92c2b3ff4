"""What every subcommand shares: consoles, warnings, progress bars, parameter parsing."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from piflog.errors import InputError
from piflog.model import ActionParams

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


def warn(messages: Iterable[str]) -> None:
    """Print library warnings on stderr, one line each; a recording that was not closed gets
    the command that repairs it."""
    # imported here: every command loads this module, and the reader loads polars and mcap
    from piflog.recording.reader import NotClosed

    for message in messages:
        if isinstance(message, NotClosed):
            message = f"{message} (piflog doctor --recover repairs it)"
        err_console.print(f"piflog: warning: {message}", markup=False, soft_wrap=True)


def progress(transient: bool = False) -> Progress:
    """A progress bar with count, rate-derived ETA and elapsed time (on stderr)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err_console,
        transient=transient,
    )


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


def plural(count: int, word: str, many: str | None = None) -> str:
    """``1 trial``, ``2 trials`` (``many`` for an irregular plural)."""
    return f"{count} {word if count == 1 else (many or word + 's')}"


def interrupted(signum: int | None, message: str) -> typer.Exit:
    """Say what an interrupted command kept (one line on stderr); returns the exit to raise:
    128 + the signal, as a shell reports it (SIGINT 130, SIGTERM 143)."""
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
