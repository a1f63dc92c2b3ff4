"""The thread that reads a wrench source during a real session, beside the frames.

Its samples, on the recording's clock, wait in a buffer until a trial takes them. A trial's
samples are taken once the stream covers its span (or has ended or stopped), so a fast replay
never closes a trial before its samples arrive.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from piflog.sessions.wrench.record import BATCH_SAMPLES, WrenchSeries
from piflog.sessions.wrench.sources import WrenchSample, WrenchSource

#: A file replayed at its own pace hands its samples over at most this often (they keep
#: their own times; a trial waits at most this long more for its last ones).
PACE_S = 0.01

#: A live source that delivers nothing for this long while a trial waits for it has stopped.
STALL_S = 1.0

#: ... and is still silent this much later (see :meth:`WrenchStream.take`).
CONFIRM_S = 0.1


@dataclass(frozen=True)
class Taken:
    """A trial's samples, and whether the stream covered its whole span (else it had ended or
    stopped before the trial's end; ``until_ns`` is how far it got)."""

    series: WrenchSeries
    covered: bool
    until_ns: int | None


class WrenchStream(threading.Thread):
    """Reads a wrench source on its own thread; its samples, on the recording's clock, wait in
    a buffer until a trial takes them (:meth:`take`) or they fall between trials.

    A file source is paced to its own times when ``realtime`` (as the frames are), else read
    as fast as possible; a ``frames``-clock source waits for :meth:`set_origin` (the first
    frame's time). Counts: ``delivered`` by the source; ``logged`` into trials; ``idle``
    (between trials, or left at the end); ``late`` (arrived after their trial had been closed,
    or out of time order); the source's own ``dropped``.
    """

    def __init__(self, source: WrenchSource, *, realtime: bool, stall_s: float = STALL_S) -> None:
        super().__init__(name="piflog-wrench", daemon=True)
        self.source = source
        self.realtime = realtime
        self.stall_s = stall_s
        self.delivered = 0
        self.logged = 0
        self.idle = 0
        self.late = 0
        self.warnings: list[str] = []
        self.error: BaseException | None = None
        self.ended = False
        self._cond = threading.Condition()
        self._times: list[int] = []
        self._samples: list[WrenchSample] = []
        self._latest: int | None = None
        self._covered: int | None = None  # no sample will come at or before this time
        self._closed_until: int | None = None
        self._held_from: int | None = None  # a trial's start: its samples wait for take()
        self._origin: int | None = 0 if source.clock == "unix" else None
        self._origin_set = threading.Event()
        if self._origin is not None:
            self._origin_set.set()
        self._halt = threading.Event()
        self._last_arrival = time.monotonic()
        self._stalled = False

    @property
    def dropped(self) -> int:
        return int(self.source.dropped)

    def set_origin(self, origin_ns: int) -> None:
        """The recording time of t = 0 of a ``frames``-clock source (the first frame's)."""
        if self._origin is None:
            self._origin = int(origin_ns)
            self._origin_set.set()

    def run(self) -> None:
        try:
            while not self._origin_set.wait(0.1):
                if self._halt.is_set():
                    return
            origin = self._origin
            assert origin is not None
            samples = iter(self.source.samples())
            if self.source.live:
                for sample in samples:
                    if self._halt.is_set():
                        break
                    t = origin + sample.time_ns
                    self._publish(sample, t, t)
                return
            # a file: samples due by now go out together, and the thread wakes at most every
            # PACE_S (500 wake-ups a second cost the frames' threads more than the samples do)
            batch: list[tuple[WrenchSample, int, int | None]] = []
            current = next(samples, None)
            while current is not None and not self._halt.is_set():
                upcoming = next(samples, None)
                t = origin + current.time_ns
                if self.realtime and t > time.time_ns():
                    self._publish_all(batch)
                    batch = []
                    if not self._sleep_until(max(t, time.time_ns() + round(PACE_S * 1e9))):
                        break
                covered = None if upcoming is None else origin + upcoming.time_ns - 1
                batch.append((current, t, covered))
                if len(batch) >= BATCH_SAMPLES:
                    self._publish_all(batch)
                    batch = []
                current = upcoming
            self._publish_all(batch)
        except BaseException as exc:
            self.error = exc
            if not self._halt.is_set():
                self._warn(
                    f"wrench source {self.source.name} stopped: {exc}; the trials go on, "
                    "their forces from the samples that came"
                )
        finally:
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def _sleep_until(self, t_ns: int) -> bool:
        """Wait until the recording's (wall) clock reaches ``t_ns``; False when halted."""
        while True:
            wait = (t_ns - time.time_ns()) / 1e9
            if wait <= 0:
                return True
            if self._halt.wait(min(wait, 0.1)):
                return False

    def _warn(self, text: str) -> None:
        with self._cond:
            self.warnings.append(text)

    def _publish_all(self, batch: Sequence[tuple[WrenchSample, int, int | None]]) -> None:
        if batch:
            with self._cond:
                for sample, t_ns, covered in batch:
                    self._publish(sample, t_ns, covered)

    def _publish(self, sample: WrenchSample, t_ns: int, covered: int | None) -> None:
        with self._cond:
            self.delivered += 1
            now = time.monotonic()
            if self._stalled:
                self._stalled = False
                self.warnings.append(
                    f"wrench source {self.source.name}: samples again after "
                    f"{now - self._last_arrival:.1f} s without"
                )
            self._last_arrival = now
            if (self._latest is not None and t_ns <= self._latest) or (
                self._closed_until is not None and t_ns <= self._closed_until
            ):
                self.late += 1
            else:
                self._latest = t_ns
                self._times.append(t_ns)
                self._samples.append(sample if sample.time_ns == t_ns else _restamped(sample, t_ns))
            self._covered = covered if covered is not None else self._covered
            self._cond.notify_all()

    def take(self, start_ns: int, end_ns: int) -> Taken:
        """The samples within ``[start_ns, end_ns]``, once the stream covers ``end_ns`` (or
        has ended, or stopped: a live source silent for ``stall_s``, warned about once).
        Everything up to ``end_ns`` leaves the buffer; later samples at or before it are
        late."""
        with self._cond:
            # Silence counts from this wait's start too (a reading thread the machine starved
            # before its first sample, or between trials, is not a stopped source), and is
            # confirmed after a short wait: a machine that paused both threads wakes this one
            # first as often as not, with the reader's samples about to arrive.
            waiting_since = time.monotonic()
            suspected: float | None = None
            while not (self.ended or (self._covered is not None and self._covered >= end_ns)):
                if self._stalled:
                    break
                now = time.monotonic()
                if now - max(self._last_arrival, waiting_since) <= self.stall_s:
                    suspected = None
                elif suspected is None:
                    suspected = now
                elif now - suspected >= CONFIRM_S:
                    self._stalled = True
                    last = (
                        "none yet"
                        if self._latest is None
                        else f"the last {_ago(self._latest, end_ns)} before this trial's end"
                    )
                    self.warnings.append(
                        f"wrench source {self.source.name}: no sample for "
                        f"{self.stall_s:g} s ({last}): it has stopped; the trials go on, "
                        "their forces from the samples that came"
                    )
                    break
                self._cond.wait(0.02)
            covered = self._covered is not None and self._covered >= end_ns
            until = self._latest
            a = bisect.bisect_left(self._times, start_ns)
            b = bisect.bisect_right(self._times, end_ns)
            taken = self._samples[a:b]
            self.idle += a
            self.logged += b - a
            del self._times[:b], self._samples[:b]
            self._closed_until = max(end_ns, self._closed_until or end_ns)
            self._held_from = None
        return Taken(WrenchSeries.from_samples(taken), covered, until)

    def hold_from(self, start_ns: int) -> None:
        """A trial starts at ``start_ns``: no sample from then on is discarded until the
        trial's :meth:`take` (a frame seen after the trial has stopped, but before its samples
        are taken, would otherwise discard them all)."""
        with self._cond:
            self._held_from = int(start_ns)

    def discard_before(self, t_ns: int) -> None:
        """Samples before ``t_ns`` fall between trials: out of the buffer (those of a trial
        not yet taken stay: :meth:`hold_from`)."""
        with self._cond:
            if self._held_from is not None:
                t_ns = min(t_ns, self._held_from)
            k = bisect.bisect_left(self._times, t_ns)
            if k:
                self.idle += k
                del self._times[:k], self._samples[:k]

    def finish(self) -> None:
        """Stop reading; samples still buffered count as between trials."""
        self._halt.set()
        self.source.close()
        if self.is_alive():
            self.join(timeout=5)
        with self._cond:
            self.idle += len(self._samples)
            self._times.clear()
            self._samples.clear()

    def counts(self) -> dict[str, Any]:
        return {
            "delivered": self.delivered,
            "logged": self.logged,
            "between_trials": self.idle,
            "late": self.late,
            "dropped": self.dropped,
        }


def _restamped(sample: WrenchSample, t_ns: int) -> WrenchSample:
    return WrenchSample(t_ns, sample.force_n, sample.torque_nm, sample.tcp, sample.joints_rad)


def _ago(t_ns: int, ref_ns: int) -> str:
    return f"{(ref_ns - t_ns) / 1e9:.2f} s"
