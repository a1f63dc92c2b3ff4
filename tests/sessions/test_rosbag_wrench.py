"""`piflog import rosbag --wrench --tcp`: real ROS 2 and ROS 1 bags written with rosbags, holding
geometry_msgs/WrenchStamped at 200 Hz and the TCP pose (TF child frame, PoseStamped)."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from piflog.recording import channels as ch
from piflog.recording import open_dataset
from piflog.recording.messages import WrenchRecord

T0 = 1_700_000_000_000_000_000
RATE = 200
SECONDS = 4.0


def force_at(t_s: float) -> float:
    """0.2 N, a 25 N press from 1.2 to 1.4 s, a 60 N one from 2.6 to 2.9 s."""
    if 1.2 <= t_s < 1.4:
        return 25.0
    if 2.6 <= t_s < 2.9:
        return 60.0
    return 0.2


def write_bag(path, store, *, tf: bool):
    ts = get_typestore(store)
    t = ts.types
    g = "geometry_msgs/msg/"
    ros1 = store == Stores.ROS1_NOETIC
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def hdr(t_ns: int, frame: str):
        sec, nsec = divmod(t_ns, 1_000_000_000)
        stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if ros1:
            return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec(x, y, z, kind="Vector3"):
        return t[g + kind](x=x, y=y, z=z)

    def quat(z_deg: float):
        a = np.radians(z_deg) / 2
        return t[g + "Quaternion"](x=0.0, y=0.0, z=np.sin(a), w=np.cos(a))

    writer = Writer1(path) if ros1 else Writer2(path, version=9)
    with writer:
        wconn = writer.add_connection("/ft/wrench", g + "WrenchStamped", typestore=ts)
        if tf:
            tconn = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        else:
            tconn = writer.add_connection("/tcp_pose", g + "PoseStamped", typestore=ts)
        for k in range(round(SECONDS * RATE)):
            t_ns = T0 + k * 1_000_000_000 // RATE
            f = force_at(k / RATE)
            msg = t[g + "WrenchStamped"](
                header=hdr(t_ns, "ft_sensor"),
                wrench=t[g + "Wrench"](force=vec(0.0, 0.6 * f, 0.8 * f), torque=vec(0.1, 0, 0)),
            )
            writer.write(wconn, t_ns, serialize(msg, wconn.msgtype))
            if k % 4:  # the pose at 50 Hz
                continue
            if tf:
                transforms = [
                    t[g + "TransformStamped"](
                        header=hdr(t_ns, "base_link"),
                        child_frame_id=child,
                        transform=t[g + "Transform"](
                            translation=vec(0.4, 0.1, z), rotation=quat(30.0)
                        ),
                    )
                    for child, z in (("shoulder", 0.1), ("tool0", 0.3 - k * 1e-5))
                ]
                tmsg = t["tf2_msgs/msg/TFMessage"](transforms=transforms)
            else:
                tmsg = t[g + "PoseStamped"](
                    header=hdr(t_ns, "base"),
                    pose=t[g + "Pose"](position=vec(0.4, 0.1, 0.3, "Point"), orientation=quat(30)),
                )
            writer.write(tconn, t_ns, serialize(tmsg, tconn.msgtype))


@pytest.fixture
def trials_csv(tmp_path):
    p = tmp_path / "trials.csv"
    p.write_text("trial,start_s,end_s,d,x_mm,phi_deg\n1,0.5,1.8,4,3.5,5\n2,2.0,3.5,,-10,-30\n")
    return p


@pytest.mark.parametrize(
    ("store", "name", "tf"),
    [(Stores.ROS2_HUMBLE, "bag2", True), (Stores.ROS1_NOETIC, "bag1.bag", False)],
)
def test_wrench_and_tcp_come_in_from_a_bag(tmp_path, trials_csv, run_cli, store, name, tf):
    bag = tmp_path / name
    write_bag(bag, store, tf=tf)
    out = tmp_path / "imported.mcap"
    tcp = "/tf=tool0" if tf else "/tcp_pose"
    r = run_cli("import", "rosbag", str(bag), "-o", str(out), "--wrench", "/ft/wrench",
                "--tcp", tcp, "--trials", str(trials_csv))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "0 images, 0 marker poses, 562 wrench samples, 142 TCP poses" in r.stderr, r.stderr
    ds = open_dataset(out)
    table = ds.trials()
    assert table["max_contact_force_n"].to_list() == pytest.approx([25.0, 60.0], abs=1e-3)
    assert table["d_suggested"].to_list() == [3, 2]
    assert table["d"].to_list() == [4, None]  # the trials CSV's label stays the label
    for trial, (lo, hi) in ((1, (0.5, 1.8)), (2, (2.0, 3.5))):
        batches = list(ds.records(out, trial, WrenchRecord))
        t = (np.concatenate([b.t_ns for b in batches]) - T0) / 1e9
        assert t.min() == pytest.approx(lo) and t.max() == pytest.approx(hi)
        assert len(t) == round((hi - lo) * RATE) + 1
        assert {b.frame_id for b in batches} == {"ft_sensor"}
        fz = np.concatenate([b.fz_n for b in batches])
        assert fz.max() == pytest.approx(0.8 * (25.0 if trial == 1 else 60.0))
        poses = list(ds.messages(out, trial, [ch.TCP_POSES.topic]))
        assert len(poses) == round((hi - lo) * RATE / 4) + 1
        (transform,) = poses[0].foxglove.transforms
        assert (transform.parent_frame_id, transform.child_frame_id) == ("base", "tcp")
        assert transform.translation.x == pytest.approx(0.4)
        assert transform.rotation.z == pytest.approx(np.sin(np.radians(15)))


def test_wrench_and_tcp_topic_errors_are_one_line(tmp_path, trials_csv, run_cli):
    bag = tmp_path / "bag2"
    write_bag(bag, Stores.ROS2_HUMBLE, tf=True)
    base = ["import", "rosbag", str(bag), "--trials", str(trials_csv)]
    cases = [
        (["--wrench", "/tf"], "--wrench /tf: type tf2_msgs/msg/TFMessage, expected geometry_msgs"),
        (["--wrench", "/nope"], "--wrench /nope: not in the bag"),
        (["--wrench", "/ft/wrench", "--tcp", "/tf"], "--tcp /tf: a TF topic: name the TCP's"),
        (["--wrench", "/ft/wrench", "--tcp", "/tf="], "--tcp '/tf=': expected TOPIC"),
    ]
    for extra, message in cases:
        out = tmp_path / "x.mcap"
        r = run_cli(*base, "-o", str(out), *extra)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"piflog: error: {message}"), r.stderr
        assert not out.exists()
