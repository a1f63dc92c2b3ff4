"""Writing a recording: one :class:`Recorder` per MCAP file, one :class:`TrialLog` per trial.

::

    with Recorder("recordings/s1.mcap", SessionInfo(source="real")) as rec:
        rec.log_calibration(intrinsics)
        with rec.trial(ActionParams(3.5, 5.0), rep=1) as trial:
            trial.log_image(jpeg_bytes)
            trial.set_outcome(TrialOutcome(success=True, d=OutcomeLabel.SUCCESS_NO_FORCE))

One writer thread owns the file; every ``log_*`` call only encodes and enqueues, so a camera
thread and the main thread can log into the same trial at once. What goes in which chunk, and
when it reaches the disk: :mod:`piflog.recording.chunkedfile`.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Self

import numpy as np

from piflog.closing import Closing
from piflog.displacement import MARKER
from piflog.errors import InputError, RecordingError, RecordingExistsError
from piflog.model import ActionParams, CameraIntrinsics, Perturbation, Pose, TrialOutcome
from piflog.recording import channels as ch
from piflog.recording.channels import Channel
from piflog.recording.chunkedfile import FileWriter, ImageItem, Item
from piflog.recording.messages import (
    ContactForceRecord,
    DetectedMarker,
    MarkerDetectionsRecord,
    OutcomeRecord,
    PathPoint,
    PhaseRecord,
    ServoStepRecord,
    TrialStartRecord,
    WrenchRecord,
)
from piflog.recording.session import SessionInfo
from piflog.recording.trialcolumns import SummaryColumns
from piflog.recording.trialsummary import POSE_SOURCES, PoseBatches, summary_row
from piflog.recording.wire import (
    camera_calibration,
    compressed_image_parts,
    frame_transforms_bytes,
    frame_transforms_series_bytes,
)


# Queue items: a message, a list of them for a trial's held messages (one queue operation per
# trial, not per message), a batch of camera frames, a _Marker for control.
@dataclass(frozen=True)
class _Images:
    """A batch of camera frames for the writer thread: one image chunk."""

    items: list[ImageItem]


@dataclass(frozen=True)
class _Marker:
    kind: str  # "trial_end" | "close" | "sync" | "abort"
    done: threading.Event | None = None


class Recorder(Closing):
    """Writes one MCAP recording. Refuses to overwrite: the file must not exist.

    Use as a context manager; closing writes the summary and indexes. ``chunk_size`` bounds the
    image chunks, and the bulk chunks a long trial's messages are written in (a trial's
    messages are held until it ends and then written, its outcome last).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        session: SessionInfo,
        *,
        chunk_size: int = 4 * 1024 * 1024,
        fsync_interval_s: float = 1.0,
        queue_size: int = 4096,
    ) -> None:
        self.path = Path(path)
        self.session = session
        self._chunk_size = chunk_size
        self._fsync_interval_s = fsync_interval_s
        self._queue: queue.Queue[Item | list[Item] | _Images | _Marker] = queue.Queue(
            maxsize=queue_size
        )
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._trial_count = 0
        self._open_trial: TrialLog | None = None
        #: one row a trial that ended, for the trial summary written at close
        self._summary = SummaryColumns()
        self._session_record = session.to_record()
        self._lock = threading.Lock()
        self._closed = False
        # Camera frames are batched here, one image chunk of about ``chunk_size`` a batch,
        # and handed to the writer thread a batch at a time: one queue hand-over per frame
        # made the two threads fight for the GIL and doubled the CPU time of writing images.
        # Frames are not on disk before their chunk ends anyway.
        self._images: list[ImageItem] = []
        self._images_bytes = 0
        self._images_lock = threading.Lock()
        # held by whoever writes to the file: the writer thread, or a closing trial that finds
        # the writer idle and writes its own chunks (no hand-over between threads)
        self._io_lock = threading.Lock()
        self._file_writer: FileWriter | None = None

    # -- life cycle

    def __enter__(self) -> Self:
        self.open()
        return self

    def open(self) -> None:
        if not self.path.parent.is_dir():
            raise InputError(f"{self.path}: folder {self.path.parent} does not exist")
        try:
            stream = open(self.path, "xb")  # noqa: SIM115 (the writer thread closes it); "x": never overwrite
        except FileExistsError:
            raise RecordingExistsError(
                f"{self.path}: already exists; piflog never overwrites a recording"
            ) from None
        file_writer = FileWriter(stream, self._chunk_size, self._fsync_interval_s)
        self._file_writer = file_writer
        self._thread = threading.Thread(
            target=self._run, args=(file_writer, stream), name=f"piflog-writer:{self.path.name}"
        )
        self._thread.daemon = True
        self._thread.start()
        now = self.session.created_ns
        self._put((ch.SESSION, now, self._session_record.encode(), 0))
        if self.session.camera is not None:
            self.log_calibration(self.session.camera, time_ns=now)
        self._put(_Marker("trial_end"))  # the session record reaches the disk at once

    def _run(self, file_writer: FileWriter, stream: IO[bytes]) -> None:
        try:
            while True:
                item = self._queue.get()
                with self._io_lock:
                    if isinstance(item, _Marker):
                        if item.kind == "abort":  # writing failed elsewhere: just stop
                            return
                        if item.kind == "close":
                            file_writer.finish(self._summary)
                            return
                        file_writer.end_trial(force_sync=item.kind == "sync")
                        if item.done is not None:
                            item.done.set()
                    elif isinstance(item, _Images):
                        file_writer.image_chunk(item.items)
                    elif isinstance(item, list):
                        for message in item:
                            file_writer.message(*message)
                    else:
                        file_writer.message(*item)
                    self._queue.task_done()
        except BaseException as exc:  # kept and raised on the caller's thread
            self._error = exc
            while True:  # unblock producers and any waiter
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if isinstance(item, _Marker) and item.done is not None:
                    item.done.set()
        finally:
            with self._io_lock:
                stream.close()

    def _check(self) -> None:
        if self._error is not None:
            raise RecordingError(f"{self.path}: writing failed: {self._error}") from self._error
        if self._thread is None or self._closed:
            raise RecordingError(f"{self.path}: recorder is not open")

    def _put(self, item: Item | list[Item] | _Images | _Marker) -> None:
        self._check()
        while True:
            try:
                self._queue.put(item, timeout=0.5)
                return
            except queue.Full:
                self._check()

    def _put_image(self, item: ImageItem) -> None:
        with self._images_lock:
            self._images.append(item)
            self._images_bytes += sum(len(part) for part in item[2])
            if self._images_bytes >= self._chunk_size:
                self._put_images()

    def _put_images(self) -> None:
        """Hand the batched frames, one image chunk, to the writer thread (call with
        ``_images_lock`` held)."""
        if self._images:
            batch, self._images, self._images_bytes = self._images, [], 0
            self._put(_Images(batch))

    def _flush_images(self) -> None:
        with self._images_lock:
            self._put_images()

    def sync(self) -> None:
        """Write everything logged so far and fsync it; returns once it is on disk."""
        done = threading.Event()
        self._flush_images()
        self._put(_Marker("sync", done))
        while not done.wait(0.5):
            self._check()
        self._check()

    def close(self) -> None:
        """Write the summary and close the file. Safe to call twice."""
        if self._closed or self._thread is None:
            return
        try:
            if self._open_trial is not None:
                self._open_trial.close()
        finally:  # a write that failed there must not leave the thread and the file open
            self._close_writer()

    def _close_writer(self) -> None:
        assert self._thread is not None
        if self._error is None:
            self._flush_images()
            self._queue.put(_Marker("close"))
        elif self._thread.is_alive():
            # a write failed on a closing trial's thread (:meth:`_write_now`): the writer
            # thread still waits for work; without this it waited forever
            self._queue.put(_Marker("abort"))
        self._thread.join()
        self._closed = True
        if self._error is not None:
            raise RecordingError(f"{self.path}: writing failed: {self._error}") from self._error

    # -- logging

    def log(self, channel: Channel, payload: bytes, *, time_ns: int, trial: int = 0) -> None:
        """Low-level: enqueue one encoded message (``trial`` 0 = outside any trial)."""
        if channel.chunk == "image":
            self._check()
            self._put_image((channel, int(time_ns), (payload,), trial))
        else:
            self._put((channel, int(time_ns), payload, trial))

    def log_calibration(self, intrinsics: CameraIntrinsics, *, time_ns: int | None = None) -> None:
        t = time.time_ns() if time_ns is None else time_ns
        msg = camera_calibration(intrinsics, t)
        self.log(ch.CAMERA_CALIBRATION, msg.SerializeToString(), time_ns=t)

    def trial(
        self,
        params: ActionParams,
        *,
        rep: int = 1,
        seed: int | None = None,
        key: str | None = None,
        blind: bool | None = None,
        perturbation: Perturbation | None = None,
        path: Sequence[PathPoint] | None = None,
        time_ns: int | None = None,
    ) -> TrialLog:
        """Begin the next trial. ``key`` identifies it within the session (default
        ``x=..,phi=..,rep=..``); a resumed sweep writes the same key again in a new file."""
        self._check()
        with self._lock:
            if self._open_trial is not None:
                raise RecordingError(f"{self.path}: trial {self._open_trial.number} is still open")
            if rep < 1:
                raise InputError(f"rep {rep}: expected an integer >= 1")
            self._trial_count += 1
            start = time.time_ns() if time_ns is None else int(time_ns)
            log = TrialLog(
                self,
                number=self._trial_count,
                params=params,
                rep=rep,
                start_ns=start,
            )
            self._open_trial = log
        start_record = TrialStartRecord(
            trial=log.number,
            key=key or f"{params},rep={rep}",
            x_mm=float(params.x_mm),
            phi_deg=float(params.phi_deg),
            rep=int(rep),
            seed=seed,
            blind=self.session.blind if blind is None else bool(blind),
            perturbation=perturbation,
            path=None if path is None else tuple(path),
            start_ns=start,
        )
        log._log(ch.TRIAL_START, start_record.encode(), start)
        log.start_record = start_record
        return log

    def _trial_closed(self, log: TrialLog, held: list[Item]) -> None:
        with self._lock:
            if self._open_trial is log:
                self._open_trial = None
        # Wait until the trial's chunks are written and flushed to the OS: once the trial has
        # ended for the caller, a SIGKILL can no longer lose it. (A sweep keeps every core
        # busy, so overlapping the write with the next trial would gain nothing.)
        self._flush_images()
        if not self._write_now(held):
            done = threading.Event()
            self._put(held)
            self._put(_Marker("trial_end", done))
            while not done.wait(0.5):
                self._check()
            self._check()
        if log.start_record is not None:  # its messages are written: it is in the file
            row = summary_row(self._session_record, log.start_record, log._outcome, log._m3)
            self._summary.append(row)

    def _write_now(self, held: list[Item]) -> bool:
        """Write a closing trial's chunks on the calling thread if the writer thread has
        nothing queued or in hand (the usual case in a sweep): the same writes in the same
        order, without waking another thread and waiting for it. False: queue them instead."""
        with self._io_lock:
            writer = self._file_writer
            if writer is None or self._error is not None or self._queue.unfinished_tasks:
                return False
            try:
                for message in held:
                    writer.message(*message)
                writer.end_trial()
            except BaseException as exc:
                self._error = exc
                raise RecordingError(f"{self.path}: writing failed: {exc}") from exc
        return True


class TrialLog(Closing):
    """Logs one trial. Made by :meth:`Recorder.trial`; a context manager.

    Times are MCAP log times in ns; each ``time_ns`` defaults to now. A simulator passes its own
    clock. The trial is complete once :meth:`set_outcome` has been called.
    """

    def __init__(
        self, recorder: Recorder, *, number: int, params: ActionParams, rep: int, start_ns: int
    ) -> None:
        self._rec = recorder
        self.number = number
        self.params = params
        self.rep = rep
        self.start_ns = start_ns
        self.frames = 0
        self._outcome_written = False
        self.start_record: TrialStartRecord | None = None  # set by Recorder.trial
        self._outcome: OutcomeRecord | None = None
        #: marker M3's poses as logged, per source: the trial summary's M3 peaks
        self._m3: PoseBatches = {}
        self._closed = False
        # Table and bulk messages wait here until the trial ends; frames go to the recorder's
        # batch at once. A camera thread may log while the main thread does, or closes the
        # trial: the lock makes "not closed yet, so held" one step, so no message is logged
        # into a list that close has already taken (and lost).
        self._held: list[Item] = []
        self._held_lock = threading.Lock()

    @property
    def complete(self) -> bool:
        return self._outcome_written

    def close(self) -> None:
        """End the trial: its messages are written and flushed to the OS before this returns
        (so it survives a SIGKILL; fsync follows within ``fsync_interval_s``). Without an
        outcome the trial stays incomplete (the reader leaves it out unless asked)."""
        with self._held_lock:
            if self._closed:
                return
            self._closed = True
            held, self._held = self._held, []
        self._rec._trial_closed(self, held)

    def _log(self, channel: Channel, payload: bytes, time_ns: int | None) -> int:
        t = time.time_ns() if time_ns is None else int(time_ns)
        if channel.chunk == "image":
            if self._closed:
                raise RecordingError(f"trial {self.number} is closed")
            self._rec.log(channel, payload, time_ns=t, trial=self.number)
            return t
        with self._held_lock:
            if self._closed:
                raise RecordingError(f"trial {self.number} is closed")
            self._held.append((channel, t, payload, self.number))
        return t

    def log_image(
        self,
        image: bytes | np.ndarray,
        *,
        format: str = "jpeg",
        time_ns: int | None = None,
        frame_id: str = "camera",
        jpeg_quality: int = 90,
    ) -> int:
        """Log a camera frame: encoded bytes (``format`` names them) or a BGR/gray array, which
        is JPEG-encoded here. Returns the frame's log time."""
        if isinstance(image, np.ndarray):
            import cv2

            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            if not ok:
                raise RecordingError("JPEG encoding of a frame failed")
            data, format = buf.tobytes(), "jpeg"
        else:
            data = bytes(image)
        if self._closed:
            raise RecordingError(f"trial {self.number} is closed")
        t = time.time_ns() if time_ns is None else int(time_ns)
        parts = compressed_image_parts(data, format=format, frame_id=frame_id, time_ns=t)
        self._rec._put_image((ch.CAMERA_IMAGE, t, parts, self.number))
        self.frames += 1
        return t

    def log_transforms(
        self,
        poses: Mapping[str, Pose],
        *,
        parent: str = "world",
        channel: Channel = ch.WORLD_TF,
        time_ns: int | None = None,
    ) -> int:
        """Log ``parent -> child`` transforms: ground truth on ``/world/tf`` (parent ``world``),
        marker detections on ``/markers/poses`` (parent ``camera``)."""
        t = time.time_ns() if time_ns is None else int(time_ns)
        logged = self._log(channel, frame_transforms_bytes(parent, poses, t), t)
        m3 = poses.get(MARKER)
        if m3 is not None:
            position, quaternion = (
                np.array([m3.position_m], float),
                np.array([m3.quaternion_xyzw], float),
            )
            self._note_m3(channel, np.array([t], np.int64), position, quaternion)
        return logged

    def log_transform_series(
        self,
        t_ns: Sequence[int] | np.ndarray,
        frames: Mapping[str, tuple[np.ndarray, np.ndarray]],
        *,
        parent: str = "world",
        channel: Channel = ch.WORLD_TF,
        static: Mapping[str, Pose] | None = None,
    ) -> None:
        """Log a series of ``parent -> child`` transforms at once: one ``FrameTransforms`` per
        sample time, ``frames[child] = (positions (S, 3) m, quaternions (S, 4) xyzw)``; the
        ``static`` poses (bodies that do not move) only in the first message. The messages are
        those :meth:`log_transforms` would write sample by sample."""
        payloads = frame_transforms_series_bytes(parent, t_ns, frames)
        if static and payloads:
            # serialized messages concatenate into one: the repeated transforms append
            payloads[0] += frame_transforms_bytes(parent, static, int(t_ns[0]))
        for t, payload in zip(t_ns, payloads, strict=True):
            self._log(channel, payload, int(t))
        if MARKER in frames:
            positions, quaternions = frames[MARKER]
            times = np.asarray(t_ns, dtype=np.int64).reshape(-1)
            self._note_m3(
                channel, times, np.asarray(positions, float), np.asarray(quaternions, float)
            )

    def _note_m3(
        self, channel: Channel, t_ns: np.ndarray, positions: np.ndarray, quaternions: np.ndarray
    ) -> None:
        """Keep marker M3's poses (as written: float64) for the trial's summary."""
        source = POSE_SOURCES.get(channel.topic)
        if source is not None:
            self._m3.setdefault(source, []).append((t_ns, positions, quaternions))

    def log_contact_forces(
        self,
        t_ns: Sequence[int] | np.ndarray,
        *,
        hole_n: Sequence[float] | np.ndarray,
        crate_n: Sequence[float] | np.ndarray,
        hole_filtered_n: Sequence[float] | np.ndarray,
        crate_filtered_n: Sequence[float] | np.ndarray,
        filter: str,
        contact_n: Sequence[float] | np.ndarray | None = None,
        contact_filtered_n: Sequence[float] | np.ndarray | None = None,
    ) -> int:
        """Log a batch of force samples (newtons): many physics steps in one message, values
        kept to 0.1 mN; ``contact_n`` is the total bottle-crate force (both or neither of the
        contact series). Encoded by orjson straight from the arrays (~14x faster than json on
        these float lists; the values were checked finite, which orjson would not do)."""
        times = np.asarray(t_ns, dtype=np.int64)
        if (contact_n is None) != (contact_filtered_n is None):
            raise InputError("contact forces: give both contact_n and contact_filtered_n")
        given = [hole_n, crate_n, hole_filtered_n, crate_filtered_n]
        if contact_n is not None and contact_filtered_n is not None:
            given += [contact_n, contact_filtered_n]
        series = [np.round(np.asarray(s, dtype=float), 4) for s in given]
        if times.ndim != 1 or any(s.shape != times.shape for s in series):
            raise InputError("contact forces: every series must be 1-D and as long as t_ns")
        if not all(np.isfinite(s).all() for s in series):
            raise InputError("contact forces: values must be finite")
        record = ContactForceRecord(
            trial=self.number,
            t_ns=times,
            hole_n=series[0],
            crate_n=series[1],
            hole_filtered_n=series[2],
            crate_filtered_n=series[3],
            filter=str(filter),
            contact_n=series[4] if len(series) == 6 else None,
            contact_filtered_n=series[5] if len(series) == 6 else None,
        )
        return self._log(ch.CONTACT_FORCE, record.encode(), int(times[0]) if len(times) else None)

    def log_wrench(
        self,
        t_ns: Sequence[int] | np.ndarray,
        *,
        force_n: np.ndarray,
        torque_nm: np.ndarray,
        contact_filtered_n: Sequence[float] | np.ndarray,
        frame_id: str,
        filter: str,
        joint_positions_rad: np.ndarray | None = None,
    ) -> int:
        """Log a batch of measured wrench samples (``/piflog/trial/wrench``): ``force_n`` and
        ``torque_nm`` (N, 3) in ``frame_id``, the filtered force magnitude beside the raw one
        (``contact_n`` = |F|, computed here); values kept to 0.1 mN (mN·m). Encoded by orjson
        straight from the arrays, as :meth:`log_contact_forces`."""
        times = np.asarray(t_ns, dtype=np.int64)
        force = np.asarray(force_n, dtype=float)
        torque = np.asarray(torque_nm, dtype=float)
        filtered = np.asarray(contact_filtered_n, dtype=float)
        n = len(times)
        if (
            times.ndim != 1
            or force.shape != (n, 3)
            or torque.shape != (n, 3)
            or (filtered.shape != (n,))
        ):
            raise InputError("wrench: t_ns (N,), force and torque (N, 3), filtered (N,) expected")
        joints = None if joint_positions_rad is None else np.asarray(joint_positions_rad, float)
        if joints is not None and (joints.ndim != 2 or len(joints) != n):
            raise InputError("wrench: joint positions must be (N, joints)")
        arrays = [force, torque, filtered, *([] if joints is None else [joints])]
        if not all(np.isfinite(a).all() for a in arrays):
            raise InputError("wrench: values must be finite")
        record = WrenchRecord(
            trial=self.number,
            t_ns=times,
            fx_n=np.round(force[:, 0], 4),
            fy_n=np.round(force[:, 1], 4),
            fz_n=np.round(force[:, 2], 4),
            tx_nm=np.round(torque[:, 0], 4),
            ty_nm=np.round(torque[:, 1], 4),
            tz_nm=np.round(torque[:, 2], 4),
            contact_n=np.round(np.linalg.norm(force, axis=1), 4),
            contact_filtered_n=np.round(filtered, 4),
            frame_id=str(frame_id),
            filter=str(filter),
            joint_positions_rad=None if joints is None else np.round(joints, 6),
        )
        return self._log(ch.WRENCH, record.encode(), int(times[0]) if n else None)

    def log_phase(self, phase: str, *, index: int, start_ns: int, end_ns: int) -> int:
        record = PhaseRecord(
            trial=self.number, phase=phase, index=index, start_ns=start_ns, end_ns=end_ns
        )
        return self._log(ch.PHASE, record.encode(), start_ns)

    def log_detections(
        self,
        *,
        frame: int,
        image_ns: int,
        detections: Iterable[DetectedMarker],
        clahe: bool = True,
    ) -> int:
        """Log one frame's ArUco detections (JSON; log their poses with :meth:`log_transforms`
        on ``/markers/poses`` as well). A frame with no detection is logged too."""
        record = MarkerDetectionsRecord(
            trial=self.number,
            frame=frame,
            image_ns=image_ns,
            clahe=clahe,
            detections=tuple(detections),
        )
        return self._log(ch.MARKER_DETECTIONS, record.encode(), image_ns)

    def log_servo_step(self, step: ServoStepRecord, *, time_ns: int | None = None) -> int:
        """Log one servo iteration; ``step.trial`` must be this trial's number."""
        if step.trial != self.number:
            raise InputError(f"servo step of trial {step.trial} logged in trial {self.number}")
        return self._log(ch.SERVO, step.encode(), time_ns)

    def set_outcome(self, outcome: TrialOutcome, *, end_ns: int | None = None) -> int:
        """Write the outcome: the trial is complete. Call it once, last."""
        if self._outcome_written:
            raise RecordingError(f"trial {self.number}: outcome already written")
        end = time.time_ns() if end_ns is None else int(end_ns)
        record = OutcomeRecord.of(self.number, outcome, start_ns=self.start_ns, end_ns=end)
        t = self._log(ch.OUTCOME, record.encode(), end)
        self._outcome = record
        self._outcome_written = True
        return t
