"""Damage: bytes of an MCAP file that do not decode, raised where found as a
:class:`DamageError` of a named cause (:data:`DAMAGE_CAUSES`), and reported as a
:class:`Damage`, the byte range that was skipped."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from piflog.errors import NotARecordingError, PiflogError


class UnreadableRecordingError(NotARecordingError):
    """A file of which nothing can be read as a piflog recording: damaged beyond reading, or
    not begun (a writer has only just created it)."""


class DamageError(PiflogError):
    """Bytes of a recording that do not decode, raised where the decoding fails; the reader
    turns it into a :class:`Damage` (its :attr:`kind` becomes the damage's ``cause``).

    Only these are damage: any other exception met while reading a file is a bug of piflog's
    and propagates as one. The subclasses below are the ways a file's bytes can be wrong."""

    #: what failed to decode (one of :data:`DAMAGE_CAUSES`)
    kind: ClassVar[str] = "damage"

    def __init__(self, problem: str, offset: int | None = None) -> None:
        super().__init__(problem)
        self.problem = problem
        #: the byte offset in the file where it was found (None: not known where it is raised)
        self.offset = offset


class CrcMismatch(DamageError):
    """A chunk's (or the summary's) CRC does not match its bytes."""

    kind = "crc"


class BadLength(DamageError):
    """A length field that does not fit: a record running past its chunk, its summary or the
    file, one its fields do not fill, a chunk whose size disagrees with its head."""

    kind = "length"


class BadOpcode(DamageError):
    """No record of the kind expected where one must begin (an opcode MCAP does not know, or
    not a chunk where an index points)."""

    kind = "opcode"


class DecompressionFailed(DamageError):
    """A chunk whose compressed records do not decompress (zstd or lz4 fails, an unknown
    compression name)."""

    kind = "compression"


class BadField(DamageError):
    """A record's field that does not decode or cannot hold: text that is not UTF-8, a map
    whose length is not a whole number of entries, an offset outside the file."""

    kind = "field"


class BadMagic(DamageError):
    """The leading MCAP magic is damaged (the file is read on)."""

    kind = "magic"


class MissingIndex(DamageError):
    """A summary that lacks the chunk indexes its statistics count."""

    kind = "index"


class SchemaDecodeFailed(DamageError):
    """A message whose payload does not decode by its schema (JSON or protobuf), or lacks what
    its channel promises (raised by the reader above, at the chunk holding it)."""

    kind = "schema"


#: Every ``cause`` a :class:`Damage` can have.
DAMAGE_CAUSES = frozenset(
    cls.kind
    for cls in (
        CrcMismatch,
        BadLength,
        BadOpcode,
        DecompressionFailed,
        BadField,
        BadMagic,
        MissingIndex,
        SchemaDecodeFailed,
    )
)


@dataclass(frozen=True)
class Damage:
    """A byte range of a file that was skipped."""

    offset: int
    length: int
    problem: str
    #: "chunk" (through its index), "bytes" (found by the linear scan), "summary", "magic"
    kind: str = "chunk"
    #: the topics the chunk held, from its index (empty when not known)
    topics: frozenset[str] = frozenset()
    #: the chunk's time span, from its index (None when not known)
    start_ns: int | None = None
    end_ns: int | None = None
    #: what failed to decode there: the :attr:`DamageError.kind` (one of
    #: :data:`DAMAGE_CAUSES`; "" for a byte range that is only a span to cost, not damage)
    cause: str = ""

    @classmethod
    def of(cls, exc: DamageError, offset: int, length: int, kind: str, **where: Any) -> Damage:
        """The damage ``exc`` found in the byte range ``[offset, offset + length)``."""
        return cls(offset, length, exc.problem, kind, cause=exc.kind, **where)
