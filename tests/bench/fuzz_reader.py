"""Coverage-guided fuzzing of piflog's readers (atheris, libFuzzer), seeded with real recordings.

    pip install -e '.[fuzz]'
    python tests/bench/fuzz_reader.py -max_total_time=600            # ten minutes
    python tests/bench/fuzz_reader.py CRASH_FILE                      # re-run one input

Each input is written as a recording (and, from a flag byte, as its labels sidecar) and read
the ways the commands read it: the trial table and every trial's messages (``info``,
``analyze``, ``view``), ``doctor`` and ``doctor --recover``, and the sidecar. piflog's own
errors (:class:`piflog.errors.PiflogError`) are expected; any other exception is a crash and
libFuzzer keeps the input (``crash-*``), and so is a recovery that keeps fewer trials than
the reader reads, or one that doctor does not pass. ``-timeout`` (default here 10 s) and
``-rss_limit_mb`` (2048) turn a hang or an unbounded allocation into a crash too. The seeds
are real recordings (with and without camera frames, a killed writer's, a sidecar) in a
corpus folder that libFuzzer grows with every input that reaches new code.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

with atheris.instrument_imports(include=["piflog", "mcap"]):
    from piflog.errors import PiflogError
    from piflog.model import OutcomeLabel
    from piflog.recording import Label, add_labels, open_dataset, sidecar_path
    from piflog.recording.doctor import check_recording
    from piflog.recording.recover import recover_recording
    from piflog.recording.sidecar import read_sidecar

from damage_samples import write_pristine
from recording_samples import killed_recording

WORK = Path(
    tempfile.mkdtemp(prefix="piflog-fuzz-", dir="/dev/shm" if Path("/dev/shm").is_dir() else None)
)
RECORDING = WORK / "input.mcap"
SIDECAR = sidecar_path(RECORDING)
RECOVERED = WORK / "recovered.mcap"


def seeds(folder: Path) -> None:
    """Real recordings as the first inputs: the flag byte 0 (recording only), 1 (also as its
    sidecar)."""
    folder.mkdir(parents=True, exist_ok=True)
    made = WORK / "seeds"
    made.mkdir(exist_ok=True)
    for images in (0, 2):
        path = made / f"rec{images}.mcap"
        write_pristine(path, trials=3, images=images)
        (folder / f"seed-rec{images}").write_bytes(b"\0" + path.read_bytes())
    add_labels(made / "rec0.mcap", [Label(1, OutcomeLabel(4), "ok"), Label(2, OutcomeLabel(0))])
    (folder / "seed-sidecar").write_bytes(b"\1" + sidecar_path(made / "rec0.mcap").read_bytes())
    killed = made / "killed.mcap"
    killed_recording(killed, "fuzz-killed", after=2)
    data = killed.read_bytes()
    (folder / "seed-killed").write_bytes(b"\0" + data[: 64 * 1024])


def read_everything(data: bytes) -> None:
    """Read one input every way the commands do; only piflog's own errors may come out."""
    if not data:
        return
    flag, body = data[0], data[1:]
    for p in (RECORDING, SIDECAR, RECOVERED):
        p.unlink(missing_ok=True)
    if flag & 1:  # the input is a labels sidecar of an intact recording
        RECORDING.write_bytes(PRISTINE)
        SIDECAR.write_bytes(body)
        read_sidecar(SIDECAR)
    else:
        RECORDING.write_bytes(body)
    read = 0
    try:
        ds = open_dataset(RECORDING)
        table = ds.trials()
        ds.labels()
        for trial in table["trial"].to_list():
            for _ in ds.messages(RECORDING, trial):
                pass
        read = table.height
    except PiflogError:
        pass
    try:
        check_recording(RECORDING)
        recover_recording(RECORDING, RECOVERED)
    except PiflogError:
        return
    # the oracle beyond "no exception": recovery keeps at least what the reader reads, and
    # what it writes is clean
    if read:
        recovered = open_dataset(RECOVERED).trials().height
        if recovered < read:
            raise AssertionError(f"recovered {recovered} trials, the reader read {read}")
        if check_recording(RECOVERED).damaged:
            raise AssertionError("the recovered file is not clean")


def main() -> None:
    corpus = WORK / "corpus"
    args = [a for a in sys.argv[1:] if not a.startswith("-")]
    if not args:
        seeds(corpus)
        args = [str(corpus)]
    flags = [a for a in sys.argv[1:] if a.startswith("-")]
    defaults = ["-timeout=10", "-rss_limit_mb=2048", "-max_len=131072", "-print_final_stats=1"]
    given = {f.split("=")[0] for f in flags}
    flags += [d for d in defaults if d.split("=")[0] not in given]
    atheris.Setup([sys.argv[0], *flags, *args], read_everything)
    atheris.Fuzz()


_pristine = WORK / "pristine.mcap"
write_pristine(_pristine, trials=2, images=1)
PRISTINE = _pristine.read_bytes()

if __name__ == "__main__":
    os.environ.setdefault("CI", "true")
    main()
