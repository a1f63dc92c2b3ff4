"""`piflog import rosbag`: a ROS 2 bag written by rosbags here, imported, read back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from piflog.recording import open_dataset

T0 = 1_700_000_000_000_000_000  # the bag's first message, ns
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def header(t_ns: int, frame: str = "camera_optical"):
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame
    )


def m1_pose(i: int) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    a = 0.01 * i
    return (0.05 + 0.001 * i, -0.02, 0.4 - 0.002 * i), (np.sin(a / 2), 0.0, 0.0, np.cos(a / 2))


def pose_msg(t_ns: int, position, quaternion):
    g = "geometry_msgs/msg/"
    return T[g + "PoseStamped"](
        header=header(t_ns),
        pose=T[g + "Pose"](
            position=T[g + "Point"](x=position[0], y=position[1], z=position[2]),
            orientation=T[g + "Quaternion"](
                x=quaternion[0], y=quaternion[1], z=quaternion[2], w=quaternion[3]
            ),
        ),
    )


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("ros") / "session"
    frame = np.full((48, 64, 3), 90, np.uint8)
    jpeg = cv2.imencode(".jpg", frame)[1].ravel()
    with Writer(path, version=9) as writer:
        info = writer.add_connection(
            "/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS
        )
        image = writer.add_connection(
            "/camera/image/compressed", "sensor_msgs/msg/CompressedImage", typestore=TS
        )
        pm1 = writer.add_connection("/aruco/m1/pose", "geometry_msgs/msg/PoseStamped", typestore=TS)
        pm2 = writer.add_connection("/aruco/m2/pose", "geometry_msgs/msg/PoseStamped", typestore=TS)
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        k = np.array([500.0, 0, 32, 0, 500, 24, 0, 0, 1])
        msg = T["sensor_msgs/msg/CameraInfo"](
            header=header(T0),
            height=48,
            width=64,
            distortion_model="plumb_bob",
            d=np.array([0.1, -0.05, 0.0, 0.0, 0.01]),
            k=k,
            r=np.eye(3).ravel(),
            p=np.array([500.0, 0, 32, 0, 0, 500, 24, 0, 0, 0, 1, 0]),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        writer.write(info, T0, TS.serialize_cdr(msg, info.msgtype))
        for i in range(40):  # 10 Hz for 4 s
            t = T0 + i * 100_000_000
            writer.write(
                image,
                t,
                TS.serialize_cdr(
                    T["sensor_msgs/msg/CompressedImage"](
                        header=header(t), format="jpeg", data=jpeg
                    ),
                    image.msgtype,
                ),
            )
            writer.write(pm1, t, TS.serialize_cdr(pose_msg(t, *m1_pose(i)), pm1.msgtype))
            writer.write(
                pm2,
                t + 1000,
                TS.serialize_cdr(pose_msg(t + 1000, (0.1, 0.05, 0.5), (0, 0, 0, 1)), pm2.msgtype),
            )
    return path, jpeg.tobytes()


def test_import_ros2_bag_gives_the_poses(bag, tmp_path, run_cli):
    path, jpeg = bag
    trials = tmp_path / "trials.csv"
    trials.write_text(
        "trial,start_s,end_s,d,x_mm,phi_deg\n1,0.45,1.45,5,3.5,5\n2,2.0,3.05,,-10,-30\n"
    )
    out = tmp_path / "imported.mcap"
    r = run_cli(
        "import",
        "rosbag",
        str(path),
        "-o",
        str(out),
        "--image",
        "/camera/image/compressed",
        "--pose",
        "/aruco/m1/pose=m1",
        "--pose",
        "/aruco/m2/pose=m2",
        "--trials",
        str(trials),
    )
    assert r.returncode == 0, r.stderr
    ds = open_dataset([out])
    table = ds.trials()
    assert table["trial"].to_list() == [1, 2]
    assert table["x_mm"].to_list() == [3.5, -10.0] and table["phi_deg"].to_list() == [5.0, -30.0]
    assert table["d"].to_list() == [5, None] and table["success"].to_list() == [True, None]
    camera = ds.sessions()[0]["camera"]
    assert camera["width"] == 64 and camera["k"][0] == 500.0 and camera["d"][0] == 0.1
    # trial 1 = messages 5..14 (0.5 .. 1.4 s), trial 2 = 20..30 (2.0 .. 3.0 s, cut at 3.05 s)
    for trial, frames in ((1, range(5, 15)), (2, range(20, 31))):
        images = list(ds.messages(out, trial, ["/camera/image"]))
        assert len(images) == len(frames) and all(m.data.data == jpeg for m in images)
        poses = list(ds.messages(out, trial, ["/markers/poses"]))
        m1 = [tf for m in poses for tf in m.data.transforms if tf.child_frame_id == "marker_m1"]
        m2 = [tf for m in poses for tf in m.data.transforms if tf.child_frame_id == "marker_m2"]
        assert len(m1) == len(m2) == len(frames)
        for tf, i in zip(m1, frames, strict=True):
            (x, y, z), quaternion = m1_pose(i)
            assert tf.parent_frame_id == "camera"
            assert (tf.translation.x, tf.translation.y, tf.translation.z) == pytest.approx(
                (x, y, z), abs=1e-12
            )
            r = tf.rotation
            assert (r.x, r.y, r.z, r.w) == pytest.approx(quaternion, abs=1e-12)
        assert all(tf.translation.z == 0.5 for tf in m2)


def test_import_errors_are_one_line(bag, tmp_path, run_cli):
    path, _ = bag
    trials = tmp_path / "t.csv"
    trials.write_text("trial,start_s,end_s\n1,0,1\n")
    out = tmp_path / "x.mcap"
    for args, needle in (
        (["--image", "/nope"], "--image /nope: not in the bag"),
        (["--pose", "/camera/camera_info=m1"], "expected geometry_msgs/msg/PoseStamped"),
        (["--pose", "m1"], "TOPIC=marker_name"),
    ):
        r = run_cli("import", "rosbag", str(path), "-o", str(out), "--trials", str(trials), *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not out.exists()
    r = run_cli(
        "import",
        "rosbag",
        str(tmp_path / "none"),
        "-o",
        str(out),
        "--trials",
        str(trials),
        "--image",
        "/x",
    )
    assert r.returncode == 2 and "not found" in r.stderr
