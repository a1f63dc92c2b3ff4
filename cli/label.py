"""`piflog label`: give trials an outcome label d after the fact (kept in a sidecar file)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import InputError
from piflog.model import OutcomeLabel
from piflog.recording import Label, read_labels_csv
from piflog.recording.labels import label_recording

from .common import console, warn


def command(
    recording: Annotated[
        Path,
        typer.Argument(help="The recording (.mcap) whose trials to label.", show_default=False),
    ],
    trial: Annotated[
        int | None,
        typer.Option(help="The trial to label: its 1-based position in the recording."),
    ] = None,
    d: Annotated[
        str | None,
        typer.Option(
            "--d",
            help="The label d, 0..5: 0 fell, 1 failure, 2..5 success with big, medium, "
            "small, no contact force.",
        ),
    ] = None,
    note: Annotated[str, typer.Option(help="A free-form note kept with the label.")] = "",
    from_csv: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="Label many trials from a CSV file with the header trial,d[,note].",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Label trials of a recording with the outcome d (0..5, the paper's meaning).

    One trial:    piflog label REC --trial N --d D [--note TEXT]
    Many trials:  piflog label REC --from labels.csv   (header trial,d[,note])

    N is the trial's 1-based position in the recording (column "trial" of
    the trial table). Labels go to a sidecar NAME.labels.mcap beside the
    recording, which is never rewritten. Labelling a trial again adds a
    label: the latest wins in the trial table, and the history is kept.
    Every label is checked before anything is written. A damaged sidecar
    is never silently replaced: it is kept beside the new one as
    NAME.labels.mcap.damaged-<UTC>, and the labels still readable in it
    are carried over.

    A label decides a real trial's d and success. A simulated trial keeps
    the simulator's verdict: its label is recorded beside it (label_d) and
    changes neither, which the command says.
    """
    if from_csv is not None:
        if trial is not None or d is not None or note:
            raise InputError("--from: give either --from CSV or --trial/--d/--note, not both")
        labels = read_labels_csv(from_csv)
    else:
        if trial is None or d is None:
            raise InputError("label: expected --trial N --d D (or --from labels.csv)")
        labels = [Label(trial, OutcomeLabel.parse(d, what="--d"), note)]
    done = label_recording(recording, labels)
    written = done.written
    if written.damage is not None:
        warn([f"{written.damage}; kept it as {written.damaged_copy}"])
    for label in labels:
        line = f"{recording}: trial {label.trial} labelled d={int(label.d)} ({label.d.meaning})"
        if done.simulated:
            kept = done.kept_d.get(label.trial)
            verdict = "no verdict" if kept is None else f"d={int(kept)} ({kept.meaning})"
            line += (
                f"; a simulated trial: the label is kept beside the simulator's verdict and "
                f"does not change its d, which stays {verdict}"
            )
        console.print(line, markup=False, soft_wrap=True)
    console.print(
        f"labels kept in {written.sidecar} ({written.history} in its history)",
        markup=False,
        soft_wrap=True,
    )
