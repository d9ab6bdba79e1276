"""ROS bags in and out: a recorded drive as a `Recording` and as the dynamics model's rows, with
`rosbags` (pure Python, no ROS install). Reads ROS 2 bags (a folder with sqlite3 or mcap storage)
and ROS 1 `.bag` files.

What a drive holds: the robot's pose on `pose_topic` (`geometry_msgs/PoseStamped`, as an
OptiTrack/VRPN bridge publishes it, or `nav_msgs/Odometry`) at the tracker's rate, and the
commands on `cmd_topic` (`geometry_msgs/Twist` or `TwistStamped`: linear.x the target speed,
angular.z the steering, the paper's YawSpeed; or `ackermann_msgs/AckermannDriveStamped` /
`AckermannDrive`: speed and steering_angle). `envs.dynamics_pipeline.recording.rows` makes the rows:
each command held until the next is one row, its speed the mean speed of the interval before,
measured from the poses (the heading change summed through the poses between commands, so a bag
needs its poses at the tracker's rate, not only at the commands).

A bag missing a topic, carrying another message type on it, with stamps that go backwards, or
without a pose near a command's start or end, is refused with a DataError naming the topic and
what was found.
"""

import math
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from envs.dynamics_pipeline import recording
from envs.dynamics_pipeline.dynamics_data import DataError, DynamicsData
from envs.dynamics_pipeline.recording import MAX_COMMAND_GAP_S, MAX_POSE_AGE_S, Recording
from vtsrl.controller import yaw_of

DEFAULT_POSE_TOPIC = "/vrpn_client_node/limo/pose"
DEFAULT_CMD_TOPIC = "/cmd_vel"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")
CMD_TYPES = (
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "ackermann_msgs/msg/AckermannDriveStamped",
    "ackermann_msgs/msg/AckermannDrive",
)
# ackermann_msgs is not in rosbags' bundled stores; its two messages, as ROS defines them
ACKERMANN_DEFINITIONS = {
    "ackermann_msgs/msg/AckermannDrive": "float32 steering_angle\nfloat32 steering_angle_velocity\n"
    "float32 speed\nfloat32 acceleration\nfloat32 jerk\n",
    "ackermann_msgs/msg/AckermannDriveStamped": "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n",
}


def _typestore():
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in ACKERMANN_DEFINITIONS.items():
        store.register(get_types_from_msg(text, name))
    return store


def _stamp(msg, bag_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is not None:
        return header.stamp.sec + header.stamp.nanosec * 1e-9
    return bag_ns * 1e-9  # a plain Twist has no header: the time it was recorded


def _messages(path: Path, pose_topic: str, cmd_topic: str):
    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except Exception as error:  # rosbags' own errors for a file that is not a bag
        raise DataError(f"{path}: not a readable ROS bag ({type(error).__name__}: {error})") from error
    try:
        found = {c.topic: c.msgtype for c in reader.connections}
        for topic, allowed, what in ((pose_topic, POSE_TYPES, "pose"), (cmd_topic, CMD_TYPES, "command")):
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(found.items())) or "none"
            if topic not in found:
                raise DataError(f"{path}: no {what} topic {topic}; the bag has: {listing}")
            if found[topic] not in allowed:
                raise DataError(
                    f"{path}: topic {topic} carries {found[topic]}; a {what} topic takes {' or '.join(allowed)}"
                )
        poses, cmds = [], []
        wanted = [c for c in reader.connections if c.topic in (pose_topic, cmd_topic)]
        for connection, bag_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, connection.msgtype)
            t = _stamp(msg, bag_ns)
            if connection.topic == pose_topic:
                pose = msg.pose.pose if connection.msgtype.endswith("Odometry") else msg.pose
                speed = msg.twist.twist.linear.x if connection.msgtype.endswith("Odometry") else math.nan
                poses.append((t, pose.position.x, pose.position.y, yaw_of(pose.orientation), speed))
            elif connection.msgtype.startswith("ackermann_msgs"):
                drive = msg.drive if connection.msgtype.endswith("Stamped") else msg
                cmds.append((t, drive.speed, drive.steering_angle))
            else:
                twist = msg.twist if connection.msgtype.endswith("Stamped") else msg
                cmds.append((t, twist.linear.x, twist.angular.z))
    finally:
        reader.close()
    return np.asarray(poses, np.float64).reshape(-1, 5), np.asarray(cmds, np.float64).reshape(-1, 3)


def _check_sorted(times: np.ndarray, topic: str, path: Path):
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise DataError(
            f"{path}: topic {topic}: message {i} is stamped {times[i]:.6f} s, before message {i - 1} "
            f"({times[i - 1]:.6f} s); stamps must not go backwards"
        )


def read_recording(path, pose_topic: str = DEFAULT_POSE_TOPIC, cmd_topic: str = DEFAULT_CMD_TOPIC) -> Recording:
    """The poses and commands of a bag, checked: DataError naming the topic and what was found."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path} does not exist")
    poses, cmds = _messages(path, pose_topic, cmd_topic)
    for times, topic in ((poses[:, 0], pose_topic), (cmds[:, 0], cmd_topic)):
        if times.size < 2:
            raise DataError(f"{path}: topic {topic} has {times.size} message(s); a drive needs more")
        _check_sorted(times, topic, path)
    return Recording(poses, cmds)


def read_bag(
    path,
    pose_topic: str = DEFAULT_POSE_TOPIC,
    cmd_topic: str = DEFAULT_CMD_TOPIC,
    max_pose_age: float = MAX_POSE_AGE_S,
    max_command_gap: float = MAX_COMMAND_GAP_S,
) -> DynamicsData:
    """The rows of a recorded drive (see the module docstring); DataError naming what is wrong."""
    drive = read_recording(path, pose_topic, cmd_topic)
    return recording.rows(drive, max_pose_age, max_command_gap, str(path), pose_topic, cmd_topic)


COMMAND_TYPES = {
    "Twist": "geometry_msgs/msg/Twist",
    "AckermannDriveStamped": "ackermann_msgs/msg/AckermannDriveStamped",
}


def message_builders(pose_type: str = "PoseStamped", cmd_type: str = "Twist"):
    """(pose(ns, x, y, yaw, speed), command(ns, v, steering), pose msgtype, command msgtype): the
    messages a recorder writes, PoseStamped as an OptiTrack/VRPN bridge publishes it or Odometry
    with its speed; the command as a Twist or an AckermannDriveStamped."""
    if pose_type not in ("PoseStamped", "Odometry"):
        raise ValueError(f"pose_type={pose_type!r}; allowed: PoseStamped, Odometry")
    if cmd_type not in COMMAND_TYPES:
        raise ValueError(f"cmd_type={cmd_type!r}; allowed: {', '.join(COMMAND_TYPES)}")
    types = _typestore().types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Point, Quaternion = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    Pose, Vector3, Twist = (
        types["geometry_msgs/msg/Pose"],
        types["geometry_msgs/msg/Vector3"],
        types["geometry_msgs/msg/Twist"],
    )

    def header(ns):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="map")

    def twist(v, steering):
        return Twist(linear=Vector3(x=float(v), y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=float(steering)))

    def pose_msg(ns, x, y, yaw, speed):
        pose = Pose(position=Point(x=float(x), y=float(y), z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))  # fmt: skip
        if pose_type == "PoseStamped":
            return types["geometry_msgs/msg/PoseStamped"](header=header(ns), pose=pose)
        covariance = np.zeros(36, np.float64)
        return types["nav_msgs/msg/Odometry"](
            header=header(ns), child_frame_id="base_link",
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist(speed, 0.0), covariance=covariance),
        )  # fmt: skip

    def command(ns, v, steering):
        if cmd_type == "Twist":
            return twist(v, steering)
        drive = types["ackermann_msgs/msg/AckermannDrive"](steering_angle=float(steering), steering_angle_velocity=0.0,
                                                            speed=float(v), acceleration=0.0, jerk=0.0)  # fmt: skip
        return types["ackermann_msgs/msg/AckermannDriveStamped"](header=header(ns), drive=drive)

    msgtype = "geometry_msgs/msg/PoseStamped" if pose_type == "PoseStamped" else "nav_msgs/msg/Odometry"
    return pose_msg, command, msgtype, COMMAND_TYPES[cmd_type]


def write_recording(
    path,
    drive: Recording,
    storage: str = "sqlite3",
    pose_topic: str = DEFAULT_POSE_TOPIC,
    cmd_topic: str = DEFAULT_CMD_TOPIC,
    pose_type: str = "PoseStamped",
    cmd_type: str = "Twist",
) -> None:
    """A recording as a new bag: ROS 2 (`storage` "sqlite3" or "mcap", `path` a folder) or ROS 1
    (`storage` "ros1", `path` a .bag), what a user's recorder writes; at a tie in time the pose
    comes first, as a tracker's callback would."""
    pose_msg, command, pose_msgtype, cmd_msgtype = message_builders(pose_type, cmd_type)
    stamp = lambda t: int(round(t * 1e9))  # noqa: E731
    speed = np.nan_to_num(drive.poses[:, 4])
    messages = [(stamp(p[0]), 0, pose_topic, pose_msg(stamp(p[0]), p[1], p[2], p[3], v))
                for p, v in zip(drive.poses, speed)]  # fmt: skip
    messages += [(stamp(c[0]), 1, cmd_topic, command(stamp(c[0]), c[1], c[2])) for c in drive.commands]
    messages.sort(key=lambda m: m[:2])
    write_messages(
        path, storage, {pose_topic: pose_msgtype, cmd_topic: cmd_msgtype}, [(m[0], m[2], m[3]) for m in messages]
    )


class BagWriter:
    """A new bag written message by message, as a recorder on the robot writes it: `topics`
    {topic: msgtype}; `storage` "sqlite3" or "mcap" (a ROS 2 bag folder) or "ros1" (a .bag file).
    Use as a context manager, or call close(): the bag is complete once closed."""

    def __init__(self, path, storage: str, topics: dict):
        if storage not in ("sqlite3", "mcap", "ros1"):
            raise ValueError(f"storage={storage!r}; allowed: sqlite3, mcap, ros1")
        self.store, self.topics, path = _typestore(), dict(topics), Path(path)
        if storage == "ros1":
            from rosbags.rosbag1 import Writer

            self.writer, self.serialize = Writer(path), self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
            self.writer, self.serialize = Writer(path, version=9, storage_plugin=plugin), self.store.serialize_cdr
        self.writer.open()
        self.connections = {
            topic: self.writer.add_connection(topic, msgtype, typestore=self.store) for topic, msgtype in topics.items()
        }

    def write(self, stamp_ns: int, topic: str, msg) -> None:
        self.writer.write(self.connections[topic], stamp_ns, self.serialize(msg, self.topics[topic]))

    def warm_up(self, topic: str, msg) -> None:
        """Serialize `msg` without writing it: rosbags builds a type's serializer on first use, which
        would otherwise delay the first message of a live recording by tens of milliseconds."""
        self.serialize(msg, self.topics[topic])

    def close(self) -> None:
        self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_messages(path, storage: str, topics: dict, messages: list) -> None:
    """Messages [(stamp ns, topic, message)] into a new bag (see BagWriter)."""
    with BagWriter(path, storage, topics) as writer:
        for stamp, topic, msg in messages:
            writer.write(stamp, topic, msg)
