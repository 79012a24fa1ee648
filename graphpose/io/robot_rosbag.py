"""The stylus poses of a ROS 1 or ROS 2 bag as a robot stream (``graphpose import rosbag``).

Read with the pure-Python ``rosbags`` package (the ``ros`` extra). Poses are
geometry_msgs/PoseStamped on a topic, or tf2_msgs/TFMessage (``/tf``) transforms from a parent
(the robot base) to a child (the stylus) frame; the optional twist is geometry_msgs/TwistStamped
in the base frame. Times are the messages' header stamps (when the robot measured), not the
times the bag received them; without a twist topic the twist is differentiated from the poses
(:func:`graphpose.io.robot_import.twist_from_poses`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from graphpose.io.robot_import import DEFAULT_SMOOTH_S, twist_from_poses
from graphpose.io.session import RobotStream
from graphpose.model.geometry import rotation_from_quaternion

if TYPE_CHECKING:   # the messages' types (deserialize returns object; the ROS 1 classes have the same fields)
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__PoseStamped as PoseStamped
    from rosbags.typesys.stores.ros2_humble import geometry_msgs__msg__TwistStamped as TwistStamped
    from rosbags.typesys.stores.ros2_humble import tf2_msgs__msg__TFMessage as TFMessage

POSE = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"
TWIST = "geometry_msgs/msg/TwistStamped"


def _stamp(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def _strip(frame: str) -> str:
    return frame.lstrip("/")


def read_rosbag_robot(bag: str | os.PathLike, *, pose_topic: str, parent: str | None = None,
                      child: str | None = None, twist_topic: str | None = None,
                      smooth_s: float = DEFAULT_SMOOTH_S) -> tuple[RobotStream, str]:
    """The robot stream of a bag (see the module).

    Returns:
        the stream and a sentence on where the twist came from.

    Raises:
        ValueError: ``rosbags`` is not installed, the bag cannot be read, a topic is missing or of
            another type (the message lists the bag's topics), /tf without --parent/--child or
            without that transform, fewer than 2 poses, or stamps that repeat.
    """
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ValueError("reading ROS bags needs the rosbags package: pip install 'graphpose[ros]'") from None
    path = Path(bag)
    if not path.exists():
        raise ValueError(f"{path}: bag not found")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise ValueError(f"{path}: not a readable ROS 1 or ROS 2 bag ({exc})") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"

        def connections(topic: str, types: tuple[str, ...], option: str):
            if topic not in topics:
                raise ValueError(f"{path}: no topic {topic} ({option}); its topics: {listing}")
            if topics[topic] not in types:
                raise ValueError(f"{path}: {topic} holds {topics[topic]}, expected {' or '.join(types)} ({option})")
            return [c for c in reader.connections if c.topic == topic]

        pose_connections = connections(pose_topic, (POSE, TF), "--pose-topic")
        samples: list[tuple[float, np.ndarray, np.ndarray]] = []
        if topics[pose_topic] == TF:
            if not parent or not child:
                raise ValueError(f"{path}: {pose_topic} holds transforms: give --parent (the robot base frame) and "
                                 "--child (the stylus frame)")
            frames: set[tuple[str, str]] = set()
            for connection, _, raw in reader.messages(connections=pose_connections):
                for tf in cast("TFMessage", reader.deserialize(raw, connection.msgtype)).transforms:
                    pair = (_strip(tf.header.frame_id), _strip(tf.child_frame_id))
                    frames.add(pair)
                    if pair == (_strip(parent), _strip(child)):
                        tr, ro = tf.transform.translation, tf.transform.rotation
                        samples.append((_stamp(tf.header), np.array([tr.x, tr.y, tr.z]),
                                        np.array([ro.w, ro.x, ro.y, ro.z])))
            if not samples:
                found = ", ".join(f"{a} -> {b}" for a, b in sorted(frames)) or "none"
                raise ValueError(f"{path}: no transform {parent} -> {child} on {pose_topic}; it holds {found}")
        else:
            for connection, _, raw in reader.messages(connections=pose_connections):
                msg = cast("PoseStamped", reader.deserialize(raw, connection.msgtype))
                p, o = msg.pose.position, msg.pose.orientation
                samples.append((_stamp(msg.header), np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z])))
        twists: list[tuple[float, np.ndarray]] = []
        if twist_topic is not None:
            for connection, _, raw in reader.messages(connections=connections(twist_topic, (TWIST,), "--twist-topic")):
                msg = cast("TwistStamped", reader.deserialize(raw, connection.msgtype))
                lin, ang = msg.twist.linear, msg.twist.angular
                twists.append((_stamp(msg.header), np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z])))
    finally:
        reader.close()
    if len(samples) < 2:
        raise ValueError(f"{path}: {len(samples)} pose(s) on {pose_topic}; a trajectory needs at least 2")
    samples.sort(key=lambda s: s[0])
    t = np.array([s[0] for s in samples])
    repeated = np.flatnonzero(np.diff(t) <= 0)
    if len(repeated):
        raise ValueError(f"{path}: {pose_topic}: {len(repeated)} poses repeat the header stamp of the one before "
                         f"(first at {t[repeated[0]]:.9f} s): expected one pose per stamp")
    position = np.stack([s[1] for s in samples])
    q = np.stack([s[2] for s in samples])
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm - 1.0) > 1e-2):
        k = int(np.argmax(np.abs(norm - 1.0)))
        raise ValueError(f"{path}: {pose_topic}: the orientation at {t[k]:.6f} s has norm {norm[k]:.4g}, expected a "
                         "unit quaternion")
    rotation = rotation_from_quaternion(q / norm[:, None])
    if twist_topic is not None:
        if not twists:
            raise ValueError(f"{path}: no message on {twist_topic}")
        twists.sort(key=lambda s: s[0])
        tw_t = np.array([s[0] for s in twists])
        values = np.stack([s[1] for s in twists])
        if tw_t[0] > t[0] + 1e-6 or tw_t[-1] < t[-1] - 1e-6:
            raise ValueError(f"{path}: {twist_topic} spans {tw_t[0]:.3f} to {tw_t[-1]:.3f} s, the poses {t[0]:.3f} to "
                             f"{t[-1]:.3f} s: expected the twist over all of the poses")
        twist = np.column_stack([np.interp(t, tw_t, values[:, i]) for i in range(6)])
        return RobotStream(t, position, rotation, twist[:, :3], twist[:, 3:]), \
            f"the twist of {twist_topic}, at the poses' stamps"
    v, w, how = twist_from_poses(t, position, rotation, smooth_s)
    return RobotStream(t, position, rotation, v, w), f"the twist differentiated from the poses: {how}"
