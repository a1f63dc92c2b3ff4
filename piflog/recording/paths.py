"""Which recording files a list of files, folders and globs names (label sidecars left out)."""

from __future__ import annotations

import glob
from collections.abc import Iterable
from pathlib import Path

from piflog.errors import InputError
from piflog.recording.sidecar import SIDECAR_SUFFIX


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files, folders (their ``*.mcap``, recursively, without label sidecars) and globs."""
    out: list[Path] = []
    for item in paths:
        text = str(item)
        matches = sorted(glob.glob(text, recursive=True)) if glob.has_magic(text) else [text]
        if glob.has_magic(text):  # a glob like *.mcap also matches the label sidecars
            matches = [m for m in matches if not m.endswith(SIDECAR_SUFFIX)]
        if not matches:
            raise InputError(f"{text}: no file matches (expected .mcap recordings or a folder)")
        for match in matches:
            p = Path(match)
            if p.is_dir():
                found = sorted(f for f in p.rglob("*.mcap") if not f.name.endswith(SIDECAR_SUFFIX))
                if not found:
                    raise InputError(f"{p}: folder holds no .mcap recording")
                out.extend(found)
            elif p.exists():
                out.append(p)
            else:
                raise InputError(f"{p}: no such file or folder")
    unique: dict[Path, None] = {}
    for p in out:
        unique.setdefault(p.resolve(), None)
    return list(unique)
