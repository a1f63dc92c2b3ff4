"""Recording a real session: camera frames, marker detections and the operator's verdict per
trial, into one MCAP file. A library function: it never prints; it asks and tells through the
callables it is given, so the CLI, a test or a robot stack can drive it.

Threads: the :class:`~piflog.sessions.pump.FramePump` reads the source into a bounded queue;
the consumer detects markers and logs each frame into the open trial; the Recorder's own thread
writes the file. The main thread only prompts. What was recorded is counted and checked at the
end by :mod:`piflog.sessions.accounting`.

With a wrench source, a :class:`~piflog.sessions.wrench.stream.WrenchStream` thread reads it
beside the frames; when a trial ends, its samples are taken (once the stream covers the trial's
span), recorded, and their filtered peak fills the outcome's ``max_contact_force_n`` and
suggests d.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from piflog.errors import InputError, PiflogError
from piflog.model import ActionParams, OutcomeLabel, Pose, TrialOutcome
from piflog.recording import Recorder, SessionInfo, TrialLog
from piflog.recording import channels as ch
from piflog.recording.sidecar import Label
from piflog.sessions.accounting import (
    RealSessionResult,
    TrialReport,
    check_counts,
    check_markers,
    check_plan,
    wrench_warnings,
)
from piflog.sessions.plan import PlannedTrial, trial_cuts
from piflog.sessions.pump import FramePump
from piflog.sessions.wrench.record import record_wrench, suggest_label
from piflog.sessions.wrench.sources import WrenchSource
from piflog.sessions.wrench.stream import STALL_S, WrenchStream
from piflog.vision.calibration import CAMERA_FRAME
from piflog.vision.detect import MarkerDetector
from piflog.vision.sources import Frame, FrameSource, ImageFolderSource


class LiveObserver(Protocol):
    """What a live view gets while a session records (``piflog.viz.live.LiveCamera`` is one)."""

    def frame(self, image: bytes | np.ndarray, time_ns: int, detections: Any) -> None: ...

    def marker_poses(self, poses: Mapping[str, Pose], time_ns: int) -> None: ...

    def trial_done(self, params: ActionParams, rep: int, outcome: TrialOutcome) -> None: ...


Ask = Callable[[str], str]
Tell = Callable[[str], None]
#: Called with each trial's report once it is labelled and complete; True ends the session
#: after that trial (a stop rule, e.g. the CLI's live bound: sessions know no statistics).
AfterLabel = Callable[[TrialReport], bool]


def log_frame(
    trial: TrialLog, frame: Frame, detector: MarkerDetector, live: LiveObserver | None = None
) -> int:
    """Log one frame into a trial: the image (its own JPEG bytes when it has them), marker poses
    on ``/markers/poses`` and the detections JSON; show it on ``live``. Returns the number of
    markers found."""
    detections = detector.detect(frame.image)
    image = frame.jpeg if frame.jpeg is not None else frame.image
    trial.log_image(image, time_ns=frame.time_ns)
    poses = {d.name: d.pose for d in detections}
    if live is not None:
        live.frame(image, frame.time_ns, [d.to_json() for d in detections])
        if poses:
            live.marker_poses(poses, frame.time_ns)
    if detections:
        trial.log_transforms(
            poses,
            parent=CAMERA_FRAME,
            channel=ch.MARKER_POSES,
            time_ns=frame.time_ns,
        )
    trial.log_detections(
        frame=frame.index,
        image_ns=frame.time_ns,
        detections=[d.to_record() for d in detections],
        clahe=detector.settings.clahe,
    )
    return len(detections)


def _restore_sigint() -> None:
    """Re-install Python's own SIGINT handler at the OS level. A native library under the video
    source replaced it (seen with OpenCV 5.1's FFmpeg backend: Ctrl-C stopped reaching Python),
    which would turn Ctrl-C into nothing at an operator prompt."""
    if threading.current_thread() is threading.main_thread():
        handler = signal.getsignal(signal.SIGINT)
        if handler is not None:
            signal.signal(signal.SIGINT, handler)


def _outcome(
    d: OutcomeLabel | None, note: str = "", report: TrialReport | None = None
) -> TrialOutcome:
    force = None if report is None else report.peak_force_n
    suggested = None if report is None else report.d_suggested
    return TrialOutcome(
        success=None if d is None else d.is_success,
        d=d,
        max_contact_force_n=force,
        reason=note,
        d_suggested=suggested,
    )


def _trial_wrench(
    stream: WrenchStream | None, trial: TrialLog, report: TrialReport, end_ns: int
) -> list[str]:
    """Take the trial's samples from the stream (waiting until it covers the trial's end),
    record them, fill the report's peak and suggested d; returns warnings about the trial."""
    if stream is None:
        return []
    taken = stream.take(trial.start_ns, end_ns)
    source = stream.source
    summary = record_wrench(trial, taken.series, frame_id=source.frame_id, rate_hz=source.rate_hz)
    report.wrench_samples = summary.samples
    report.peak_force_n = summary.peak_n
    report.d_suggested = suggest_label(summary.peak_n)
    if not summary.samples:
        return [f"trial {trial.number}: no wrench sample in its span: no force recorded"]
    if not taken.covered and taken.until_ns is not None:
        short = (end_ns - taken.until_ns) / 1e9
        return [
            f"trial {trial.number}: the wrench samples end {short:.2f} s before the trial does: "
            "its peak force is from those before"
        ]
    return []


# --------------------------------------------------------------------------- the session


def label_prompt() -> str:
    lines = [f"  {d.value}  {d.meaning}" for d in OutcomeLabel]
    return "Outcome d of this trial:\n" + "\n".join(lines)


def suggestion_text(peak_n: float, suggested: OutcomeLabel) -> str:
    return (
        f"Suggested from the peak force {peak_n:.1f} N, if the bottle went in: d = "
        f"{int(suggested)} ({suggested.meaning}); 0 or 1 if it did not"
    )


def ask_label(
    ask: Ask,
    tell: Tell,
    suggested: OutcomeLabel | None = None,
    peak_n: float | None = None,
) -> OutcomeLabel:
    """Ask for d until the answer is an integer 0..5; with a ``suggested`` d (from the peak
    force ``peak_n``), an empty answer takes it."""
    tell(label_prompt())
    prompt = "d [0-5]: "
    if suggested is not None and peak_n is not None:
        tell(suggestion_text(peak_n, suggested))
        prompt = f"d [0-5, Enter = {int(suggested)}]: "
    while True:
        answer = ask(prompt)
        if suggested is not None and not answer.strip():
            return suggested
        try:
            return OutcomeLabel.parse(answer)
        except InputError:
            tell(f"{answer.strip()!r} is not a label: type one digit 0..5")


def record_real(
    path: str | os.PathLike[str],
    session: SessionInfo,
    source: FrameSource,
    detector: MarkerDetector,
    plan: Sequence[PlannedTrial],
    *,
    ask: Ask | None = None,
    tell: Tell | None = None,
    labels: Sequence[Label] | None = None,
    frames_per_trial: int | None = None,
    segments: Sequence[tuple[int, int]] | None = None,
    queue_depth: int | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    live: LiveObserver | None = None,
    wrench: WrenchSource | None = None,
    wrench_stall_s: float = STALL_S,
    after_label: AfterLabel | None = None,
) -> RealSessionResult:
    """Record ``plan`` from ``source`` into ``path``.

    With ``ask`` (interactive): for each trial, tell what comes next, start on Enter, record
    until Enter, ask for d. Without (scripted): trials are cut by ``frames_per_trial`` or
    ``segments`` and labelled from ``labels`` (trials without a label stay unlabelled).
    Ctrl-C (KeyboardInterrupt) ends the session cleanly: every finished trial is kept and the
    file is closed with its summary; the trial in progress stays incomplete.
    ``on_progress(frame, last)`` follows a scripted session through the source; ``live`` is
    shown every frame and every finished trial. ``wrench``: a force/torque source read beside
    the frames (its ``frames`` clock starts at the first frame); each trial records its samples
    and its peak force, and an operator is offered the d that peak suggests.
    ``after_label(report)`` sees each complete labelled trial; when it returns True the session
    ends there, as planned: the plan's trials left are not warned about.

    An operator's video or image folder (replayed at its own rate) stands still while asked:
    it plays only while a trial records, on its own clock (a camera, or frames beside a live
    wrench source, run on). A frame the session cannot take (a size that changed, an image
    that cannot be read) ends it with an :class:`InputError` saying what the closed file kept.
    """
    tell = tell or (lambda _text: None)
    by_trial: dict[int, Label] = {}
    cuts: list[tuple[int, int]] = []
    if ask is None:
        cuts = trial_cuts(plan, frames_per_trial, segments)
        by_trial = {label.trial: label for label in labels or ()}
        beyond = sorted(t for t in by_trial if t > len(cuts))
        if beyond:
            raise InputError(
                f"labels: trial {beyond[0]} is past the trials to record (1..{len(cuts)})"
            )
    elif not source.realtime:
        raise InputError(
            "a source read without pacing (as fast as possible) cannot be followed by an "
            "operator: cut and label its trials without prompts"
        )
    if wrench is not None and wrench.live and not source.realtime:
        raise InputError(
            f"wrench {wrench.name}: a live source's samples cannot be aligned with frames read "
            "as fast as possible: replay the frames at their own rate"
        )
    check_source(source, detector)  # before the output exists: a refused source leaves nothing
    depth = queue_depth or max(8, round(source.fps))  # ~1 s of frames
    result = RealSessionResult(Path(path), source_frame_count=source.frame_count, planned=len(plan))
    stream = (
        None
        if wrench is None
        else WrenchStream(wrench, realtime=source.realtime, stall_s=wrench_stall_s)
    )
    # an operator's file stands still while asked (a live wrench cannot, and keeps the clock)
    pausing = ask is not None and (wrench is None or not wrench.live)
    opened = False
    try:
        with Recorder(path, session) as rec:
            opened = True
            pump = FramePump(
                source, depth, None if stream is None else stream.set_origin, paused=pausing
            )
            stopped = _run(
                rec, source, pump, detector, plan, ask, tell, cuts, by_trial, result,
                on_progress, live, stream, after_label,
            )  # fmt: skip
    except InputError as exc:
        if not opened:
            raise
        # a frame the session cannot take (its size changed, an unreadable image) ends it:
        # the file is closed, with every trial finished before that frame
        raise InputError(f"{exc}; {kept_so_far(result)}") from None
    if stream is not None:
        result.warnings.extend(wrench_warnings(stream, result))
    check_counts(result)
    # a session its stop rule ended has recorded what it needed: the plan's rest is no loss
    check_plan(result, plan[: len(result.trials)] if stopped else plan, by_trial)
    check_markers(result)
    return result


def kept_so_far(result: RealSessionResult) -> str:
    """What a session that ended on an error kept: the file and its finished trials."""
    done = result.complete_trials
    kept = f"the recording so far is kept: {result.path} with {done} finished trial"
    kept += "" if done == 1 else "s"
    cut = [t.trial for t in result.trials if not t.complete]
    if cut:
        kept += f" (trial {cut[-1]}, in progress, kept incomplete)"
    return kept


def _run(
    rec: Recorder,
    source: FrameSource,
    pump: FramePump,
    detector: MarkerDetector,
    plan: Sequence[PlannedTrial],
    ask: Ask | None,
    tell: Tell,
    cuts: Sequence[tuple[int, int]],
    by_trial: dict[int, Label],
    result: RealSessionResult,
    on_progress: Callable[[int, int], None] | None,
    live: LiveObserver | None,
    stream: WrenchStream | None,
    after_label: AfterLabel | None,
) -> bool:
    """The session in its open file, its threads started and always stopped (Ctrl-C ends it
    cleanly); True when ``after_label`` ended it."""
    if stream is not None:
        stream.start()
    pump.start()
    try:
        if ask is None:
            return _scripted(
                rec, pump, detector, plan, cuts, by_trial, result, on_progress, live, stream,
                after_label,
            )  # fmt: skip
        return _interactive(rec, pump, detector, plan, ask, tell, result, live, stream, after_label)
    except KeyboardInterrupt:
        result.interrupted = True
        return False
    finally:
        pump.finish()
        source.close()
        if stream is not None:
            stream.finish()
            result.wrench = stream.counts()
        result.frames_read = pump.read
        result.frames_dropped = pump.dropped
        result.frames_discarded = pump.discarded


def check_source(source: FrameSource, detector: MarkerDetector) -> None:
    """Refuse a source whose frames do not have the calibration's size (when the source knows
    its size before the first frame)."""
    k = detector.intrinsics
    if source.frame_size is not None and source.frame_size != (k.width, k.height):
        w, h = source.frame_size
        raise InputError(
            f"source {source.name}: frames are {w}x{h}, the calibration is for "
            f"{k.width}x{k.height}: calibrate at the camera's resolution"
        )


def _frame_name(source: FrameSource, frame: Frame) -> str:
    """``source DIR: frame 12 (image 012.png)``: where a frame came from."""
    where = f"source {source.name}: frame {frame.index}"
    if isinstance(source, ImageFolderSource) and frame.index < len(source.files):
        where += f" (image {source.files[frame.index].name})"
    return where


def _scripted(
    rec: Recorder,
    pump: FramePump,
    detector: MarkerDetector,
    plan: Sequence[PlannedTrial],
    cuts: Sequence[tuple[int, int]],
    labels: dict[int, Label],
    result: RealSessionResult,
    on_progress: Callable[[int, int], None] | None,
    live: LiveObserver | None,
    stream: WrenchStream | None = None,
    after_label: AfterLabel | None = None,
) -> bool:
    """Record the cuts; True when ``after_label`` ended the session."""
    k = 0  # the cut being recorded
    last_frame = cuts[-1][1] + 1
    trial: TrialLog | None = None
    report: TrialReport | None = None
    last_ns = 0
    stop = False

    def finish(end_ns: int) -> None:
        nonlocal trial, report, stop
        assert trial is not None and report is not None
        if _finish_cut(trial, report, labels, pump, cuts[k], stream, end_ns, result, live):
            stop = after_label is not None and report.d is not None and after_label(report)
        trial, report = None, None

    try:
        while k < len(cuts):
            frame = pump.get()
            if frame is None:
                result.source_ended = True
                break
            _frame_came(frame, result, on_progress, last_frame)
            while k < len(cuts) and frame.index > cuts[k][1]:  # the cut's last frame was dropped
                if trial is not None:
                    finish(last_ns)
                k += 1
            if k >= len(cuts):
                result.frames_idle += 1
                break
            start, end = cuts[k]
            if frame.index < start:
                result.frames_idle += 1
                if stream is not None:
                    stream.discard_before(frame.time_ns)
                continue
            if trial is None:
                trial, report = _open_cut(rec, plan[k], frame.time_ns, end - start + 1, result)
            assert report is not None
            _log_counted(trial, report, frame, detector, live, pump.source, result)
            last_ns = frame.time_ns
            if frame.index == end:
                finish(frame.time_ns)
                k += 1
            if stop:
                break
        if trial is not None:  # the source ended inside a cut
            finish(last_ns)
        return stop
    finally:
        if trial is not None:  # interrupted: left incomplete
            trial.close()


def _frame_came(
    frame: Frame,
    result: RealSessionResult,
    on_progress: Callable[[int, int], None] | None,
    last_frame: int,
) -> None:
    """A frame came: Python's SIGINT handler re-installed at the first, progress every 10th."""
    if result.frames_logged + result.frames_idle == 0:
        _restore_sigint()
    if on_progress is not None and frame.index % 10 == 0:
        on_progress(frame.index, last_frame)


def _open_cut(
    rec: Recorder, planned: PlannedTrial, time_ns: int, frames: int, result: RealSessionResult
) -> tuple[TrialLog, TrialReport]:
    """A cut's trial, opened at its first frame (``frames``: the cut's), and its report."""
    trial = rec.trial(planned.params, rep=planned.rep, time_ns=time_ns)
    report = TrialReport(trial.number, planned.params, planned.rep, expected_frames=frames)
    result.trials.append(report)
    return trial, report


def _finish_cut(
    trial: TrialLog,
    report: TrialReport,
    labels: dict[int, Label],
    pump: FramePump,
    cut: tuple[int, int],
    stream: WrenchStream | None,
    end_ns: int,
    result: RealSessionResult,
    live: LiveObserver | None,
) -> bool:
    """Close a cut's trial: its label, dropped frames and wrench; complete (its outcome set)
    when every frame came, else kept incomplete with a warning. True when it got its outcome
    complete."""
    label = labels.get(trial.number)
    report.d = None if label is None else label.d
    report.dropped = sum(1 for i in pump.dropped_indices if cut[0] <= i <= cut[1])
    result.warnings.extend(_trial_wrench(stream, trial, report, end_ns))
    if report.frames == report.expected_frames:
        outcome = _outcome(report.d, "" if label is None else label.note, report)
        trial.set_outcome(outcome, end_ns=end_ns)
        report.complete = True
        if live is not None:
            live.trial_done(trial.params, trial.rep, outcome)
    else:
        result.warnings.append(
            f"trial {trial.number}: {report.frames} of {report.expected_frames} frames "
            "(source ended or frames dropped): kept incomplete"
        )
    trial.close()
    return report.complete


def _log_counted(
    trial: TrialLog,
    report: TrialReport,
    frame: Frame,
    detector: MarkerDetector,
    live: LiveObserver | None,
    source: FrameSource,
    result: RealSessionResult,
) -> None:
    """Log ``frame`` into ``trial`` and count it: its detection time, the frame, its markers."""
    t0 = time.perf_counter()
    try:
        found = log_frame(trial, frame, detector, live)
    except InputError as exc:
        raise InputError(f"{_frame_name(source, frame)}: {exc}") from None
    result.detect_s += time.perf_counter() - t0
    result.frames_logged += 1
    report.frames += 1
    report.frames_with_markers += found > 0


class _Live:
    """The consumer of the interactive session: logs frames into the trial that is open."""

    def __init__(
        self,
        pump: FramePump,
        detector: MarkerDetector,
        result: RealSessionResult,
        live: LiveObserver | None,
        stream: WrenchStream | None = None,
    ) -> None:
        self.pump = pump
        self.stream = stream
        self.live = live
        self.detector = detector
        self.result = result
        self.ended = threading.Event()
        self.error: BaseException | None = None
        self.handled = 0  # frames taken from the pump and logged or counted idle
        self._handled = threading.Condition()
        self._lock = threading.Lock()
        self._trial: TrialLog | None = None
        self._report: TrialReport | None = None
        self._thread = threading.Thread(target=self._run, name="piflog-detect", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while True:
                frame = self.pump.get()
                if frame is None:
                    return
                with self._lock:
                    self._take(frame)
                with self._handled:
                    self.handled += 1
                    self._handled.notify_all()
        except BaseException as exc:
            self.error = exc
        finally:
            self.ended.set()
            with self._handled:
                self._handled.notify_all()

    def _take(self, frame: Frame) -> None:
        """Log ``frame`` into the open trial, or count it idle (under the lock)."""
        trial, report = self._trial, self._report
        if trial is None or report is None or frame.time_ns < trial.start_ns:
            self.result.frames_idle += 1
            if trial is None and self.stream is not None:
                self.stream.discard_before(frame.time_ns)
            return
        _log_counted(trial, report, frame, self.detector, self.live, self.pump.source, self.result)

    def wait_handled(self, count: int, timeout: float = 5.0) -> None:
        """Wait until ``count`` frames are handled (or the consumer ended)."""
        deadline = time.monotonic() + timeout
        with self._handled:
            while self.handled < count and not self.ended.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._handled.wait(min(left, 0.05))

    def start_trial(self, trial: TrialLog, report: TrialReport) -> int:
        with self._lock:
            if self.stream is not None:  # its samples stay until taken, whatever frames come
                self.stream.hold_from(trial.start_ns)
            self._trial, self._report = trial, report
            return self.pump.dropped

    def stop_trial(self) -> int:
        """Stop logging into the open trial (waits for the frame in progress)."""
        with self._lock:
            self._trial, self._report = None, None
            return self.pump.dropped

    def join(self) -> None:
        self._thread.join(timeout=5)

    def check(self) -> None:
        if self.error is not None:
            if isinstance(self.error, PiflogError):
                raise self.error
            raise InputError(f"recording frames failed: {self.error}") from self.error


def _interactive(
    rec: Recorder,
    pump: FramePump,
    detector: MarkerDetector,
    plan: Sequence[PlannedTrial],
    ask: Ask,
    tell: Tell,
    result: RealSessionResult,
    observer: LiveObserver | None,
    stream: WrenchStream | None = None,
    after_label: AfterLabel | None = None,
) -> bool:
    """Prompt the operator through the plan; True when ``after_label`` ended the session."""
    live = _Live(pump, detector, result, observer, stream)
    trial: TrialLog | None = None
    last_end: int | None = None  # the previous trial's end
    try:
        for i, planned in enumerate(plan, start=1):
            p = planned.params
            tell(
                f"Next: trial {i} of {len(plan)}: x = {p.x_mm:g} mm, phi = {p.phi_deg:g} deg "
                f"(set {p}, repetition {planned.rep})"
            )
            _restore_sigint()
            ask("Press Enter to start recording ")
            live.check()
            if live.ended.is_set():
                result.source_ended = True
                tell("The source has no more frames: session ends.")
                break
            # a file's clock stood still while asked: the trial starts where the file stands
            start_ns = pump.now_ns() if last_end is None else max(pump.now_ns(), last_end + 1)
            trial = rec.trial(p, rep=planned.rep, time_ns=start_ns)
            report = TrialReport(trial.number, p, planned.rep)
            result.trials.append(report)
            dropped0 = live.start_trial(trial, report)
            pump.resume()
            _restore_sigint()
            ask("Recording... press Enter to stop ")
            if pump.pausable:  # the file stands still from here, every frame before logged
                pump.pause()
                live.wait_handled(pump.queued)
                end_ns = max(pump.now_ns(), start_ns)
            else:
                end_ns = time.time_ns()
            last_end = end_ns
            report.dropped = live.stop_trial() - dropped0
            live.check()
            told = len(stream.warnings) if stream is not None else 0
            for warning in _trial_wrench(stream, trial, report, end_ns):
                result.warnings.append(warning)
                tell(f"Warning: {warning}")
            if stream is not None:  # a source that stopped: said at once, and at the end
                for warning in stream.warnings[told:]:
                    tell(f"Warning: {warning}")
            force = (
                ""
                if stream is None
                else f"; {report.wrench_samples} wrench samples"
                + (
                    ""
                    if report.peak_force_n is None
                    else f", peak force {report.peak_force_n:.1f} N"
                )
            )
            tell(
                f"Trial {trial.number}: {report.frames} frames "
                f"({report.frames_with_markers} with markers), {report.dropped} dropped{force}"
            )
            if not report.frames_with_markers:
                tell(
                    f"Warning: no marker was seen in this trial's {report.frames} frames "
                    "(check the camera's view and the markers file before labelling it)."
                )
            if live.ended.is_set():
                result.source_ended = True
            report.d = ask_label(ask, tell, report.d_suggested, report.peak_force_n)
            outcome = _outcome(report.d, report=report)
            trial.set_outcome(outcome, end_ns=end_ns)
            report.complete = True
            if observer is not None:
                observer.trial_done(p, planned.rep, outcome)
            trial.close()
            trial = None
            if after_label is not None and after_label(report):
                return True
            if result.source_ended:
                tell("The source has no more frames: session ends.")
                break
        return False
    finally:
        live.stop_trial()
        if trial is not None:  # interrupted mid-trial: kept incomplete
            trial.close()
        pump.finish()
        live.join()
