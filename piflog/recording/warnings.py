"""What a read of recordings met and read on past, as typed warnings (:attr:`Dataset.warnings`).

Each warning is a frozen dataclass: the fields a program can use (the file, the damage and its
cause, the trials it cost, ...) and :attr:`PiflogWarning.text`, the one line the command line
prints (``str(warning)`` is the same line). The command line renders any of them
(``cli/common.py``'s ``warn``) and adds how to repair a :class:`NotClosedWarning`; the
library's own words never name a command.

::

    PiflogWarning                  about one file (``path``)
    ├── DamageWarning              a damaged byte range skipped (a :class:`Damage`)
    ├── UndecodableWarning         a message whose payload does not decode by its schema
    ├── SessionCopyWarning         the session record damaged, its copy read instead
    ├── NotClosedWarning           no summary (writer killed): read by linear scan
    ├── NoTrialSummaryWarning      closed, but no usable trial summary: read from its messages
    ├── TrialLeftOutWarning        a trial whose records hold values the table cannot take
    ├── SidecarDamageWarning       a damaged labels sidecar (the labels still read)
    └── UnreadableFileWarning      a file damaged beyond reading, left out of the dataset
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from piflog.recording.mcap.damage import Damage


@dataclass(frozen=True)
class PiflogWarning:
    """Something a read met and went on past, about the file ``path``."""

    path: Path

    @property
    def text(self) -> str:
        """The one line that says it, beginning with the file."""
        return f"{self.path}: {self.detail}"

    @property
    def detail(self) -> str:
        """What is wrong, without the file."""
        raise NotImplementedError  # each subclass says it

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class DamageWarning(PiflogWarning):
    """A damaged chunk or byte range, skipped; ``cost``: the trials it held, in words."""

    damage: Damage
    cost: str = ""

    @property
    def cause(self) -> str:
        """What failed to decode (one of :data:`~piflog.recording.mcap.damage.DAMAGE_CAUSES`)."""
        return self.damage.cause

    @property
    def detail(self) -> str:
        damage = self.damage
        if damage.kind == "magic":
            return "leading MCAP magic damaged; read on"
        if damage.kind == "summary":
            return damage.problem
        what = (
            f"damaged chunk at byte {damage.offset}"
            if damage.kind == "chunk"
            else f"{damage.length} damaged bytes at byte {damage.offset}"
        )
        return f"{what} skipped ({damage.problem}): {self.cost}"


@dataclass(frozen=True)
class UndecodableWarning(PiflogWarning):
    """A message (or several) in the chunk at byte ``offset`` whose payload does not decode by
    its schema (JSON or protobuf), skipped; ``cost``: what it cost, in words."""

    offset: int
    problem: str
    cost: str
    #: "message" (one, met reading the trial table) or "message(s)" (reading a trial)
    messages: str = "message"
    cause = "schema"

    @property
    def detail(self) -> str:
        return (
            f"undecodable {self.messages} in the chunk at byte {self.offset} skipped "
            f"({self.problem}): {self.cost}"
        )


@dataclass(frozen=True)
class SessionCopyWarning(PiflogWarning):
    """The session record in the file is damaged; its copy in the summary was read."""

    @property
    def detail(self) -> str:
        return "the session record in the file is damaged; read its copy from the summary"


@dataclass(frozen=True)
class NotClosedWarning(PiflogWarning):
    """A recording that was not closed (no summary: its writer was killed), read by linear
    scan: ``complete`` trials kept, ``incomplete`` ones left out, ``torn_bytes`` dropped."""

    complete: int
    incomplete: int
    torn_bytes: int

    @property
    def detail(self) -> str:
        lost = (
            f"{self.torn_bytes} bytes at the torn tail dropped"
            if self.torn_bytes
            else "no tail lost"
        )
        n = self.incomplete
        unfinished = f", {n} unfinished trial{'s' * (n != 1)} left out" * bool(n)
        kept = f"{self.complete} complete trial{'s' * (self.complete != 1)} kept"
        return (
            "recording was not closed (no summary; writer killed?): read by linear scan, "
            f"{kept}{unfinished}, {lost}"
        )


@dataclass(frozen=True)
class TrialLeftOutWarning(PiflogWarning):
    """Trial ``trial`` left out of the trial table: its records decode but hold values of the
    wrong type."""

    trial: int

    @property
    def detail(self) -> str:
        return f"trial {self.trial} left out: its records hold values of the wrong type (damaged?)"


@dataclass(frozen=True)
class SidecarDamageWarning(PiflogWarning):
    """A damaged labels sidecar (``path``); ``problem``: what the sidecar reader says (the
    labels that could be read were)."""

    problem: str

    @property
    def text(self) -> str:
        return self.problem  # the sidecar reader's line names the sidecar itself

    @property
    def detail(self) -> str:
        return self.problem.removeprefix(f"{self.path}: ")


@dataclass(frozen=True)
class UnreadableFileWarning(PiflogWarning):
    """A file damaged beyond reading (or not begun), left out of a dataset of several files;
    ``problem``: why it cannot be read."""

    problem: str

    @property
    def detail(self) -> str:
        return f"{self.problem}; left out"


@dataclass(frozen=True)
class NoTrialSummaryWarning(PiflogWarning):
    """A closed recording without a usable trial summary (made before piflog wrote one, or its
    summary damaged, ``problem`` says which): its trial table is read from its messages."""

    problem: str

    @property
    def detail(self) -> str:
        return f"{self.problem}: its trial table is read from the messages (slower)"
