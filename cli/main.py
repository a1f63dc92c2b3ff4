"""Entry point of the ``piflog`` command.

Library errors (:class:`piflog.errors.InputError`) and usage errors become one line on stderr
and exit code 2; no traceback reaches the user for bad input.
"""

from __future__ import annotations

import sys

import typer

from cli import (
    analyze,
    calibrate,
    doctor,
    import_rosbag,
    info,
    label,
    path,
    record_real,
    record_sim,
    view,
)
from piflog.errors import InputError, PiflogError

app = typer.Typer(
    name="piflog",
    help="Record, analyze and replay robot Peg-in-Hole experiments (MCAP in, Rerun out).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
)
record_app = typer.Typer(
    help="Record trials: a simulated sweep (sim) or trials at the robot (real).",
    no_args_is_help=True,
)
import_app = typer.Typer(help="Import recordings made by other tools.", no_args_is_help=True)
app.add_typer(record_app, name="record")
app.add_typer(import_app, name="import")

record_app.command("sim")(record_sim.command)
record_app.command("real")(record_real.command)
import_app.command("rosbag")(import_rosbag.command)
app.command("analyze")(analyze.command)
app.command("view")(view.command)
app.command("info")(info.command)
app.command("doctor")(doctor.command)
app.command("label")(label.command)
app.command("path")(path.command)
app.command("calibrate")(calibrate.command)


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns (and exits with) its exit code."""
    args = sys.argv[1:] if argv is None else argv
    try:
        result = app(args=args, prog_name="piflog", standalone_mode=False)
        code = int(result) if isinstance(result, int) else 0
    except typer.Exit as exc:
        code = exc.exit_code
    except typer.Abort:
        print("piflog: aborted", file=sys.stderr)
        code = 130
    except typer.TyperException as exc:  # usage errors: bad option, missing argument
        if type(exc).__name__ == "NoArgsIsHelpError":  # the help was shown: not an error
            return _exit(0, argv)
        ctx = getattr(exc, "ctx", None)
        where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        print(f"piflog: error: {exc.format_message()}{where}", file=sys.stderr)
        code = 2
    except InputError as exc:
        print(f"piflog: error: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("piflog: interrupted", file=sys.stderr)
        code = 130
    except PiflogError as exc:
        print(f"piflog: error: {exc}", file=sys.stderr)
        code = 1
    return _exit(code, argv)


def _exit(code: int, argv: list[str] | None) -> int:
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
