"""`record real --wrench` at real-time pace (run by hand: `python tests/bench/bench_wrench.py
[--seconds S] [--rate HZ] [--one-core]`).

A 30 fps MJPG video of cluttered marker frames and a CSV wrench stream at 500 Hz with the TCP
pose (x_m..qw), both replayed at their own pace for 120 s by default: frames through the
pump, samples through the wrench thread, trials of 10 s. Printed: frames logged and dropped,
samples recorded, between trials, dropped and late; the check that every CSV row inside a
trial's span was recorded (and none outside); how far each trial's probe sample (a 90 N spike
placed at the time of the trial's middle frame) lies from that frame's image; the writer's
and the wrench thread's CPU share, against the same session without a wrench (the baseline,
measured in the same run).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import cast

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the synthetic markers
import cv2
from bench_vision import CONFIG, K, make_video, thread_cpu_s
from synthetic_markers import random_scene, render

from piflog.model import ActionParams
from piflog.recording import SessionInfo, open_dataset
from piflog.recording import channels as ch
from piflog.recording.messages import WrenchRecord
from piflog.sessions.accounting import RealSessionResult
from piflog.sessions.plan import PlannedTrial
from piflog.sessions.real import record_real
from piflog.sessions.wrench.sources import CsvWrenchSource
from piflog.vision.detect import MarkerDetector
from piflog.vision.sources import VideoSource

FPS = 30
PER_TRIAL = 300  # frames: 10 s trials


def write_csv(path: Path, seconds: float, rate: float) -> np.ndarray:
    t = np.arange(0, seconds + 0.5, 1 / rate)
    f = 0.4 + 0.1 * np.sin(t * 7)
    probes = [
        (i * PER_TRIAL + PER_TRIAL // 2) / FPS for i in range(int(seconds * FPS) // PER_TRIAL)
    ]
    for tp in probes:
        f[np.argmin(np.abs(t - tp))] = 90.0
    pose = np.column_stack(
        [
            0.4 + 0.01 * np.sin(t),
            np.full_like(t, 0.1),
            0.3 + 0.001 * t,
            np.zeros_like(t),
            np.zeros_like(t),
            np.full_like(t, 0.38268343),
            np.full_like(t, 0.92387953),
        ]
    )
    data = np.column_stack([t, 0.6 * f, 0 * f, 0.8 * f, 0.01 + 0 * f, 0 * f, 0 * f, pose])
    header = "t_s,fx,fy,fz,tx,ty,tz,x_m,y_m,z_m,qx,qy,qz,qw"
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.6f")
    return data


def plain_video(path: Path, seconds: float) -> int:
    rng = np.random.default_rng(1)
    loop = [render(K, random_scene(rng, K, [1, 2, 3]), CONFIG, supersample=2) for _ in range(30)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (640, 480))
    n = round(FPS * seconds)
    for i in range(n):
        writer.write(cv2.cvtColor(loop[i % len(loop)], cv2.COLOR_GRAY2BGR))
    writer.release()
    return n


def run(
    tmp: Path, name: str, seconds: float, wrench: CsvWrenchSource | None
) -> tuple[RealSessionResult, float, dict[str, float]]:
    cpu: dict[str, float] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            for t in threading.enumerate():
                if t.name.startswith("piflog-") and t.native_id is not None:
                    with contextlib.suppress(OSError):
                        cpu[t.name.split(":")[0]] = thread_cpu_s(t.native_id)
            time.sleep(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    n = round(seconds * FPS)
    plan = [PlannedTrial(ActionParams(3.5, 5.0), rep) for rep in range(1, n // PER_TRIAL + 1)]
    t0 = time.monotonic()
    result = record_real(
        tmp / f"{name}.mcap",
        SessionInfo(source="real", camera=K, markers=CONFIG.to_dict()),
        VideoSource(tmp / "video.avi", realtime=True),
        MarkerDetector(CONFIG, K),
        plan,
        frames_per_trial=PER_TRIAL,
        wrench=wrench,
    )
    wall = time.monotonic() - t0
    stop.set()
    sampler.join()
    return result, wall, {k: v / wall for k, v in cpu.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--rate", type=float, default=500.0, help="wrench samples per second")
    parser.add_argument("--one-core", action="store_true", help="pin the process to one core")
    parser.add_argument(
        "--plain",
        action="store_true",
        help="plain marker frames (no clutter, ~4x cheaper to detect): the session's plumbing "
        "rather than the detector, on a machine too loaded for cluttered frames",
    )
    args = parser.parse_args()
    if args.one_core:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    tmp = Path(tempfile.mkdtemp(prefix="bench-wrench-"))
    frames = (
        plain_video(tmp / "video.avi", args.seconds)
        if args.plain
        else make_video(tmp / "video.avi", args.seconds)
    )
    rows = write_csv(tmp / "wrench.csv", args.seconds, args.rate)
    base, base_wall, base_cpu = run(tmp, "baseline", args.seconds, None)
    print(
        f"baseline without a wrench ({base_wall:.1f} s): frames {base.frames_logged} logged, "
        f"{base.frames_dropped} dropped"
    )
    result, wall, cpu = run(
        tmp, "wrench", args.seconds, CsvWrenchSource(tmp / "wrench.csv", clock="frames")
    )
    w = result.wrench or {}
    print(
        f"record real --wrench, {frames} {'plain' if args.plain else 'cluttered'} frames at "
        f"{FPS} fps + {args.rate:g} Hz wrench with TCP "
        f"pose, real-time pace ({wall:.1f} s): frames {result.frames_logged} logged, "
        f"{result.frames_dropped} dropped; samples {w.get('logged')} recorded, "
        f"{w.get('between_trials')} between trials, {w.get('dropped')} dropped, "
        f"{w.get('late')} late (delivered {w.get('delivered')})"
    )
    path = tmp / "wrench.mcap"
    ds = open_dataset(path)
    table = ds.trials(include_incomplete=True)
    peaks = table["max_contact_force_n"].drop_nulls()
    if peaks.is_empty():
        peaks = table["max_contact_force_n"].fill_null(float("nan"))
    expected, recorded, errors = 0, 0, []
    for trial in table["trial"].to_list():
        msgs = list(ds.messages(path, trial, [ch.WRENCH.topic, ch.CAMERA_IMAGE.topic]))
        images = [m.log_time_ns for m in msgs if m.topic == ch.CAMERA_IMAGE.topic]
        batches = [m.data for m in msgs if isinstance(m.data, WrenchRecord)]
        t = np.concatenate([b.t_ns for b in batches])
        raw = np.concatenate([b.contact_n for b in batches])
        lo, hi = (trial - 1) * PER_TRIAL / FPS, ((trial - 1) * PER_TRIAL + PER_TRIAL - 1) / FPS
        expected += int(((rows[:, 0] >= lo - 1e-9) & (rows[:, 0] <= hi + 1e-9)).sum())
        recorded += len(t)
        if len(images) == PER_TRIAL:  # a trial that lost frames has no fixed middle frame
            errors.append(abs(int(t[np.argmax(raw)]) - images[PER_TRIAL // 2]) / 1e6)
    print(
        f"  CSV rows inside the trials' spans: {expected}, recorded: {recorded}; probe to its "
        f"frame: max {max(errors, default=float('nan')):.3f} ms over {len(errors)} "
        f"trials (one sample period {1e3 / args.rate:.1f} ms); "
        f"{int(table['complete'].sum())} of {len(table)} trials complete (a trial that lost a "
        f"frame stays incomplete), peaks {cast(float, peaks.min()):.1f}.."
        f"{cast(float, peaks.max()):.1f} N"  # a float column's extremes
    )
    print(
        f"  CPU share of the wall time: wrench thread {cpu.get('piflog-wrench', 0):.3f}, writer "
        f"{cpu.get('piflog-writer', 0):.3f} (without a wrench "
        f"{base_cpu.get('piflog-writer', 0):.3f}), "
        f"frames {cpu.get('piflog-frames', 0):.3f}; detection+logging {result.detect_s / wall:.3f} "
        f"(without {base.detect_s / base_wall:.3f}); baseline frames dropped {base.frames_dropped}"
    )
    size, base_size = (p.stat().st_size / 2**20 for p in (path, tmp / "baseline.mcap"))
    print(f"  file {size:.0f} MiB (without a wrench {base_size:.0f} MiB)")
    for warning in result.warnings:
        print("  warning:", warning)


if __name__ == "__main__":
    main()
