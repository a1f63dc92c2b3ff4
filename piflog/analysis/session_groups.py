"""The sessions of an analysis and their scenes: each session's kind and scene digest, the
simulated sessions grouped by the scene they ran (different scenes are not pooled unasked:
:class:`ScenesDiffer`), and what the groups differ in.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from piflog.errors import InputError
from piflog.recording.dataset import Dataset
from piflog.recording.messages import SessionRecord

#: ``extra.format`` of a `piflog learn` session starts with this (``piflog.learn.run``'s
#: ``LEARN_FORMAT``, ``piflog.learn/1``; not imported: learn sits above analysis).
LEARN_FORMAT_PREFIX = "piflog.learn/"


@dataclass(frozen=True)
class SessionEntry:
    """One session of the input (summary.json ``sessions``): its kind (``sim``: a sweep or any
    other simulated run, ``learn``: a `piflog learn` run, ``real``), the digest of the scene
    it recorded (None for a real session, or a simulated one that recorded none), its
    complete trials in the analysis, its seed, and its files."""

    session_id: str
    kind: str
    scene_digest: str | None
    trials: int
    seed: int | None
    files: tuple[str, ...]

    @property
    def simulated(self) -> bool:
        return self.kind != "real"

    def to_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "kind": self.kind,
            "scene_digest": self.scene_digest,
            "trials": self.trials,
            "seed": self.seed,
            "files": list(self.files),
        }


def session_kind(session: SessionRecord) -> str:
    """``real``, ``learn`` or ``sim`` for a session record."""
    if session.source == "real":
        return "real"
    fmt = session.extra.get("format")
    return "learn" if str(fmt or "").startswith(LEARN_FORMAT_PREFIX) else "sim"


def scene_digest(scene: Mapping[str, Any] | None) -> str | None:
    """A short digest (12 hex digits of SHA-256 over the canonical JSON) of a recorded scene:
    equal for equal scenes, whatever the key order; None for no scene."""
    if not scene:
        return None
    text = json.dumps(scene, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping as ``part.key`` -> value."""
    if not isinstance(value, Mapping):
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, item in value.items():
        out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
    return out


def scene_differences(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> list[str]:
    """``part.key: A -> B`` for every value that differs between two recorded scenes, in A's
    key order (then B's keys A lacks); one entry when one of them recorded no scene."""
    if not a or not b:
        return [] if not a and not b else ["one records no scene"]
    fa, fb = _flat(a), _flat(b)
    keys = list(fa) + [k for k in fb if k not in fa]
    missing = "(none)"
    return [
        f"{k}: {fa.get(k, missing)!r} -> {fb.get(k, missing)!r}"
        for k in keys
        if fa.get(k, missing) != fb.get(k, missing)
    ]


def list_sessions(dataset: Dataset, table: pl.DataFrame) -> list[SessionEntry]:
    """Every session of ``dataset`` in file order with its trials in ``table``."""
    files: dict[str, list[str]] = {}
    records: dict[str, SessionRecord] = {}
    for f in dataset.files:
        session = dataset.session(f)
        sid = session.session_id
        records.setdefault(sid, session)
        files.setdefault(sid, []).append(str(f))
    counts = dict(table.group_by("session").len().rows()) if table.height else {}
    return [
        SessionEntry(
            session_id=sid,
            kind=session_kind(record),
            scene_digest=scene_digest(record.scene),
            trials=int(counts.get(sid, 0)),
            seed=record.seed,
            files=tuple(files[sid]),
        )
        for sid, record in records.items()
    ]


def _where(files: list[str]) -> str:
    """Where some files are, in few characters: the folder they share (a sweep's shards), else
    the file; relative to the working directory when below it."""
    parents = {str(Path(f).parent) for f in files}
    place = parents.pop() if len(files) > 1 and len(parents) == 1 else files[0]
    rel = os.path.relpath(place)
    return place if rel.startswith("..") else rel


@dataclass(frozen=True)
class SceneGroup:
    """The simulated sessions that recorded one scene."""

    digest: str | None
    sessions: tuple[SessionEntry, ...]
    scene: Mapping[str, Any] | None

    @property
    def trials(self) -> int:
        return sum(s.trials for s in self.sessions)

    @property
    def name(self) -> str:
        return f"scene {self.digest}" if self.digest else "a scene not recorded"

    def text(self) -> str:
        kinds = sorted({s.kind for s in self.sessions})
        files = [f for s in self.sessions for f in s.files]
        sessions = len(self.sessions)
        return (
            f"{self.name} ({_where(files)}: {sessions} {'/'.join(kinds)} "
            f"session{'' if sessions == 1 else 's'}, {self.trials} trials)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_digest": self.digest,
            "sessions": [s.session_id for s in self.sessions],
            "trials": self.trials,
        }


def scene_groups(dataset: Dataset, sessions: list[SessionEntry]) -> list[SceneGroup]:
    """The simulated sessions grouped by the scene they recorded, in file order (real sessions
    record no simulator scene and join every group)."""
    scenes: dict[str, Mapping[str, Any] | None] = {}
    for f in dataset.files:
        record = dataset.session(f)
        scenes.setdefault(record.session_id, record.scene)
    groups: dict[str | None, list[SessionEntry]] = {}
    for s in sessions:
        if s.simulated:
            groups.setdefault(s.scene_digest, []).append(s)
    return [
        SceneGroup(digest, tuple(members), scenes.get(members[0].session_id))
        for digest, members in groups.items()
    ]


def _differ_text(groups: list[SceneGroup], limit: int = 4) -> str:
    """What the scenes differ in, against the first: the keys and values, a few of them."""
    first = groups[0]
    parts = []
    for other in groups[1:]:
        diffs = scene_differences(first.scene, other.scene)
        shown = "; ".join(diffs[:limit]) + (f"; {len(diffs) - limit} more" if diffs[limit:] else "")
        parts.append(f"{other.name} differs from {first.name} in {shown or 'nothing listed'}")
    return ", ".join(parts)


class ScenesDiffer(InputError):
    """Simulated recordings of different scenes were given together: pooling their trials into
    one map would mix two simulators. ``groups``: the sessions per scene."""

    def __init__(self, groups: list[SceneGroup]) -> None:
        self.groups = groups
        super().__init__(
            f"the simulated recordings hold {len(groups)} different scenes, not pooled into "
            f"one map: {', '.join(g.text() for g in groups)}; {_differ_text(groups)}"
        )


def pooled_text(groups: list[SceneGroup]) -> str:
    """What pooling different scenes pooled, in one line."""
    return (
        f"pooled {len(groups)} different scenes into one map: "
        f"{', '.join(g.text() for g in groups)}; {_differ_text(groups)}"
    )
