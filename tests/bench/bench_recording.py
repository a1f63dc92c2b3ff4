"""Recording benchmarks (run on demand: ``python tests/bench/bench_recording.py``).

Prints, each measured in this one run against its baseline:

1. image write throughput of 640x480 JPEG frames through the Recorder, as a ratio to a plain
   file write of the same bytes (target >= 0.5);
2. the trial table of a 2925-trial recording that also holds images, against the same
   recording without images (target <= 1.5x), with the chunks and bytes each read;
3. the writer's cost per simulated trial (300 force samples, 38 FrameTransforms of 6 bodies);
4. the compression choice: zstd / lz4 / none on image chunks and on JSON + protobuf chunks.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import lz4.frame
import numpy as np
import zstandard
from mcap.writer import CompressionType

from piflog.model import Grid, OutcomeLabel, TrialOutcome, trial_seed
from piflog.recording import Recorder, SessionInfo, chunkedfile, open_dataset
from piflog.recording import channels as ch
from piflog.recording.mcap.chunks import chunk_topics, read_chunk
from piflog.recording.recordfile import open_reader
from piflog.scene import NoiseModel

SECOND = 1_000_000_000
BODIES = ("bottle", "crate", "hole", "marker_m1", "marker_m2", "marker_m3")


def jpeg_frames(n: int, seed: int = 0) -> list[bytes]:
    """Real 640x480 JPEG frames of a textured scene that changes per frame (~60-90 KB)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), np.uint8), (0, 0), 3)
    frames = []
    for i in range(n):
        img = base.copy()
        cv2.rectangle(img, (100 + i % 200, 120), (300 + i % 200, 360), (40, 200, 90), -1)
        cv2.circle(img, (320, 240 + i % 100), 60, (0, 0, 255), 4)
        img = cv2.add(img, rng.integers(0, 12, img.shape, np.uint8))
        frames.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
    return frames


def best(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def fresh(folder: Path, name: str) -> Path:
    p = folder / name
    p.unlink(missing_ok=True)
    return p


def bench_images(folder: Path, frames: list[bytes]) -> dict[str, float]:
    total = sum(len(f) for f in frames)

    def plain() -> None:
        with open(fresh(folder, "plain.bin"), "wb") as f:
            for data in frames:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())

    def recorded() -> None:
        session = SessionInfo(source="real")
        with (
            Recorder(fresh(folder, "img.mcap"), session) as rec,
            rec.trial(Grid.paper().cells()[0], time_ns=SECOND) as t,
        ):
            for k, data in enumerate(frames):
                t.log_image(data, time_ns=SECOND + k)
            t.set_outcome(TrialOutcome(None, None), end_ns=2 * SECOND)

    # interleaved, best of 7 each: the machine is shared, and load comes and goes
    # (CPU time too: it is what the load of other processes disturbs least)
    runs: dict[str, list[float]] = {"plain": [], "recorded": []}
    cpu: dict[str, list[float]] = {"plain": [], "recorded": []}
    for _ in range(7):
        for name, fn in (("plain", plain), ("recorded", recorded)):
            t, c = time.perf_counter(), time.process_time()
            fn()
            runs[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    t_plain, t_rec = min(runs["plain"]), min(runs["recorded"])
    saved = chunkedfile.CHUNK_COMPRESSION["image"]
    chunkedfile.CHUNK_COMPRESSION["image"] = CompressionType.ZSTD
    try:
        t_zstd = best(recorded)
        zstd_size = (folder / "img.mcap").stat().st_size
    finally:
        chunkedfile.CHUNK_COMPRESSION["image"] = saved
    recorded()
    none_size = (folder / "img.mcap").stat().st_size
    return {
        "frames": len(frames),
        "mb": total / 1e6,
        "plain_mb_s": total / 1e6 / t_plain,
        "recorder_mb_s": total / 1e6 / t_rec,
        "ratio": t_plain / t_rec,
        "cpu_ratio": min(cpu["plain"]) / min(cpu["recorded"]),
        "zstd_mb_s": total / 1e6 / t_zstd,
        "zstd_write_time_x": t_zstd / t_rec,
        "zstd_size_saving": 1 - zstd_size / none_size,
    }


def sim_trial(rec: Recorder, i: int, cell, frames: list[bytes] | None) -> None:
    start = i * SECOND
    with rec.trial(
        cell,
        rep=1 + i // 585,
        seed=trial_seed(1, cell, 1),
        perturbation=NoiseModel().sample(np.random.default_rng(i)),
        time_ns=start,
    ) as t:
        if frames:
            t.log_image(frames[i % len(frames)], time_ns=start + 1)
        n = 300
        tt = start + np.arange(n) * 4_166_666
        f = np.abs(np.sin(np.arange(n) / 9 + i)) * 40
        t.log_contact_forces(
            tt, hole_n=f, crate_n=f / 2, hole_filtered_n=f, crate_filtered_n=f / 2, filter="ma20"
        )
        # the ground truth as the simulator logs it: one series call for the trial's samples
        steps = np.arange(38)
        positions = np.stack([0.001 * steps, np.full(38, 0.002), np.full(38, 0.1)], axis=1)
        identity = np.tile([0.0, 0.0, 0.0, 1.0], (38, 1))
        t.log_transform_series(
            start + steps * 20_000_000, {b: (positions, identity) for b in BODIES}
        )
        for k, phase in enumerate(("approach", "contact", "tilt", "insert")):
            t.log_phase(phase, index=k, start_ns=start + k, end_ns=start + k + 1)
        d = OutcomeLabel(i % 6)
        t.set_outcome(TrialOutcome(d.is_success, d, float(f.max()), 1.0), end_ns=start + SECOND - 1)


def write_sweep(path: Path, trials: int, frames: list[bytes] | None) -> float:
    cells = Grid.paper().cells()
    session = SessionInfo(source="sim", seed=1, grid=Grid.paper(), reps=5, noise=NoiseModel())
    t = time.perf_counter()
    with Recorder(path, session) as rec:
        for i in range(trials):
            sim_trial(rec, i, cells[i % len(cells)], frames)
    return time.perf_counter() - t


def bench_table(folder: Path, frames: list[bytes]) -> dict[str, float]:
    plain, images = fresh(folder, "sweep.mcap"), fresh(folder, "sweep-images.mcap")
    write_s = write_sweep(plain, 2925, None)
    write_sweep(images, 2925, frames)

    def table(path: Path) -> None:
        assert open_dataset(path).trials().height == 2925

    # interleaved, best of 7 each: the machine is shared, and load comes and goes
    runs: dict[Path, list[float]] = {plain: [], images: []}
    cpu: dict[Path, list[float]] = {plain: [], images: []}
    for _ in range(7):
        for path in (plain, images):
            t, c = time.perf_counter(), time.process_time()
            table(path)
            runs[path].append(time.perf_counter() - t)
            cpu[path].append(time.process_time() - c)
    t_plain, t_images = min(runs[plain]), min(runs[images])
    stats = {}
    for name, path in (("plain", plain), ("images", images)):
        ds = open_dataset(path)
        ds.trials()
        stats[name] = (ds.read_stats.chunks, ds.read_stats.bytes, path.stat().st_size)
    return {
        "write_ms_per_trial_no_images": write_s / 2925 * 1000,
        "table_s_plain": t_plain,
        "table_s_images": t_images,
        "ratio": t_images / t_plain,
        "cpu_ratio": min(cpu[images]) / min(cpu[plain]),
        "chunks_read_plain": stats["plain"][0],
        "chunks_read_images": stats["images"][0],
        "bytes_read_images": stats["images"][1],
        "file_bytes_plain": stats["plain"][2],
        "file_bytes_images": stats["images"][2],
    }


def bench_compression(folder: Path) -> list[tuple[str, str, float, float, float]]:
    """zstd / lz4 on the uncompressed content of real chunks of the sweep with images."""
    path = folder / "sweep-images.mcap"
    with open_reader(path) as rec:
        summary = rec.summary
    with open(path, "rb") as f:
        assert summary is not None
        samples: dict[str, list[bytes]] = {"image": [], "bulk": [], "table": []}
        for ci in summary.chunk_indexes[1:200]:
            topics = chunk_topics(summary, ci)
            kind = (
                "image"
                if ch.CAMERA_IMAGE.topic in topics
                else ("table" if topics <= set(ch.TABLE_TOPICS) | {ch.PHASE.topic} else "bulk")
            )
            f.seek(ci.chunk_start_offset + 9)
            records = read_chunk(f, ci)
            samples[kind].append(b"".join(getattr(r, "data", b"") for r in records))
    rows = []
    for kind, chunks in samples.items():
        raw = sum(len(c) for c in chunks)
        for name, compress in (
            ("zstd-1 (piflog's)", zstandard.ZstdCompressor(level=1).compress),
            ("zstd-3 (default)", zstandard.ZstdCompressor(level=3).compress),
            ("lz4", lz4.frame.compress),
        ):
            t = time.perf_counter()
            out = sum(len(compress(c)) for c in chunks)
            dt = time.perf_counter() - t
            rows.append((kind, name, raw / out, raw / 1e6 / dt, raw / len(chunks)))
    return rows


def bench_per_trial(folder: Path) -> float:
    times = []
    for k in range(3):
        times.append(write_sweep(fresh(folder, f"prof{k}.mcap"), 300, None) / 300 * 1000)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("folder", type=Path, nargs="?", help="where to write (a temp folder)")
    folder = ap.parse_args().folder or Path(tempfile.mkdtemp(prefix="bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    frames = jpeg_frames(200)
    print(
        f"folder {folder}; 640x480 JPEG frames, "
        f"mean {np.mean([len(f) for f in frames]) / 1e3:.0f} KB"
    )

    img = bench_images(folder, frames)
    print(
        f"[1] image write: plain file {img['plain_mb_s']:.0f} MB/s, Recorder "
        f"{img['recorder_mb_s']:.0f} MB/s -> ratio {img['ratio']:.2f} (target >= 0.5; "
        f"in CPU time {img['cpu_ratio']:.2f}); "
        f"with zstd image chunks {img['zstd_mb_s']:.0f} MB/s = {img['zstd_write_time_x']:.1f}x "
        f"the write time for {100 * img['zstd_size_saving']:.1f} % smaller"
    )
    per_trial = bench_per_trial(folder)
    print(
        "[3] writer cost per sim trial (300 force samples, a series of 38 FrameTransforms x 6 "
        f"bodies): {per_trial:.2f} ms"
    )
    table = bench_table(folder, frames[:50])
    print(
        f"[2] trial table of 2925 trials: {table['table_s_plain'] * 1000:.0f} ms without images "
        f"({table['file_bytes_plain'] / 1e6:.0f} MB file), {table['table_s_images'] * 1000:.0f} ms "
        f"with a frame per trial ({table['file_bytes_images'] / 1e6:.0f} MB file) -> ratio "
        f"{table['ratio']:.2f} (target <= 1.5; in CPU time {table['cpu_ratio']:.2f}); "
        f"chunks read {table['chunks_read_plain']} vs "
        f"{table['chunks_read_images']} ({table['bytes_read_images'] / 1e6:.2f} MB read)"
    )
    print("[4] compression of real chunk contents:")
    for kind, name, ratio, speed, size in bench_compression(folder):
        print(
            f"    {kind:5s} chunks (~{size / 1e3:.0f} KB): {name:4s} ratio {ratio:5.2f}x "
            f"at {speed:6.0f} MB/s"
        )


if __name__ == "__main__":
    main()
