"""Live views while recording: `piflog record sim --rerun` and `piflog record real --rerun`.

The API (small and stable; the recorders call only this)::

    from piflog.viz.live import LiveCamera, LiveSweep, live_stream

    # a simulated sweep: the success and force maps fill in as trials complete
    with LiveSweep(grid, spawn=True) as live:             # or connect="rerun+http://127.0.0.1:9876/proxy"
        ...
        live.trial_done(params, rep, outcome)              # after each trial, any order

    # at the robot: camera frames with detections, servoing, and the maps of the labelled trials
    with LiveCamera(intrinsics, grid=grid, spawn=False, connect=url) as camera:
        camera.frame(jpeg_bytes, time_ns, detections)      # as on /piflog/markers/detections
        camera.marker_poses({"marker_m1": pose, ...}, time_ns)
        camera.servo_step(step, time_ns)                   # a piflog.ServoStep dict
        camera.message("trial 3 started", time_ns)
        camera.trial_done(params, rep, outcome)            # fills the maps (second tab)

``spawn=True`` starts a native viewer (a desktop is needed); ``connect=URL`` streams to a viewer
or server already running (``rerun --serve-web`` prints its URL); ``save=PATH`` also writes the
stream to an ``.rrd``. With none of them the calls do nothing visible: logging never fails a
recording. The streams are the process's own (:class:`rerun.RecordingStream`, no global state).

A live view is an extra and never fails a recording: a viewer that cannot be reached (nothing
listens at ``connect``; no display to spawn one on) is :class:`LiveViewUnavailable`, raised at
once by the constructor (Rerun itself would retry for 6 s and fail at the first flush, and wait
5 s more when disconnecting); trouble later (the viewer closed while recording) becomes a line
in ``warnings``.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from piflog.closing import Closing
from piflog.errors import PiflogError
from piflog.model import FORCE_LIMIT_N, ActionParams, CameraIntrinsics, Grid, Pose, TrialOutcome
from piflog.viz import blueprints
from piflog.viz.stream import new_stream
from piflog.viz.trial_colors import DETECTION_COLOR

LIVE_ROOT = "/live"

#: Pixels per grid cell in the live maps (the viewer scales images smoothly; blocks stay crisp).
CELL_PX = 12
_NOT_YET = (60, 60, 60)


#: Seconds to wait for a viewer's port to answer.
CONNECT_TIMEOUT_S = 1.0
#: Seconds the last flush may take when a live view closes.
CLOSE_FLUSH_S = 3.0


class LiveViewUnavailable(PiflogError):
    """No viewer to stream to: the message says why (one line)."""


def has_display() -> bool:
    """Whether a native window can open: on Linux and the BSDs an X11 or Wayland display must
    be named; macOS and Windows always have one."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def grpc_address(url: str) -> tuple[str, int]:
    """Host and port of a Rerun gRPC URL (``rerun+http://HOST:PORT/proxy``)."""
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1))
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise LiveViewUnavailable(
            f"{url}: not a Rerun viewer URL (expected rerun+http://HOST:PORT/proxy)"
        )
    return parts.hostname, port or (443 if parts.scheme == "https" else 80)


def check_reachable(url: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`LiveViewUnavailable` unless something accepts connections at ``url``."""
    host, port = grpc_address(url)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise LiveViewUnavailable(f"no Rerun viewer reachable at {url} ({reason})") from None


def live_stream(
    application_id: str,
    *,
    spawn: bool = False,
    connect: str | None = None,
    save: str | Path | None = None,
    blueprint: rr.blueprint.Blueprint | None = None,
    spawn_port: int = 9876,
) -> rr.RecordingStream:
    """A recording stream to a spawned viewer, a running one (``connect``), and/or a file.
    Raises :class:`LiveViewUnavailable` when the viewer cannot be reached."""
    if spawn and not has_display():
        raise LiveViewUnavailable(
            "cannot open a Rerun viewer: no display (DISPLAY and WAYLAND_DISPLAY are unset)"
        )
    if connect:
        check_reachable(connect)
    rec = new_stream(application_id)
    sinks: list[Any] = []
    if spawn:
        rec.spawn(port=spawn_port, connect=False)
        spawned = f"rerun+http://127.0.0.1:{spawn_port}/proxy"
        try:
            check_reachable(spawned)
        except LiveViewUnavailable:
            raise LiveViewUnavailable(
                f"the spawned Rerun viewer does not listen at {spawned} (it could not start)"
            ) from None
        sinks.append(rr.GrpcSink(spawned))
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if save is not None:
        sinks.append(rr.FileSink(str(save)))
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    return rec


def close_stream(stream: rr.RecordingStream) -> list[str]:
    """Flush and disconnect a live stream; a viewer gone meanwhile is a warning, not an error
    (the flush waits at most :data:`CLOSE_FLUSH_S`)."""
    try:
        stream.flush(timeout_sec=CLOSE_FLUSH_S)
    except Exception as exc:  # the Rerun SDK raises RuntimeError when the viewer is gone
        stream.disconnect()
        return [f"live view: {exc}; the recording is not affected"]
    stream.disconnect()
    return []


def _colorize(values: np.ndarray, lo: float, hi: float, stops: np.ndarray) -> np.ndarray:
    """RGB of ``values`` on a piecewise-linear colour scale; NaN (no trial yet) is grey."""
    t = np.clip((np.nan_to_num(values, nan=lo) - lo) / (hi - lo), 0.0, 1.0)
    pos = np.linspace(0.0, 1.0, len(stops))
    rgb = np.stack([np.interp(t, pos, stops[:, c]) for c in range(3)], axis=-1)
    rgb[np.isnan(values)] = _NOT_YET
    return rgb.astype(np.uint8)


_SUCCESS_STOPS = np.array([(200, 30, 30), (240, 200, 40), (30, 170, 60)], dtype=float)
_FORCE_STOPS = np.array([(255, 255, 220), (250, 160, 40), (200, 20, 20), (90, 0, 90)], dtype=float)


def _blocks(rgb: np.ndarray) -> np.ndarray:
    return np.repeat(np.repeat(rgb, CELL_PX, axis=0), CELL_PX, axis=1)


class LiveSweep(Closing):
    """Success and force maps of a sweep that fill in as trials complete.

    Maps are images with one block per grid cell: x to the right, phi downwards (rows), as in
    :meth:`success_rate`. Success rate goes red (0) to green (1); the force map shows the mean
    of the trials' peak bottle-crate force from 0 to twice the 150 N limit (purple beyond it).
    """

    def __init__(
        self,
        grid: Grid,
        *,
        spawn: bool = True,
        connect: str | None = None,
        save: str | Path | None = None,
        stream: rr.RecordingStream | None = None,
        root: str = f"{LIVE_ROOT}/sweep",
    ) -> None:
        self.grid = grid
        self.root = root
        self.warnings: list[str] = []
        self._own_stream = stream is None
        self.stream = stream or live_stream(
            "piflog_sweep",
            spawn=spawn,
            connect=connect,
            save=save,
            blueprint=blueprints.live_sweep_blueprint(root),
        )
        shape = (len(grid.phi_deg), len(grid.x_mm))
        self._done = np.zeros(shape, dtype=np.int64)
        self._successes = np.zeros(shape, dtype=np.int64)
        self._force_sum = np.zeros(shape, dtype=np.float64)
        self._force_count = np.zeros(shape, dtype=np.int64)
        self.trials = 0
        self.stream.log(
            f"{root}/progress/trials", rr.SeriesLines(names=["trials done"]), static=True
        )
        self.stream.log(
            f"{root}/progress/successes",
            rr.SeriesLines(names=["successes"], colors=[(30, 170, 60)]),
            static=True,
        )

    def success_rate(self) -> np.ndarray:
        """Per cell (rows phi, columns x): successes / finished trials; NaN before the first."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._done > 0, self._successes / self._done, np.nan)

    def mean_max_force(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._force_count > 0, self._force_sum / self._force_count, np.nan)

    def trial_done(self, params: ActionParams, rep: int, outcome: TrialOutcome) -> None:
        """Count a finished trial and redraw both maps. A cell outside the grid only counts."""
        self.trials += 1
        cell = self.grid.cell(params)
        if cell is not None:
            col, row = cell  # the maps' rows are phi, their columns x
            self._done[row, col] += 1
            self._successes[row, col] += bool(outcome.success)
            if outcome.max_contact_force_n is not None:
                self._force_sum[row, col] += outcome.max_contact_force_n
                self._force_count[row, col] += 1
        rec = self.stream
        rec.set_time("trials_done", sequence=self.trials)
        rec.log(
            f"{self.root}/success_map",
            rr.Image(_blocks(_colorize(self.success_rate(), 0.0, 1.0, _SUCCESS_STOPS))),
        )
        rec.log(
            f"{self.root}/force_map",
            rr.Image(
                _blocks(_colorize(self.mean_max_force(), 0.0, 2 * FORCE_LIMIT_N, _FORCE_STOPS))
            ),
        )
        rec.log(f"{self.root}/progress/trials", rr.Scalars(float(self.trials)))
        rec.log(f"{self.root}/progress/successes", rr.Scalars(float(self._successes.sum())))
        verdict = (
            "no verdict"
            if outcome.success is None
            else ("success" if outcome.success else "failure")
        )
        peak = outcome.max_contact_force_n
        force = "" if peak is None else f", {peak:.0f} N"
        level = rr.TextLogLevel.INFO if outcome.success else rr.TextLogLevel.WARN
        rec.log(
            f"{self.root}/log",
            rr.TextLog(f"{params} rep {rep}: {verdict}{force}", level=level),
        )

    def close(self) -> None:
        if self._own_stream:
            self.warnings.extend(close_stream(self.stream))


class LiveLearn(Closing):
    """A learning run round by round (``piflog learn --rerun``): the posterior success map
    filling in (rows phi, columns x, as :class:`LiveSweep`), each round's chosen sets drawn
    over it (the leader in blue), and the leader's estimate and certified lower bound over the
    rounds."""

    def __init__(
        self,
        grid: Grid,
        *,
        spawn: bool = True,
        connect: str | None = None,
        save: str | Path | None = None,
        root: str = f"{LIVE_ROOT}/learn",
    ) -> None:
        self.grid = grid
        self.root = root
        self.warnings: list[str] = []
        self.stream = live_stream(
            "piflog_learn",
            spawn=spawn,
            connect=connect,
            save=save,
            blueprint=blueprints.live_learn_blueprint(root),
        )
        for name, color in (("estimate", (30, 120, 220)), ("lower_bound", (30, 170, 60))):
            self.stream.log(
                f"{root}/leader/{name}",
                rr.SeriesLines(names=[name.replace("_", " ")], colors=[color]),
                static=True,
            )

    def _centre(self, cell: Mapping[str, Any]) -> tuple[float, float] | None:
        at = self.grid.cell(ActionParams(float(cell["x_mm"]), float(cell["phi_deg"])))
        if at is None:
            return None
        col, row = at  # the map's rows are phi, its columns x
        return ((col + 0.5) * CELL_PX, (row + 0.5) * CELL_PX)

    def round_done(self, record: Mapping[str, Any], posterior_mean: np.ndarray) -> None:
        """Draw one round: ``record`` is its decision (schema LearnRound), ``posterior_mean``
        the posterior success per cell after it (shape: the grid's, x by phi)."""
        rec = self.stream
        rec.set_time("learn_round", sequence=int(record["round"]))
        image = _blocks(_colorize(np.asarray(posterior_mean).T, 0.0, 1.0, _SUCCESS_STOPS))
        rec.log(f"{self.root}/posterior", rr.Image(image))
        chosen = [c for c in (self._centre(c) for c in record.get("chosen", ())) if c]
        rec.log(
            f"{self.root}/posterior/chosen",
            rr.Points2D(chosen, radii=CELL_PX / 4, colors=[(255, 255, 255)]),
        )
        leader = record.get("leader")
        checked = record.get("verification")  # the verification phase: its pick and bound
        at = self._centre(checked or leader) if leader else None
        if leader and at:
            rec.log(
                f"{self.root}/posterior/leader",
                rr.Points2D([at], radii=CELL_PX / 2.5, colors=[(30, 120, 220)]),
            )
            rec.log(f"{self.root}/leader/estimate", rr.Scalars(float(leader["estimate"])))
            if checked is None:
                bound, what = float(leader["lower_bound"]), "leader"
                counts = leader
            else:
                bound, what = float(checked["lower_bound"]), "verifying"
                counts = checked
            rec.log(f"{self.root}/leader/lower_bound", rr.Scalars(bound))
            text = (
                f"round {record['round']}: {record['trials']} trials; {what} "
                f"x={counts['x_mm']:g},phi={counts['phi_deg']:g} {counts['successes']}/"
                f"{counts['trials']}, certified >= {bound:.2f}; "
                f"{len(record.get('chosen', ()))} trials chosen"
            )
        else:
            text = f"round {record['round']}: the initial design"
        if record.get("stop"):
            text += f"; stopped: {record['stop']}"
        rec.log(f"{self.root}/log", rr.TextLog(text))

    def close(self) -> None:
        self.warnings.extend(close_stream(self.stream))


class LiveCamera(Closing):
    """The camera at the robot: frames (as recorded, no re-encoding), detections drawn over
    them, detected marker frames, visual-servoing error."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics | None = None,
        *,
        grid: Grid | None = None,
        spawn: bool = True,
        connect: str | None = None,
        save: str | Path | None = None,
        stream: rr.RecordingStream | None = None,
        root: str = f"{LIVE_ROOT}/real",
    ) -> None:
        self.root = root
        self.warnings: list[str] = []
        sweep_root = f"{root}/sweep" if grid is not None else None
        self._own_stream = stream is None
        self.stream = stream or live_stream(
            "piflog_real",
            spawn=spawn,
            connect=connect,
            save=save,
            blueprint=blueprints.live_camera_blueprint(root, sweep_root),
        )
        #: the maps of the trials finished so far (with ``grid``), on the same stream
        self.sweep = (
            None
            if grid is None or sweep_root is None
            else LiveSweep(grid, stream=self.stream, root=sweep_root)
        )
        self.frames = 0
        if intrinsics is not None:
            self.stream.log(
                f"{root}/camera/image",
                rr.Pinhole(
                    image_from_camera=intrinsics.matrix,
                    resolution=(intrinsics.width, intrinsics.height),
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.15,
                ),
                static=True,
            )

    def _time(self, time_ns: int) -> None:
        self.stream.set_time("log_time", timestamp=np.datetime64(int(time_ns), "ns"))

    def frame(
        self,
        jpeg_bytes: bytes | np.ndarray,
        time_ns: int,
        detections: Iterable[Mapping[str, Any]] = (),
        *,
        media_type: str = "image/jpeg",
    ) -> None:
        """One camera frame and its marker detections (``id``, ``name``, ``corners_px``).

        Encoded bytes go out as they are (``EncodedImage``); a BGR or grey array (a camera that
        delivers raw frames) as an ``Image``, without encoding it here."""
        self.frames += 1
        self._time(time_ns)
        image = f"{self.root}/camera/image"
        if isinstance(jpeg_bytes, np.ndarray):
            color = rr.ColorModel.BGR if jpeg_bytes.ndim == 3 else rr.ColorModel.L
            self.stream.log(image, rr.Image(jpeg_bytes, color_model=color))
        else:
            self.stream.log(image, rr.EncodedImage(contents=jpeg_bytes, media_type=media_type))
        found = list(detections)
        self.stream.log(
            f"{image}/detections",
            rr.LineStrips2D(
                [[*d["corners_px"], d["corners_px"][0]] for d in found],
                colors=[DETECTION_COLOR],
                labels=[f"{d.get('name') or 'marker'} (id {d['id']})" for d in found],
                radii=[1.5],
            ),
        )

    def marker_poses(self, poses: Mapping[str, Pose], time_ns: int) -> None:
        """Detected marker frames (parent: the camera)."""
        self._time(time_ns)
        for name, pose in poses.items():
            self.stream.log(
                f"{self.root}/camera/detected/{name}",
                rr.Transform3D(
                    translation=pose.position_m, quaternion=rr.Quaternion(xyzw=pose.quaternion_xyzw)
                ),
                rr.TransformAxes3D(0.05),
            )

    def servo_step(self, step: Mapping[str, Any], time_ns: int) -> None:
        """A visual-servoing iteration (a ``piflog.ServoStep`` dict): distance and angle error."""
        self._time(time_ns)
        self.stream.log(f"{self.root}/servo/distance_mm", rr.Scalars(step["distance_m"] * 1000))
        if step.get("error_angle_deg") is not None:
            self.stream.log(
                f"{self.root}/servo/angle_error_deg", rr.Scalars(float(step["error_angle_deg"]))
            )

    def trial_done(self, params: ActionParams, rep: int, outcome: TrialOutcome) -> None:
        """A finished (labelled) trial: fills the maps when the camera was given a grid."""
        if self.sweep is not None:
            self.sweep.trial_done(params, rep, outcome)

    def message(self, text: str, time_ns: int) -> None:
        """A line in the log view (trial started, outcome entered, ...)."""
        self._time(time_ns)
        self.stream.log(f"{self.root}/log", rr.TextLog(text))

    def close(self) -> None:
        if self._own_stream:
            self.warnings.extend(close_stream(self.stream))
