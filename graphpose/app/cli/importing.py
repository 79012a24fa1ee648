"""``graphpose import robot|rosbag``: a robot's own log or a ROS bag as a session's robot.csv."""

from __future__ import annotations

import argparse

from graphpose.io.robot_import import DEFAULT_SMOOTH_S, import_robot_log, write_robot_csv


def _smooth(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (value >= 0 and value < 10):
        raise argparse.ArgumentTypeError(f"expected a window in seconds (0 to 10), got {text!r}")
    return value


def _report(out: str, robot, how: str) -> None:
    span = robot.t[-1] - robot.t[0] if len(robot) > 1 else 0.0
    print(f"wrote {out}: {len(robot)} samples, {span:.2f} s; {how}")


def _run_robot(args: argparse.Namespace) -> int:
    robot, how = import_robot_log(args.log, time=args.time, position=args.position, quaternion=args.quaternion,
                                  velocity=args.velocity, angular_velocity=args.angular_velocity, smooth_s=args.smooth)
    write_robot_csv(args.out, robot)
    _report(args.out, robot, how)
    return 0


def _run_rosbag(args: argparse.Namespace) -> int:
    from graphpose.io.robot_rosbag import read_rosbag_robot  # the optional rosbags library: loaded when used

    robot, how = read_rosbag_robot(args.bag, pose_topic=args.pose_topic, parent=args.parent, child=args.child,
                                   twist_topic=args.twist_topic, smooth_s=args.smooth)
    write_robot_csv(args.out, robot)
    _report(args.out, robot, how)
    return 0


def register(commands) -> None:
    parser = commands.add_parser("import", help="convert a robot log or a ROS bag to a session's robot.csv",
                                 description="Convert a robot's recording to robot.csv (README, 'Recorded sessions').")
    kinds = parser.add_subparsers(dest="kind", metavar="KIND", required=True)
    smooth_help = (f"differentiation window, s (default {DEFAULT_SMOOTH_S:g}): the twist is the slope of local "
                   "quadratic fits over it; 0: central differences")
    robot = kinds.add_parser(
        "robot", help="a CSV log of stylus poses (and optionally velocities)",
        description=("Read a CSV log (comma, semicolon, tab or space separated, one header line) of the stylus pose in "
                     "the robot base frame and write robot.csv. Without velocity columns the twist (linear velocity of "
                     "the stylus point, angular velocity, both in the base frame) is differentiated from the poses; "
                     "the summary line says how."),
        epilog=("example: graphpose import robot log.csv --out session/robot.csv --time stamp:ns "
                "--position x,y,z:mm --quaternion qx,qy,qz,qw:xyzw"))
    robot.add_argument("log", metavar="LOG.csv")
    robot.add_argument("--out", required=True, metavar="robot.csv")
    robot.add_argument("--time", required=True, metavar="COL[:s|ms|us|ns]", help="the time column and its unit")
    robot.add_argument("--position", required=True, metavar="X,Y,Z[:m|mm]", help="the stylus point's columns")
    robot.add_argument("--quaternion", required=True, metavar="A,B,C,D[:wxyz|xyzw]",
                       help="the orientation's columns, in the order the suffix names (default wxyz)")
    robot.add_argument("--velocity", metavar="VX,VY,VZ[:m/s|mm/s]", help="logged linear velocity, base frame")
    robot.add_argument("--angular-velocity", metavar="WX,WY,WZ[:rad/s|deg/s]",
                       help="logged angular velocity, base frame")
    robot.add_argument("--smooth", type=_smooth, default=DEFAULT_SMOOTH_S, metavar="S", help=smooth_help)
    robot.set_defaults(handler=_run_robot)

    bag = kinds.add_parser(
        "rosbag", help="a ROS 1 (.bag) or ROS 2 bag of stylus poses",
        description=("Read the stylus poses of a ROS 1 or ROS 2 bag (needs the 'ros' extra: pip install "
                     "graphpose[ros]) and write robot.csv. The pose topic holds geometry_msgs/PoseStamped, or "
                     "tf2_msgs/TFMessage (/tf) with --parent and --child frames; times are the header stamps, not "
                     "the receive times. The twist comes from --twist-topic (geometry_msgs/TwistStamped, base frame) "
                     "or is differentiated from the poses."),
        epilog="example: graphpose import rosbag run1.bag --pose-topic /stylus/pose --out session/robot.csv")
    bag.add_argument("bag", metavar="BAG", help="a ROS 1 .bag file or a ROS 2 bag folder")
    bag.add_argument("--out", required=True, metavar="robot.csv")
    bag.add_argument("--pose-topic", required=True, metavar="TOPIC")
    bag.add_argument("--parent", metavar="FRAME", help="/tf: the robot base frame")
    bag.add_argument("--child", metavar="FRAME", help="/tf: the stylus frame")
    bag.add_argument("--twist-topic", metavar="TOPIC", help="geometry_msgs/TwistStamped of the stylus, base frame")
    bag.add_argument("--smooth", type=_smooth, default=DEFAULT_SMOOTH_S, metavar="S", help=smooth_help)
    bag.set_defaults(handler=_run_rosbag)
