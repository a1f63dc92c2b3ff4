"""Entry point of the ``piflog`` command.

Library errors (:class:`piflog.errors.InputError`) and usage errors become one line on stderr
and exit code 2; no traceback reaches the user for bad input.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer

import piflog
from piflog.errors import InputError, PiflogError

#: Subcommand -> the module holding its ``command`` (groups map to their subcommands). Only the
#: module a command line needs is imported: `piflog info` need not load Rerun or OpenCV.
COMMANDS: dict[str, str | dict[str, str]] = {
    "record": {"sim": "piflog.cli.record_sim", "real": "piflog.cli.record_real"},
    "learn": "piflog.cli.learn",
    "plan": "piflog.cli.plan",
    "verify": "piflog.cli.verify",
    "fit": "piflog.cli.fit",
    "analyze": "piflog.cli.analyze",
    "compare": "piflog.cli.compare",
    "view": "piflog.cli.view",
    "info": "piflog.cli.info",
    "doctor": "piflog.cli.doctor",
    "label": "piflog.cli.label",
    "path": "piflog.cli.path",
    "scene": "piflog.cli.scene",
    "calibrate": "piflog.cli.calibrate",
    "import": {"rosbag": "piflog.cli.import_rosbag"},
}
GROUP_HELP = {
    "record": "Record trials: a simulated sweep (sim) or trials at the robot (real).",
    "import": "Import recordings made by other tools.",
}


def help_text(command: Callable[..., Any]) -> str:
    """A command's docstring as its --help: each paragraph's lines joined into one, so that the
    help wraps at the terminal's width instead of at the source's line breaks as well (typer's
    rich help keeps them, and at 80 columns a paragraph came out ragged). A paragraph with a
    run of spaces inside a line is laid out by hand (aligned examples) and kept as it is."""
    paragraphs = inspect.cleandoc(command.__doc__ or "").split("\n\n")
    return "\n\n".join(
        p if any("  " in line.strip() for line in p.splitlines()) else " ".join(p.split())
        for p in paragraphs
    )


def version() -> str:
    """piflog's version, from the installed package's metadata."""
    return piflog.__version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"piflog {version()}")
        raise typer.Exit()


def _root(
    show_version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help="Print piflog's version and exit.",
        ),
    ] = False,
) -> None:
    """Record, analyze and replay robot Peg-in-Hole experiments (MCAP in, Rerun out)."""


class _Interrupted(Exception):
    """A KeyboardInterrupt that left a command (typer would turn it into a silent exit 130)."""


def _interruptible(command: Callable[..., Any]) -> Callable[..., Any]:
    """``command``, with a KeyboardInterrupt it lets out carried past typer to :func:`main`,
    which says so."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except KeyboardInterrupt:
            raise _Interrupted from None

    return run


def build_app(args: list[str]) -> typer.Typer:
    """The typer app, holding every command, or only the one that ``args`` names."""
    app = typer.Typer(
        name="piflog",
        help="Record, analyze and replay robot Peg-in-Hole experiments (MCAP in, Rerun out).",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        rich_markup_mode="rich",
        context_settings={"help_option_names": ["-h", "--help"]},
    )
    # a callback keeps the app a group even when it holds one command (typer would otherwise
    # make that command the whole program and take its name for an argument)
    app.callback()(_root)
    words = [a for a in args if not a.startswith("-")]
    chosen = [words[0]] if words and words[0] in COMMANDS else list(COMMANDS)
    if not words and "--version" in args:  # the version alone: no command's module to load
        chosen = []
    for name in chosen:
        target = COMMANDS[name]
        if isinstance(target, str):
            command = importlib.import_module(target).command
            app.command(name, help=help_text(command))(_interruptible(command))
            continue
        group = typer.Typer(help=GROUP_HELP[name], no_args_is_help=True)
        app.add_typer(group, name=name)
        sub = words[1] if len(chosen) == 1 and len(words) > 1 else None
        for sub_name, module in target.items():
            if sub in target and sub != sub_name:
                continue
            command = importlib.import_module(module).command
            group.command(sub_name, help=help_text(command))(_interruptible(command))
    return app


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns (and exits with) its exit code."""
    args = sys.argv[1:] if argv is None else argv
    try:
        app = build_app(args)
        result = app(args=args, prog_name="piflog", standalone_mode=False)
        code = int(result) if isinstance(result, int) else 0
    except typer.Exit as exc:
        code = exc.exit_code
    except typer.Abort:
        print(f"{_line_start()}piflog: aborted", file=sys.stderr)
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
    except (KeyboardInterrupt, _Interrupted):
        print(f"{_line_start()}piflog: interrupted", file=sys.stderr)
        code = 130
    except PiflogError as exc:
        print(f"piflog: error: {exc}", file=sys.stderr)
        code = 1
    return _exit(code, argv)


def _line_start() -> str:
    """What starts a message on a line of its own: on a terminal, back to the line's start and
    clear it (the terminal's "^C" echo holds the cursor at its end)."""
    return "\r\x1b[2K" if sys.stderr.isatty() else ""


def _exit(code: int, argv: list[str] | None) -> int:
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
