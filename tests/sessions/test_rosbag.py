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
    camera = ds.sessions()[0].camera
    assert camera is not None
    assert camera.width == 64 and camera.k[0] == 500.0 and camera.d[0] == 0.1
    # trial 1 = messages 5..14 (0.5 .. 1.4 s), trial 2 = 20..30 (2.0 .. 3.0 s, cut at 3.05 s)
    for trial, frames in ((1, range(5, 15)), (2, range(20, 31))):
        images = list(ds.messages(out, trial, ["/camera/image"]))
        assert len(images) == len(frames) and all(m.foxglove.data == jpeg for m in images)
        poses = list(ds.messages(out, trial, ["/markers/poses"]))
        m1 = [tf for m in poses for tf in m.foxglove.transforms if tf.child_frame_id == "marker_m1"]
        m2 = [tf for m in poses for tf in m.foxglove.transforms if tf.child_frame_id == "marker_m2"]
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
        (["--pose", "m1"], "--pose 'm1': expected TOPIC=ROLE"),
        (["--pose", "/aruco/m2/pose=m4"], "--pose '/aruco/m2/pose=m4': 'm4': unknown marker role"),
        (["--pose", "/aruco/m2/pose=m_2"], "'m_2': unknown marker role (did you mean m2?)"),
        ([], "nothing to import: give --image TOPIC, --pose TOPIC=ROLE and/or --wrench TOPIC"),
    ):
        r = run_cli("import", "rosbag", str(path), "-o", str(out), "--trials", str(trials), *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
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


def test_import_ros1_bag_with_raw_images(tmp_path, run_cli):
    """A ROS 1 bag: raw rgb8 sensor_msgs/Image (JPEG-encoded on import), CameraInfo with
    ROS 1 field names (K, D), a PoseStamped topic."""
    from rosbags.rosbag1 import Writer as Writer1

    ts = get_typestore(Stores.ROS1_NOETIC)
    t1 = ts.types
    bag = tmp_path / "session.bag"
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :, 0] = 200  # red in RGB order

    def hdr(t: int):
        sec, nsec = divmod(t, 1_000_000_000)
        return t1["std_msgs/msg/Header"](
            seq=0, stamp=t1["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="cam"
        )

    with Writer1(bag) as writer:
        info = writer.add_connection("/cam/info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        image = writer.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        pose = writer.add_connection("/aruco/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        roi = t1["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        msg = t1["sensor_msgs/msg/CameraInfo"](
            header=hdr(T0),
            height=48,
            width=64,
            distortion_model="plumb_bob",
            D=np.zeros(5),
            K=np.array([400.0, 0, 32, 0, 400, 24, 0, 0, 1]),
            R=np.eye(3).ravel(),
            P=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        writer.write(info, T0, ts.serialize_ros1(msg, info.msgtype))
        g = "geometry_msgs/msg/"
        for i in range(10):
            t = T0 + i * 100_000_000
            img = t1["sensor_msgs/msg/Image"](
                header=hdr(t),
                height=48,
                width=64,
                encoding="rgb8",
                is_bigendian=0,
                step=64 * 3,
                data=rgb.ravel(),
            )
            writer.write(image, t, ts.serialize_ros1(img, image.msgtype))
            p = t1[g + "PoseStamped"](
                header=hdr(t),
                pose=t1[g + "Pose"](
                    position=t1[g + "Point"](x=0.01 * i, y=0.0, z=0.5),
                    orientation=t1[g + "Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            writer.write(pose, t, ts.serialize_ros1(p, pose.msgtype))
    trials = tmp_path / "trials.csv"
    trials.write_text("trial,start_s,end_s,d\n1,0,0.95,3\n")
    out = tmp_path / "ros1.mcap"
    r = run_cli(
        "import",
        "rosbag",
        str(bag),
        "-o",
        str(out),
        "--image",
        "/cam/image_raw",
        "--pose",
        "/aruco/pose=m3",
        "--trials",
        str(trials),
    )
    assert r.returncode == 0, r.stderr
    assert "no x_mm,phi_deg" in r.stderr  # said, not silently zero
    ds = open_dataset([out])
    assert ds.trials()["d"].to_list() == [3]
    camera = ds.sessions()[0].camera
    assert camera is not None and camera.k[0] == 400.0
    images = list(ds.messages(out, 1, ["/camera/image"]))
    assert len(images) == 10
    decoded = cv2.imdecode(np.frombuffer(images[0].foxglove.data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None
    assert abs(int(decoded[24, 32, 2]) - 200) <= 3 and int(decoded[24, 32, 0]) <= 3  # BGR: red
    xs = [
        tf.translation.x
        for m in ds.messages(out, 1, ["/markers/poses"])
        for tf in m.foxglove.transforms
        if tf.child_frame_id == "marker_m3"
    ]
    assert xs == pytest.approx([0.01 * i for i in range(10)])


def test_session_and_calibration_are_at_the_bags_time(bag, tmp_path, run_cli):
    """Not at the time of the import: the file spans the bag's trials, and the calibration
    comes before the first image."""
    from mcap.reader import make_reader

    path, _ = bag
    trials = tmp_path / "trials.csv"
    trials.write_text("trial,start_s,end_s\n1,0,1.45\n")
    out = tmp_path / "timed.mcap"
    r = run_cli("import", "rosbag", str(path), "-o", str(out), "--image",
                "/camera/image/compressed", "--trials", str(trials))  # fmt: skip
    assert r.returncode == 0, r.stderr
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        times = {
            channel.topic: message.log_time
            for _, channel, message in reader.iter_messages(
                topics=["/piflog/session", "/camera/calibration"]
            )
        }
    assert times == {"/piflog/session": T0, "/camera/calibration": T0}
    assert stats.message_start_time == T0
    assert stats.message_end_time <= T0 + 1_450_000_000
    assert open_dataset([out]).sessions()[0].created_ns == T0


def test_trial_window_outside_the_bag_is_an_error(bag, tmp_path, run_cli):
    path, _ = bag
    trials = tmp_path / "late.csv"
    trials.write_text("trial,start_s,end_s\n1,0,1\n2,12,15\n")  # the bag lasts 3.9 s
    out = tmp_path / "late.mcap"
    r = run_cli("import", "rosbag", str(path), "-o", str(out), "--image",
                "/camera/image/compressed", "--trials", str(trials))  # fmt: skip
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.strip() == (
        "piflog: error: trials: trial 2 (12..15 s) starts after the bag ends (3.900 s after its "
        "first message; times are seconds from the bag's start)"
    )
    # a window inside the bag without a message is recorded, and said
    trials.write_text("trial,start_s,end_s\n1,0,1\n2,1.02,1.08\n")
    r = run_cli("import", "rosbag", str(path), "-o", str(out), "--image",
                "/camera/image/compressed", "--trials", str(trials))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "piflog: warning: trial 2: no image or marker pose in its window" in r.stderr
    assert "2 trials, 11 images" in r.stderr
