"""Errors raised by the piflog library.

Every error the library raises on purpose derives from :class:`PiflogError`:

- :class:`InputError` (and its kinds :class:`RecordingExistsError`, :class:`NotARecordingError`)
  for something the user gave: a file, a spec, an option, an argument of a library function
  out of its range, data an estimator cannot use;
- :class:`RecordingError` for a recording whose writing failed;
- ``piflog.recording.mcap.damage.DamageError`` and its kinds for bytes of a recording that do
  not decode (a bad CRC, length, opcode, ...): the reader of
  :func:`~piflog.recording.recordfile.open_reader` turns them into reported damage (only the
  parsers of piflog's own :mod:`piflog.recording.mcap` package, such as ``read_chunk``,
  ``chunk_index_at``, ``read_summary_section``, ``parse_summary`` and ``read_attachment``,
  and the trial summary's ``trialcolumns.decode``, raise them to a caller, which reports
  them as damage).

The CLI turns an :class:`InputError` into a one-line message and exit code 2; anything else is
a bug. A ``ValueError`` left in the library guards an internal invariant (a caller inside
piflog broke it): like any other exception, one raised is a bug.
"""

from __future__ import annotations


class PiflogError(Exception):
    """Base class of every error piflog raises on purpose."""


class InputError(PiflogError):
    """The user gave something piflog cannot use: a missing file, a bad spec, a value out of range.

    The message names the input and says what was expected, in one line.
    """


class RecordingExistsError(InputError):
    """A writer was asked to write where a file already is; piflog never overwrites."""


class NotARecordingError(InputError):
    """A file is not an MCAP file, or not one piflog wrote."""


class RecordingError(PiflogError):
    """Writing a recording failed (the writer thread died, the disk is full, ...)."""
