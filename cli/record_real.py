"""`piflog record real`: record trials at the robot (camera frames, marker poses, labels)."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from piflog.errors import InputError
from piflog.model import ActionParams, Grid
from piflog.recording import SessionInfo
from piflog.recording.labels import read_labels_csv
from piflog.recording.sidecar import Label
from piflog.scene import MarkerConfig
from piflog.sessions.accounting import RealSessionResult, TrialReport, numbers
from piflog.sessions.plan import PlannedTrial, read_plan, read_segments
from piflog.sessions.real import AfterLabel, LiveObserver, record_real
from piflog.sessions.wrench.record import FILTER_MS
from piflog.sessions.wrench.sources import WrenchSource, open_wrench
from piflog.vision.calibration import load_intrinsics
from piflog.vision.detect import DetectorSettings, MarkerDetector
from piflog.vision.sources import CameraSource, FrameSource, open_source

from .common import (
    ConnectOption,
    RecordingOutputOption,
    RerunOption,
    check_new_recording,
    check_probabilities,
    console,
    err_console,
    interrupted,
    live_view,
    plural,
    progress_counter,
    target_option,
    warn,
)
from .verify import DEFAULT_CONFIDENCE, bound_text

if TYPE_CHECKING:
    from piflog.analysis.verify import Verdict
    from piflog.viz.live import LiveCamera

WRENCH_HELP = (
    "Force/torque stream recorded into each trial: rtde:HOST[:FREQ] (a UR controller over RTDE, "
    "FREQ Hz, default 500; needs pip install 'piflog\\[ur]') or csv:FILE (columns "
    "t_s,fx,fy,fz,tx,ty,tz in N and N·m, optionally x_m,y_m,z_m,qx,qy,qz,qw: the TCP pose). "
    "With a video or an image folder, t_s counts seconds from the first frame on the frames' "
    "own clock; with a live camera, t_s is UNIX time in seconds and the file is read as it "
    "grows (a sensor's log being written). Each trial's peak force "
    f"(|F| after a {FILTER_MS:g} ms causal moving average, as in the simulator) fills "
    "max_contact_force_n and suggests d."
)


def command(
    source: Annotated[
        str,
        typer.Option(
            "--source",
            help="Camera index (0, 1, ...), an image folder, or a video file.",
            show_default=False,
        ),
    ],
    calib: Annotated[
        Path,
        typer.Option(
            "--calib",
            help="Camera calibration: ROS camera_info YAML or OpenCV FileStorage YAML.",
            show_default=False,
        ),
    ],
    markers: Annotated[
        Path,
        typer.Option(
            "--markers",
            help="Markers file (dictionary, size_m, ids {m1, m2, m3}, sizes_m; `piflog scene "
            "--markers -o FILE` writes one), or a scene file: its markers section.",
            show_default=False,
        ),
    ],
    plan: Annotated[
        Path,
        typer.Option(
            "--plan",
            help="Plan CSV with header x_mm,phi_deg,trials (sets and repetitions).",
            show_default=False,
        ),
    ],
    output: RecordingOutputOption,
    shuffle: Annotated[
        int | None,
        typer.Option("--shuffle", help="Run the plan's trials in an order shuffled by this seed."),
    ] = None,
    blind: Annotated[
        bool,
        typer.Option(
            "--blind", help="Blind session: the crate pose is not updated before the action."
        ),
    ] = False,
    labels: Annotated[
        Path | None,
        typer.Option(
            "--labels", help="Labels CSV (trial,d[,note]; trial = 1-based): implies --no-prompt."
        ),
    ] = None,
    no_prompt: Annotated[
        bool,
        typer.Option(
            "--no-prompt", help="No questions: cut trials by --frames-per-trial or --segments."
        ),
    ] = False,
    frames_per_trial: Annotated[
        int | None,
        typer.Option(
            "--frames-per-trial", help="Without a prompt: N consecutive frames per trial."
        ),
    ] = None,
    segments: Annotated[
        Path | None,
        typer.Option(
            "--segments",
            help="Without a prompt: CSV trial,start_frame,end_frame (0-based, inclusive).",
        ),
    ] = None,
    realtime: Annotated[
        bool,
        typer.Option(
            "--realtime/--fast",
            help="Replay a video or folder at its own rate, or as fast as possible.",
        ),
    ] = True,
    fps: Annotated[float, typer.Option("--fps", help="Frame rate of an image folder.")] = 30.0,
    clahe: Annotated[
        bool, typer.Option("--clahe/--no-clahe", help="CLAHE before detection (paper: on).")
    ] = True,
    clahe_clip: Annotated[float, typer.Option("--clahe-clip", help="CLAHE clip limit.")] = 2.0,
    clahe_tiles: Annotated[int, typer.Option("--clahe-tiles", help="CLAHE tile grid (N x N).")] = 8,
    notes: Annotated[str, typer.Option("--notes", help="Free text stored with the session.")] = "",
    wrench: Annotated[
        str | None, typer.Option("--wrench", help=WRENCH_HELP, show_default=False)
    ] = None,
    target: Annotated[
        float | None,
        target_option(
            "The stop rule live (as `piflog verify`): after each label, the set's "
            "anytime-valid bound and its decision against this success probability (0 < P < 1; "
            "needs --plan). Default: none.",
        ),
    ] = None,
    rerun: RerunOption = False,
    connect: ConnectOption = None,
) -> None:
    """Record a real session: for each trial of the plan, frames and ArUco marker poses
    (CLAHE + sub-pixel corners + IPPE_SQUARE) and the operator's outcome d (0..5).

    Interactive by default: shows the next set, starts on Enter, stops on Enter, asks for d.
    A video or an image folder stands still while you are asked: it plays only while a trial
    records (a camera, or any source beside --wrench rtde:..., runs on). Ctrl-C ends the session
    cleanly, keeping every finished trial.

    With --target P, each label is followed by its set's bound at 95 % and the decision
    (certified, refuted, or continue with about how many more trials), counted over this
    session's trials. Once every set of the plan is decided, an operator is asked whether to
    stop there (the plan's other trials are then not recorded, and not missed); a session cut
    by --frames-per-trial or --segments says so and records the rest of its cuts, which the
    robot makes whether piflog watches or not. `piflog verify` gives the same bound over
    every recording afterwards.
    """
    check_new_recording(output)
    if not output.parent.is_dir():
        raise InputError(f"{output}: folder {output.parent} does not exist")
    if clahe_tiles < 1 or clahe_clip <= 0:
        raise InputError("--clahe-tiles must be >= 1 and --clahe-clip > 0")
    if fps <= 0:
        raise InputError(f"--fps {fps}: expected a rate > 0")
    check_probabilities(target)
    prompt = labels is None and not no_prompt
    _check_cutting(prompt, frames_per_trial, segments, realtime=realtime)
    intrinsics = load_intrinsics(calib)
    marker_config = MarkerConfig.load(markers)
    trials = read_plan(plan, shuffle_seed=shuffle)
    cut = read_segments(segments) if segments is not None else None
    label_rows = read_labels_csv(labels) if labels is not None else None
    settings = DetectorSettings(
        clahe=clahe, clahe_clip_limit=clahe_clip, clahe_tile_grid=(clahe_tiles, clahe_tiles)
    )
    if wrench is not None and wrench.strip().startswith("rtde:") and not realtime:
        raise InputError(
            "--fast reads frames as fast as possible, a robot's live wrench cannot follow: "
            "use --realtime with --wrench rtde:..."
        )
    frames = open_source(source, realtime=realtime, fps=fps)
    forces: WrenchSource | None = None
    if wrench is not None:
        try:
            forces = open_wrench(
                wrench, clock="unix" if isinstance(frames, CameraSource) else "frames"
            )
        except InputError as exc:
            frames.close()
            raise InputError(f"--{exc}") from None
    session = SessionInfo(
        source="real",
        seed=shuffle,
        markers=marker_config.to_dict(),
        camera=intrinsics,
        blind=blind,
        notes=notes,
        extra={
            "source": frames.name,
            "fps": frames.fps,
            "plan": str(plan),
            "detector": {
                "clahe": settings.clahe,
                "clahe_clip_limit": settings.clahe_clip_limit,
                "clahe_tile_grid": list(settings.clahe_tile_grid),
                "corner_refinement": settings.corner_refinement,
            },
            **(
                {}
                if forces is None
                else {
                    "wrench": {
                        "source": forces.name,
                        "frame_id": forces.frame_id,
                        "rate_hz": forces.rate_hz,
                        "clock": forces.clock,
                        "filter_ms": FILTER_MS,
                    }
                }
            ),
        },
    )
    detector = MarkerDetector(marker_config, intrinsics, settings)

    def open_live(spawn: bool, url: str | None) -> LiveCamera:
        from piflog.viz.live import LiveCamera

        plan_grid = Grid(
            x_mm=tuple(sorted({t.params.x_mm for t in trials})),
            phi_deg=tuple(sorted({t.params.phi_deg for t in trials})),
        )
        return LiveCamera(intrinsics, grid=plan_grid, spawn=spawn, connect=url)

    stop_rule = None
    if target is not None:
        # an operator reads the prompts' console; a scripted session's lines go with its
        # progress bar and summary, on stderr
        said = console if prompt else err_console
        stop_rule = LiveBound(
            [t.params for t in trials],
            target,
            tell=lambda text: said.print(text, markup=False, highlight=False, soft_wrap=True),
            ask=input if prompt else None,
        )
    with contextlib.ExitStack() as stack:
        live = live_view(stack, rerun, connect, open_live, "recording")
        result = _record(
            output,
            session,
            frames,
            detector,
            trials,
            prompt,
            label_rows,
            frames_per_trial,
            cut,
            live,
            forces,
            stop_rule,
        )
    if result.interrupted and prompt:
        err_console.print()  # end the prompt line that Ctrl-C cut
    warn(result.warnings)
    if live is not None:
        warn(live.warnings)
    for line in summary_lines(output, result):
        err_console.print(line, markup=False, highlight=False, soft_wrap=True)
    if result.interrupted:
        raise interrupted(signal.SIGINT, "every finished trial is kept")


def _check_cutting(
    prompt: bool, frames_per_trial: int | None, segments: Path | None, *, realtime: bool
) -> None:
    """How the trials are cut fits how they are labelled: an operator's prompts cut them,
    a scripted session needs --frames-per-trial or --segments; an operator needs --realtime."""
    if prompt and (frames_per_trial is not None or segments is not None):
        raise InputError("--frames-per-trial and --segments need --no-prompt or --labels")
    if not prompt and (frames_per_trial is None) == (segments is None):
        raise InputError(
            "without prompts (--no-prompt, --labels), trials are cut by --frames-per-trial N "
            "or by --segments CSV (one of them)"
        )
    if frames_per_trial is not None and frames_per_trial < 1:
        raise InputError(f"--frames-per-trial {frames_per_trial}: expected an integer >= 1")
    if prompt and not realtime:
        raise InputError(
            "--fast replays without pacing, which an operator cannot follow: use it with "
            "--no-prompt or --labels"
        )


def summary_lines(output: Path, result: RealSessionResult) -> list[str]:
    """What was recorded: trials against the plan, frames, frames with markers (per session
    and per trial)."""
    labelled = sum(t.d is not None for t in result.trials if t.complete)
    missing = (
        f"; plan trials {numbers(result.not_recorded)} not recorded" if result.not_recorded else ""
    )
    lines = [
        f"{output}: {result.complete_trials} of {plural(result.planned, 'planned trial')} kept "
        f"({labelled} labelled){missing}; {plural(result.frames_logged, 'frame')} logged, "
        f"{result.frames_with_markers} with markers, {result.frames_dropped} dropped (source "
        f"delivered {result.frames_read})"
    ]
    if result.trials:
        per_trial = ", ".join(
            f"{t.trial}: {t.frames_with_markers}/{t.frames}" for t in result.trials
        )
        lines.append(f"frames with markers per trial: {per_trial}")
    w = result.wrench
    if w is not None:
        lines.append(
            f"wrench: {plural(w['logged'], 'sample')} recorded in trials, {w['between_trials']} "
            f"between trials, {w['dropped']} dropped, {w['late']} late (source delivered "
            f"{w['delivered']})"
        )
        peaks = ", ".join(
            f"{t.trial}: {'-' if t.peak_force_n is None else f'{t.peak_force_n:.1f}'}"
            + ("" if t.d_suggested is None else f" (d {int(t.d_suggested)})")
            for t in result.trials
        )
        if peaks:
            lines.append(f"peak force per trial [N] (suggested d): {peaks}")
    return lines


def _record(
    output: Path,
    session: SessionInfo,
    frames: FrameSource,
    detector: MarkerDetector,
    trials: list[PlannedTrial],
    prompt: bool,
    label_rows: list[Label] | None,
    frames_per_trial: int | None,
    cut: list[tuple[int, int]] | None,
    live: LiveObserver | None,
    forces: WrenchSource | None,
    after_label: AfterLabel | None,
) -> RealSessionResult:
    if prompt:
        return record_real(
            output,
            session,
            frames,
            detector,
            trials,
            ask=input,
            tell=lambda text: console.print(text, markup=False, highlight=False),
            live=live,
            wrench=forces,
            after_label=after_label,
        )
    with progress_counter("recording") as on_progress:
        return record_real(
            output,
            session,
            frames,
            detector,
            trials,
            labels=label_rows,
            frames_per_trial=frames_per_trial,
            segments=cut,
            on_progress=on_progress,
            live=live,
            wrench=forces,
            after_label=after_label,
        )


class LiveBound:
    """``--target``: the stop rule after each label (the session's ``after_label``). Tells the
    set's bound and decision over this session's trials; once every set of the plan is
    decided, asks whether to stop (``ask``, an operator) or, without one, says so and goes
    on."""

    def __init__(
        self,
        plan_sets: list[ActionParams],
        target: float,
        tell: Callable[[str], None],
        ask: Callable[[str], str] | None,
    ) -> None:
        self.outcomes: dict[ActionParams, list[bool]] = {p: [] for p in plan_sets}
        self.decisions: dict[ActionParams, str] = {p: "continue" for p in plan_sets}
        self.target = target
        self.tell = tell
        self.ask = ask
        self.offered = False  # the offer to stop is made once

    def __call__(self, report: TrialReport) -> bool:
        from piflog.analysis.verify import verify_sequence

        assert report.d is not None
        outcomes = self.outcomes.setdefault(report.params, [])
        outcomes.append(report.d.is_success)
        verdict = verify_sequence(outcomes, self.target, DEFAULT_CONFIDENCE)
        self.decisions[report.params] = verdict.decision
        self.tell(bound_line(report.params, verdict))
        if self.offered or any(d == "continue" for d in self.decisions.values()):
            return False
        self.offered = True
        decided = "; ".join(f"{p}: {d}" for p, d in self.decisions.items())
        if self.ask is None:
            self.tell(
                f"Every set of the plan is decided after trial {report.trial} ({decided}); "
                "the session records the rest of its cuts."
            )
            return False
        while True:
            answer = self.ask(
                f"Every set of the plan is decided ({decided}): stop the session now? [Y/n] "
            )
            choice = answer.strip().lower()
            if choice in ("", "y", "yes"):
                return True
            if choice in ("n", "no"):
                return False
            self.tell(f"{answer.strip()!r}: answer y (stop) or n (go on with the plan)")


def bound_line(params: ActionParams, verdict: Verdict) -> str:
    """``x=3.5,phi=5: 9/9, at least 0.71, at most 1.00 — continue, ~25 more``."""
    lower, upper = bound_text(verdict.lower_bound, verdict.upper_bound, 2)
    head = (
        f"{params}: {verdict.successes}/{verdict.trials}, at least {lower}, at most {upper} — "
        f"{verdict.decision}"
    )
    if verdict.decision != "continue":
        return head
    if verdict.more_trials is None:
        return f"{head}, no decision in sight at this rate"
    return f"{head}, ~{verdict.more_trials} more"
