"""One recorded trial as Rerun data: what `piflog view` shows of it, drawn from the trial as
:mod:`piflog.viz.trial_data` gathers it through the reader.

Every trial gets an entity subtree of its own, ``/trials/<tag>/...`` (see :class:`TrialPaths`),
so several trials sit in one ``.rrd`` side by side. Data carry two timelines:

- ``trial_time``: time since the trial's start (a duration), the same axis for every trial, so
  trials can be overlaid;
- ``log_time``: the MCAP log time of the message (a timestamp; Rerun's own wall-clock
  ``log_time`` is switched off on the streams piflog writes, so this name means the recording's
  clock).

What is drawn, from which channel:

- camera frames (``/camera/image``) as ``EncodedImage``: the JPEG bytes as recorded, no
  re-encoding; detected marker outlines and ids over them (``/piflog/markers/detections``);
- the 3D scene: crate, target hole and bottle as primitives sized from the session's scene
  record, moved by their ground-truth poses (``/world/tf``, parent ``world``); the camera
  frustum (``Pinhole`` from the session's intrinsics); marker frames as axes, both the detected
  ones (``/markers/poses``, parent ``camera``) and ground truth where the simulator logged it;
- the planned path (``TrialStart.path``, in the hole frame), one strip per phase in the phase's
  colour, and the executed one (the bottle's positions over time);
- contact forces (``/piflog/trial/contact_force``): hole and rest of crate, raw and filtered,
  with the 150 N limit; a real trial's measured wrench (``/piflog/trial/wrench``) the same way:
  |F| raw and filtered (the force the maps use) and its components, with the 150 N limit;
- phases (``/piflog/trial/phase``) as labelled spans (``StateChange``);
- crate displacement from marker M3, as the analysis computes it: the change of the length of
  its position vector (mm) and its rotation (deg) against the trial's quiet start; detected,
  and ground truth where the simulator logged it;
- outcome, parameters, perturbation and the label history as a markdown document.

The parts, a module each: :mod:`~piflog.viz.trial_layout` (entity paths, timelines),
:mod:`~piflog.viz.trial_colors`, :mod:`~piflog.viz.trial_scene` (the 3D scene and the camera),
:mod:`~piflog.viz.trial_signals` (forces, wrench, phases, displacement) and
:mod:`~piflog.viz.trial_outcome` (the card); :func:`log_trial` puts them together.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import rerun as rr

from piflog.recording.dataset import Dataset
from piflog.recording.messages import SessionRecord
from piflog.viz.trial_data import outside_calibration, read_trial, scene_geometry
from piflog.viz.trial_layout import TrialPaths
from piflog.viz.trial_outcome import outcome_markdown
from piflog.viz.trial_scene import log_camera, log_scene
from piflog.viz.trial_signals import log_displacement, log_forces, log_phases


@dataclass(frozen=True)
class TrialSummary:
    """What was converted of one trial (for reports and tests)."""

    messages: int
    frames: int
    force_samples: int
    shapes_from_record: bool
    wrench_samples: int = 0


def log_trial(
    rec: rr.RecordingStream,
    ds: Dataset,
    file: str,
    trial: int,
    paths: TrialPaths,
    *,
    row: Mapping[str, Any],
    session: SessionRecord,
    index: int = 0,
    series_prefix: str = "",
) -> TrialSummary:
    """Convert trial ``trial`` of ``file`` into ``rec`` under ``paths``.

    ``index`` (the trial's place among those shown) tints its filtered force curves so that
    overlaid trials differ; ``series_prefix`` goes before each curve's legend name."""
    data = read_trial(ds, file, trial)
    geo, from_record = scene_geometry(session.scene)
    camera = session.camera
    if camera is None and data.calibration is None:
        data.calibration = outside_calibration(ds, file)
    log_scene(rec, paths, data, geo)
    log_camera(rec, paths, data, camera)
    log_forces(rec, paths, data, index, series_prefix)
    log_phases(rec, paths, data)
    log_displacement(rec, paths, data, series_prefix)
    labels = ds.labels().filter((pl.col("file") == str(file)) & (pl.col("trial") == int(trial)))
    rec.log(
        paths.outcome,
        rr.TextDocument(
            outcome_markdown(data, row, labels, Path(file).name), media_type="text/markdown"
        ),
        static=True,
    )
    return TrialSummary(
        messages=data.messages,
        frames=len(data.image_blobs),
        force_samples=sum(len(b.t_ns) for b in data.forces),
        wrench_samples=sum(len(b.t_ns) for b in data.wrench),
        shapes_from_record=from_record,
    )
