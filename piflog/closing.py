"""Things used in a ``with`` block that close themselves at its end, written once."""

from __future__ import annotations

from types import TracebackType
from typing import Self


class Closing:
    """A mixin: ``with thing:`` gives ``thing`` and calls its :meth:`close` at the block's end,
    whether the block raised or not."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
