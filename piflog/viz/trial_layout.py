"""Where one trial's data go in Rerun: its entity subtree ``/trials/<tag>/...``
(:class:`TrialPaths`) and its two timelines, ``trial_time`` (since the trial's start) and
``log_time`` (the MCAP log time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

TRIALS_ROOT = "/trials"


@dataclass(frozen=True)
class TrialPaths:
    """The entity paths of one trial's subtree. Blueprints use these, never string literals."""

    tag: str

    @property
    def root(self) -> str:
        return f"{TRIALS_ROOT}/{self.tag}"

    @property
    def scene(self) -> str:
        return f"{self.root}/scene"

    @property
    def camera(self) -> str:
        return f"{self.scene}/camera"

    @property
    def image(self) -> str:
        return f"{self.camera}/image"

    @property
    def detections(self) -> str:
        return f"{self.image}/detections"

    @property
    def force(self) -> str:
        return f"{self.root}/force"

    @property
    def phase(self) -> str:
        return f"{self.root}/phase"

    @property
    def displacement(self) -> str:
        return f"{self.root}/displacement"

    @property
    def outcome(self) -> str:
        return f"{self.root}/outcome"


def time_columns(t_ns: Sequence[int] | np.ndarray, start_ns: int) -> list[rr.TimeColumn]:
    t = np.asarray(t_ns, dtype=np.int64)
    return [
        rr.TimeColumn("trial_time", duration=(t - start_ns).astype("timedelta64[ns]")),
        rr.TimeColumn("log_time", timestamp=t.astype("datetime64[ns]")),
    ]


def set_time(rec: rr.RecordingStream, t_ns: int, start_ns: int) -> None:
    rec.set_time("trial_time", duration=np.timedelta64(int(t_ns) - start_ns, "ns"))
    rec.set_time("log_time", timestamp=np.datetime64(int(t_ns), "ns"))
