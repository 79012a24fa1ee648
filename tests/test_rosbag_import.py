"""graphpose import rosbag: ROS 1 and ROS 2 bags written here with rosbags' writers."""

from __future__ import annotations

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.io.session_folder import read_robot_csv
from graphpose.model.geometry import quaternion_from_rotation
from test_robot_import import rms_relative, smooth_motion

rosbags = pytest.importorskip("rosbags", reason="the 'ros' extra (pip install graphpose[ros])")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

T0 = 1_700_000_000.0
RECEIVED_LATE_NS = 3_000_000


def _messages(store, robot, kind: str):
    """(stamp in ns, message type, message) of every sample: a PoseStamped, a TFMessage or a TwistStamped."""
    m = store.types
    Header, Time = m["std_msgs/msg/Header"], m["builtin_interfaces/msg/Time"]
    Point, Quaternion = m["geometry_msgs/msg/Point"], m["geometry_msgs/msg/Quaternion"]
    Vector3 = m["geometry_msgs/msg/Vector3"]
    q = quaternion_from_rotation(robot.rotation)
    for k in range(len(robot)):
        ns = int(round((T0 + robot.t[k]) * 1e9))
        seq = {"seq": k} if "seq" in Header.__dataclass_fields__ else {}      # ROS 1's header counts
        header = Header(**seq, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base")
        p, o = robot.position[k].tolist(), q[k].tolist()
        if kind == "pose":
            msg = m["geometry_msgs/msg/PoseStamped"](header=header, pose=m["geometry_msgs/msg/Pose"](
                position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quaternion(x=o[1], y=o[2], z=o[3], w=o[0])))
            yield ns, "geometry_msgs/msg/PoseStamped", msg
        elif kind == "tf":
            def stamped(child, translation, rotation, header=header):
                transform = m["geometry_msgs/msg/Transform"](
                    translation=Vector3(x=translation[0], y=translation[1], z=translation[2]),
                    rotation=Quaternion(x=rotation[1], y=rotation[2], z=rotation[3], w=rotation[0]))
                return m["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=child, transform=transform)
            msg = m["tf2_msgs/msg/TFMessage"](transforms=[stamped("camera_link", [1.0, 2.0, 3.0], [1.0, 0, 0, 0]),
                                                          stamped("stylus", p, o)])
            yield ns, "tf2_msgs/msg/TFMessage", msg
        else:
            v, w = robot.linear_velocity[k].tolist(), robot.angular_velocity[k].tolist()
            msg = m["geometry_msgs/msg/TwistStamped"](header=header, twist=m["geometry_msgs/msg/Twist"](
                linear=Vector3(x=v[0], y=v[1], z=v[2]), angular=Vector3(x=w[0], y=w[1], z=w[2])))
            yield ns, "geometry_msgs/msg/TwistStamped", msg


def write_bag(path, robot, topics: dict[str, str], ros: int):
    """A bag holding ``topics`` (topic -> pose, tf or twist), each message received 3 ms after its stamp."""
    if ros == 2:
        from rosbags.rosbag2 import Writer
        store, writer, serialize = get_typestore(Stores.ROS2_HUMBLE), Writer(path, version=8), "serialize_cdr"
    else:
        from rosbags.rosbag1 import Writer
        store, writer, serialize = get_typestore(Stores.ROS1_NOETIC), Writer(path), "serialize_ros1"
    with writer:
        for topic, kind in topics.items():
            connection = None
            for ns, msgtype, msg in _messages(store, robot, kind):
                if connection is None:
                    connection = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(connection, ns + RECEIVED_LATE_NS, getattr(store, serialize)(msg, msgtype))
    return path


@pytest.mark.parametrize("ros", [1, 2])
def test_pose_stamped_bag_gives_the_models_twist_on_the_header_stamps(tmp_path, ros):
    robot = smooth_motion()
    bag = write_bag(tmp_path / ("run.bag" if ros == 1 else "run"), robot, {"/stylus/pose": "pose"}, ros)
    out = tmp_path / "robot.csv"
    assert main(["import", "rosbag", str(bag), "--pose-topic", "/stylus/pose", "--out", str(out)]) == 0
    imported = read_robot_csv(out)
    np.testing.assert_allclose(imported.t, T0 + robot.t, atol=2e-6)       # the stamps, not the receive times
    assert np.max(np.abs(imported.position - robot.position)) < 1e-4
    assert rms_relative(imported.linear_velocity, robot.linear_velocity) < 0.02
    assert rms_relative(imported.angular_velocity, robot.angular_velocity) < 0.02


def test_tf_with_parent_and_child_and_a_twist_topic(tmp_path):
    robot = smooth_motion(duration=1.0)
    bag = write_bag(tmp_path / "run", robot, {"/tf": "tf", "/stylus/twist": "twist"}, 2)
    out = tmp_path / "robot.csv"
    assert main(["import", "rosbag", str(bag), "--pose-topic", "/tf", "--parent", "base", "--child", "stylus",
                 "--twist-topic", "/stylus/twist", "--out", str(out)]) == 0
    imported = read_robot_csv(out)
    np.testing.assert_allclose(imported.position, robot.position, atol=1e-12)
    np.testing.assert_allclose(imported.linear_velocity, robot.linear_velocity, atol=1e-6)
    np.testing.assert_allclose(imported.angular_velocity, robot.angular_velocity, atol=1e-6)


@pytest.mark.parametrize("argv, message", [
    (["--pose-topic", "/nope"], r"no topic /nope \(--pose-topic\); its topics: /stylus/twist \(geometry_msgs/msg/"
                                r"TwistStamped\), /tf \(tf2_msgs/msg/TFMessage\)"),
    (["--pose-topic", "/tf"], r"/tf holds transforms: give --parent"),
    (["--pose-topic", "/tf", "--parent", "base", "--child", "wrist"],
     r"no transform base -> wrist on /tf; it holds base -> camera_link, base -> stylus"),
    (["--pose-topic", "/stylus/twist"], r"/stylus/twist holds geometry_msgs/msg/TwistStamped, expected"),
])
def test_bag_errors_name_what_is_there(tmp_path, capsys, argv, message):
    import re

    bag = write_bag(tmp_path / "run", smooth_motion(duration=0.1), {"/tf": "tf", "/stylus/twist": "twist"}, 2)
    assert main(["import", "rosbag", str(bag), "--out", str(tmp_path / "robot.csv"), *argv]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_not_a_bag(tmp_path, capsys):
    (tmp_path / "x.bag").write_text("hello")
    assert main(["import", "rosbag", str(tmp_path / "x.bag"), "--pose-topic", "/p",
                 "--out", str(tmp_path / "r.csv")]) == 2
    assert "not a readable ROS 1 or ROS 2 bag" in capsys.readouterr().err
