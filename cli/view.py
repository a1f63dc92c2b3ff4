"""`piflog view`: replay recorded trials in the Rerun viewer."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import InputError
from piflog.model import ActionParams
from piflog.recording.dataset import open_dataset
from piflog.viz.blueprints import TrialLayout
from piflog.viz.live import has_display
from piflog.viz.replay import (
    Selection,
    TooManyTrialsError,
    ViewExistsError,
    default_layout,
    default_output,
    rerun_binary,
    select_trials,
    write_view,
)

from .common import (
    console,
    err_console,
    interrupted,
    parse_params,
    plural,
    progress,
    spawn_option,
    spawn_viewer,
    warn,
)

LOOPBACK = "127.0.0.1"


def command(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="Recordings: .mcap files, folders of them, or globs.", show_default=False
        ),
    ],
    trial: Annotated[
        str | None,
        typer.Option(
            "--trial",
            "-t",
            metavar="N|KEY",
            help="One trial: N, its 1-based number in a file (numbers count per file, so N "
            "needs one file, e.g. DIR/shard-000.mcap), or its key, unique in the recordings: "
            "x=MM,phi=DEG,rep=R (a sweep's trials are keyed so).",
            show_default=False,
        ),
    ] = None,
    params: Annotated[
        ActionParams | None,
        typer.Option(
            "--set",
            parser=parse_params,
            metavar="x=MM,phi=DEG",
            help="Every trial (all reps) of one parameter set, e.g. x=3.5,phi=5.",
        ),
    ] = None,
    failed: Annotated[bool, typer.Option("--failed", help="Every failed trial.")] = False,
    all_trials: Annotated[bool, typer.Option("--all", help="Every trial.")] = False,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="The .rrd to write (default: NAME.SELECTION.view.rrd next to the input, e.g. "
            "NAME.failed.view.rrd, NAME.x3.5_phi5.view.rrd); an earlier view is replaced only "
            "by a view of the same selection, a recording never.",
        ),
    ] = None,
    layout: Annotated[
        str | None,
        typer.Option(
            "--layout",
            help="side (trials next to each other) or overlay (curves and scenes on top of each "
            "other); default: side for up to 4 trials, else overlay.",
        ),
    ] = None,
    spawn: Annotated[
        bool, spawn_option("Also open the written .rrd in a native Rerun viewer.")
    ] = False,
    serve_web: Annotated[
        bool,
        typer.Option(
            "--serve-web",
            help="Also serve it to a browser on 127.0.0.1 (web viewer + gRPC) until Ctrl-C.",
        ),
    ] = False,
    web_port: Annotated[int, typer.Option(help="--serve-web: HTTP port of the web viewer.")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="--serve-web: port of the gRPC server.")] = 9876,
) -> None:
    """Convert the selected trials of recordings into a Rerun recording (.rrd); say how to open it.

    Per trial: camera frames with the detected markers; the 3D scene (crate, hole, bottle, camera).

    Also: marker axes, the planned vs the executed path, contact forces with the 150 N limit.

    And: the phases, crate displacement from marker M3, the outcome and the label history.

    Timelines: trial_time (since each trial's start) and log_time (the recording's clock).

    Without a selection, a recording of up to 4 trials is shown whole.
    """
    if layout not in (None, "side", "overlay"):
        raise InputError(f"--layout {layout!r}: expected side or overlay")
    if spawn and serve_web:
        raise InputError("choose one of --spawn and --serve-web")
    if sum([trial is not None, params is not None, failed, all_trials]) > 1:
        raise InputError("choose one of --trial, --set, --failed, --all")
    if spawn and not has_display():
        raise InputError(
            "--spawn: no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are "
            "unset): leave --spawn out and open the .rrd where there is one, or use --serve-web"
        )
    number = int(trial) if trial is not None and trial.strip().isdigit() else None
    key = trial.strip() if trial is not None and number is None else None
    selection = Selection(
        trial=number, key=key, params=params, failed=failed, all_trials=all_trials
    )
    ds = open_dataset(paths)
    warn(ds.warnings)
    printed = len(ds.warnings)
    try:
        selected = select_trials(
            ds, trial=number, key=key, params=params, failed=failed, all_trials=all_trials
        )
    except InputError as exc:
        raise InputError(_flagged(selection, exc)) from None
    out = output if output is not None else default_output(ds, selection)
    if out.suffix == ".mcap":
        raise InputError(f"--output {out}: would overwrite a recording; expected an .rrd path")
    chosen_layout: TrialLayout | None = (
        "side" if layout == "side" else "overlay" if layout == "overlay" else None
    )
    with progress(transient=True) as bar:
        task = bar.add_task("view", total=len(selected), rate="")
        try:
            write_view(
                ds,
                selected,
                out,
                layout=chosen_layout,
                on_trial=lambda sel, _summary: bar.advance(task),
                selection=selection,
            )
        except ViewExistsError as exc:
            raise ViewExistsError(f"{exc} (give another --output, or remove it)") from None
    warn(ds.warnings[printed:])  # damage met while reading the trials
    shown = chosen_layout or default_layout(len(selected))
    console.print(
        f"wrote {out} ({plural(len(selected), 'trial')}, {shown} layout)",
        markup=False,
        soft_wrap=True,
    )
    if spawn:
        spawn_viewer(out)
    elif serve_web:
        _serve_web(out, web_port=web_port, grpc_port=grpc_port)
    else:
        console.print(f"open it with: rerun {out}", markup=False, soft_wrap=True)


def _rerun(*args: str) -> list[str]:
    return [str(rerun_binary()), *args]


def _flagged(selection: Selection, exc: InputError) -> str:
    """A selection error with the option it is about (the library names the trial or set)."""
    message = str(exc)
    if isinstance(exc, TooManyTrialsError):
        return (
            f"{exc.what}: holds {exc.count} trials; choose with --trial N|KEY, "
            "--set x=..,phi=.., --failed or --all"
        )
    named = selection.trial is not None or selection.key is not None or selection.params
    if named and message.startswith(("trial ", "set ")):
        return f"--{message}"
    return f"--failed: {message}" if selection.failed else message


#: The signals that stop serving: Ctrl-C, a service manager's stop, a closed terminal.
STOP_SERVING = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _serve_web(out: Path, *, web_port: int, grpc_port: int) -> None:
    """Serve ``out`` on loopback until a signal stops it: the web viewer over HTTP, the data
    over gRPC (`rerun --serve-web`). The server runs in a session of its own, so a signal to
    this command's process group (Ctrl-C at a terminal, a service manager's stop) reaches this
    process alone, which stops the server (its ports free) and exits 128 + the signal; SIGINT
    stops it also where it was started with SIGINT ignored (a background job without a
    terminal). Should this process die, Linux ends the server too."""
    url = f"http://{LOOPBACK}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{LOOPBACK}%3A{grpc_port}%2Fproxy"
    args = _rerun(
        "--serve-web",
        "--bind",
        LOOPBACK,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        str(out),
    )
    # CI: no telemetry from the server either; RUST_LOG: only its warnings reach the terminal
    env = {**os.environ, "CI": os.environ.get("CI", "1"), "RUST_LOG": "warn"}
    stopped: list[int] = []
    previous = {
        s: signal.signal(s, lambda signum, _frame: stopped.append(signum)) for s in STOP_SERVING
    }
    try:
        server = subprocess.Popen(
            args,
            env=env,
            stdout=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_die_with_parent(),
        )
        try:
            console.print(f"serving {out}: open {url}  (Ctrl-C to stop)", soft_wrap=True)
            # polled, not one blocking wait: a signal only sets ``stopped``
            while not stopped and (code := server.poll()) is None:
                time.sleep(0.1)
        finally:
            _stop(server)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if stopped:
        raise interrupted(stopped[0], f"stopped serving {out} (the view is kept)")
    err_console.print(
        f"piflog: error: the Rerun web server stopped (exit code {code}; is port {web_port} or "
        f"{grpc_port} in use? see --web-port, --grpc-port)",
        markup=False,
    )
    raise typer.Exit(1)


def _stop(server: subprocess.Popen[bytes]) -> None:
    """End the server and wait for it (its ports are free once it has exited)."""
    if server.poll() is None:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def _die_with_parent() -> Callable[[], None] | None:
    """On Linux: what makes a child get SIGTERM when this process dies (prctl
    PR_SET_PDEATHSIG), run in the child before it starts; elsewhere None. Bound here, in the
    parent: the child only calls it."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def set_death_signal() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)

    return set_death_signal
