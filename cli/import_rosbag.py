"""`piflog import rosbag`: a ROS 1 or ROS 2 bag (images, camera info, marker poses) as a
piflog recording, cut into trials by a CSV."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import InputError
from piflog.sessions.rosbag import (
    TopicError,
    import_rosbag,
    parse_pose_topics,
    parse_tcp_topic,
    read_trials_csv,
)

from .common import (
    RecordingOutputOption,
    check_new_recording,
    err_console,
    plural,
    progress_counter,
    warn,
)


def command(
    bag: Annotated[
        Path,
        typer.Argument(help="A ROS 1 .bag file or a ROS 2 bag folder.", show_default=False),
    ],
    output: RecordingOutputOption,
    trials: Annotated[
        Path,
        typer.Option(
            "--trials",
            help="CSV trial,start_s,end_s[,d][,x_mm,phi_deg][,note]: seconds from the bag's start.",
            show_default=False,
        ),
    ],
    image: Annotated[
        str | None,
        typer.Option("--image", help="Image topic (sensor_msgs/Image or CompressedImage)."),
    ] = None,
    pose: Annotated[
        list[str] | None,
        typer.Option(
            "--pose",
            help="Marker pose topic (geometry_msgs/PoseStamped) and its marker's role "
            "(m1 gripper, m2 crate top, m3 crate side): TOPIC=m1. Repeat for each marker.",
        ),
    ] = None,
    camera_info: Annotated[
        str | None,
        typer.Option("--camera-info", help="CameraInfo topic (default: the first in the bag)."),
    ] = None,
    wrench: Annotated[
        str | None,
        typer.Option(
            "--wrench",
            help="Force/torque topic (geometry_msgs/WrenchStamped), recorded into each trial; "
            "its filtered peak fills max_contact_force_n and suggests d.",
        ),
    ] = None,
    tcp: Annotated[
        str | None,
        typer.Option(
            "--tcp",
            help="The robot's TCP pose: a geometry_msgs/PoseStamped topic, or TOPIC=CHILD for "
            "the transform to frame CHILD on a tf2_msgs/TFMessage topic (e.g. /tf=tool0); "
            "recorded as base -> tcp on /robot/tcp.",
        ),
    ] = None,
) -> None:
    """Import a ROS bag (no ROS install needed) as a piflog recording: frames, the camera
    calibration, and marker poses on /markers/poses (camera -> marker_NAME), in trials."""
    check_new_recording(output)
    if not image and not pose and not wrench:
        raise InputError(
            "nothing to import: give --image TOPIC, --pose TOPIC=ROLE and/or --wrench TOPIC"
        )
    spans, has_params = read_trials_csv(trials)
    try:
        topics = parse_pose_topics(pose or [])
        tcp_topic, tcp_child = parse_tcp_topic(tcp) if tcp else (None, None)
        with progress_counter("importing") as on_progress:
            result = import_rosbag(
                bag,
                output,
                image_topic=image,
                pose_topics=topics,
                trials=spans,
                camera_info_topic=camera_info,
                has_params=has_params,
                on_progress=on_progress,
                wrench_topic=wrench,
                tcp_topic=tcp_topic,
                tcp_child=tcp_child,
            )
    except TopicError as exc:  # the library names the topic's kind; the option is ours
        raise InputError(f"--{exc.what.replace('_', '-')} {exc.detail}") from None
    warn(result.warnings)
    images, poses = sum(result.images.values()), sum(result.poses.values())
    forces = ""
    if wrench:
        forces = f", {plural(sum(result.wrench.values()), 'wrench sample')}"
    if tcp:
        forces += f", {plural(sum(result.tcp.values()), 'TCP pose')}"
    err_console.print(
        f"{output}: {plural(result.trials, 'trial')}, {plural(images, 'image')}, "
        f"{plural(poses, 'marker pose')}{forces} ({plural(result.outside, 'message')} outside "
        "the trials left out)",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
