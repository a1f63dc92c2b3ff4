"""Errors raised by the piflog library.

Every error the library raises on purpose derives from :class:`PiflogError`. The CLI turns an
:class:`InputError` into a one-line message and exit code 2; anything else is a bug.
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
