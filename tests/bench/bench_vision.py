"""Vision benchmarks (run by hand: `python tests/bench/bench_vision.py [--seconds S]`).

1. Detection + pose on 640x480 frames, one core, CLAHE and sub-pixel refinement on: frames per
   second, against the same detector with both off (the baseline ratio). Frames: three markers
   on a cluttered, noisy background (harder than a plain one), and the simulation's camera.
2. `record real` from a 30 fps MJPG video at real-time pace (default 120 s): frames dropped,
   the writer thread's headroom (its CPU time / the time available) and the detection
   thread's, measured from /proc per thread.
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

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the synthetic markers
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.model import ActionParams
from piflog.recording import SessionInfo, open_dataset
from piflog.scene import MarkerConfig
from piflog.sessions.plan import PlannedTrial
from piflog.sessions.real import record_real
from piflog.vision.detect import DetectorSettings, MarkerDetector
from piflog.vision.sources import VideoSource

K = default_intrinsics()
CONFIG = MarkerConfig()


def cluttered_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        frame = render(K, random_scene(rng, K, [1, 2, 3]), CONFIG, supersample=2).astype(float)
        clutter = cv2.GaussianBlur(rng.uniform(0, 255, (480, 640)), (0, 0), 3)
        mask = frame == 110  # the background value of the renderer
        frame[mask] = 0.5 * frame[mask] + 0.5 * clutter[mask]
        frame += rng.normal(0, 3, frame.shape)
        frames.append(cv2.cvtColor(np.clip(frame, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    return frames


def fps(
    detector: MarkerDetector, frames: list[np.ndarray], repeat: int = 3
) -> tuple[float, float, float]:
    """(frames per CPU second, per wall second, markers found per frame). The machine is shared:
    CPU time is what one core spends; wall time also counts waiting for the core."""
    found = sum(len(detector.detect(f)) for f in frames)  # warm-up, and the count
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(repeat):
        for f in frames:
            detector.detect(f)
    n = repeat * len(frames)
    return n / (time.process_time() - c0), n / (time.perf_counter() - t0), found / len(frames)


def bench_detection() -> None:
    frames = cluttered_frames(60)
    on = MarkerDetector(CONFIG, K)
    off = MarkerDetector(CONFIG, K, DetectorSettings(clahe=False, corner_refinement="none"))
    f_on, w_on, n_on = fps(on, frames)
    f_off, w_off, n_off = fps(off, frames)
    print(
        f"detection+pose, cluttered 640x480, 3 markers, 1 core: CLAHE+AprilTag corners "
        f"{f_on:.0f} fps "
        f"(wall {w_on:.0f}; {n_on:.2f} markers/frame); both off {f_off:.0f} fps (wall "
        f"{w_off:.0f}; {n_off:.2f}); ratio {f_on / f_off:.2f}"
    )
    try:
        from piflog.sim.world import Scene
    except ImportError:
        return
    with Scene() as scene:
        hole = scene.hole_pose()
        from piflog.model import Pose

        sim_frames = [
            scene.render(
                Pose(tuple(np.add(hole.position_m, (0.01 * i, 0, 0.2))), hole.quaternion_xyzw)
            )[0]
            for i in range(-3, 4)
        ]
        det = MarkerDetector(CONFIG, scene.intrinsics)
        f_sim, w_sim, n_sim = fps(det, sim_frames * 5)
    print(
        f"detection+pose, sim scene camera 640x480: {f_sim:.0f} fps (wall {w_sim:.0f}; "
        f"{n_sim:.2f} markers/frame)"
    )


def make_video(path: Path, seconds: float) -> int:
    frames = cluttered_frames(90, seed=1)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30, (640, 480))
    n = round(30 * seconds)
    for i in range(n):
        writer.write(frames[i % len(frames)])
    writer.release()
    return n


def thread_cpu_s(native_id: int) -> float:
    fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class WriterClock:
    """Wall time the writer thread spends in the file writer (writing, flushing, fsync):
    wraps the methods of piflog.recording.chunkedfile.FileWriter for this benchmark only."""

    def __init__(self) -> None:
        from piflog.recording.chunkedfile import FileWriter

        self.busy_s = 0.0
        for name in ("message", "image_chunk", "end_trial", "finish"):
            original = getattr(FileWriter, name)
            setattr(FileWriter, name, self._timed(original))

    def _timed(self, fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.busy_s += time.perf_counter() - t0

        return wrapper


def bench_record(seconds: float) -> None:
    clock = WriterClock()
    tmp = Path(tempfile.mkdtemp(prefix="bench-vision-"))
    n = make_video(tmp / "video.avi", seconds)
    cpu: dict[str, float] = {}
    stop = threading.Event()

    def sample() -> None:  # per-thread CPU time of the piflog threads, until they end
        while not stop.is_set():
            for t in threading.enumerate():
                if t.name.startswith("piflog-") and t.native_id is not None:
                    with contextlib.suppress(OSError):  # the thread just ended
                        cpu[t.name.split(":")[0]] = thread_cpu_s(t.native_id)
            time.sleep(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    per_trial = 300  # 10 s trials
    plan = [PlannedTrial(ActionParams(3.5, 5.0), rep) for rep in range(1, n // per_trial + 1)]
    t0 = time.monotonic()
    result = record_real(
        tmp / "bench.mcap",
        SessionInfo(source="real", camera=K, markers=CONFIG.to_dict()),
        VideoSource(tmp / "video.avi", realtime=True),
        MarkerDetector(CONFIG, K),
        plan,
        frames_per_trial=per_trial,
    )
    wall = time.monotonic() - t0
    stop.set()
    sampler.join()
    table = open_dataset([tmp / "bench.mcap"]).trials()
    size = (tmp / "bench.mcap").stat().st_size / 2**20
    print(
        f"record real, {n} frames of a 30 fps video at real-time pace ({wall:.1f} s): "
        f"{result.frames_logged} logged, {result.frames_dropped} dropped, "
        f"{len(table)} complete trials, {size:.0f} MiB"
    )
    print(
        f"  writer thread busy {clock.busy_s:.2f} s of {wall:.1f} s = {clock.busy_s / wall:.3f} "
        f"of the time available (CPU {cpu.get('piflog-writer', 0) / wall:.3f}); frame reader "
        f"CPU {cpu.get('piflog-frames', 0) / wall:.3f}; detection+logging (main thread) "
        f"{result.detect_s / wall:.3f}"
    )
    if result.warnings:
        print("  warnings:", *result.warnings, sep="\n    ")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="length of the video")
    parser.add_argument("--skip-detection", action="store_true")
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    cv2.setNumThreads(1)
    if not args.skip_detection:
        bench_detection()
    bench_record(args.seconds)


if __name__ == "__main__":
    main()
