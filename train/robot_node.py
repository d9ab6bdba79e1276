"""The ground-truth robot simulator as a ROS 2 node: what `train/ros_node.py` drives when there is no Limo.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python -m train.robot_node --ros-args -p robot:=default \\
        [-p rate:=100.0] [-p pose_topic:=/vrpn_client_node/limo/pose] [-p pose_type:=PoseStamped] \\
        [-p cmd_topic:=/cmd_vel] [-p scan_topic:=/scan] [-p map:=paper] [-p seed:=0] \\
        [-p start_x:=-0.2 -p start_y:=-0.5 -p start_heading:=0.0] [-p log:=runs/robot-log.jsonl]

It runs in real time (wall-clock, no /clock): a timer at `rate` Hz moves the robot by the time since
the last tick under the command it holds, the previous command still driving for the motor's dead
time after a new one arrives (`robot_sim.robot_step`), and publishes the tracked pose (the true pose
plus the tracker's noise) as a `PoseStamped` (an OptiTrack/VRPN bridge) or an `Odometry` (with the
odometry's speed). Each `Twist` on `cmd_topic` is a new command: linear.x the speed in m/s, angular.z
the steering angle in rad. With `scan_topic` it also publishes a 360-beam `LaserScan` of the map's
lines at a tenth of the rate. `robot` is a name (`default`, `shifted`) or a robot file (docs/robot.md).
The robot starts at rest at the map's start, its noise drawn from `seed`, unless start_x, start_y
and start_heading are given. `log` writes one JSON line per tick (the true pose) and one per command
received (its arrival time): what a test judges the drive and its holds by.

Unless the environment says otherwise it keeps ROS traffic on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and ROS_LOCALHOST_ONLY=1 for older distributions): it is
a simulation. Ctrl-C or SIGTERM ends it.
"""

import json
import math
import os
import time

import numpy as np

from envs.dynamics_pipeline import robot_sim
from envs.limo.arena import resolve_arena
from train.ros_common import LOCALHOST_ENV, RosStartError, exit_on_help, quaternion_of, run_node
from vtsrl.controller import LIDAR_MAX_RANGE, virtual_scan

DEFAULTS = {
    "robot": "default",
    "rate": 100.0,
    "pose_topic": "/vrpn_client_node/limo/pose",
    "pose_type": "PoseStamped",
    "cmd_topic": "/cmd_vel",
    "scan_topic": "",
    "map": "paper",
    "seed": 0,
    "start_x": math.nan,
    "start_y": math.nan,
    "start_heading": math.nan,
    "log": "",
}
SCAN_BEAMS = 360


def start_pose(arena, seed: int, given) -> tuple:
    """(x, y, heading): the one given, or the map's start with its noise as `dynamics drive` draws it."""
    if all(math.isfinite(v) for v in given):
        return tuple(map(float, given))
    rng = np.random.default_rng(seed)
    noise = arena.start_noise
    x, y = np.asarray(arena.start, np.float64) + rng.uniform(-noise, noise, 2)
    return float(x), float(y), float(rng.uniform(-robot_sim.START_HEADING_NOISE, robot_sim.START_HEADING_NOISE))


class SimulatedRobot:
    """The robot's state in real time: commands arrive, ticks move it (no ROS here)."""

    def __init__(self, robot: robot_sim.RobotParams, start: tuple, now: float, seed: int):
        self.robot, self.rng = robot, np.random.default_rng(seed + 1)
        x, y, heading = start
        self.state = {
            k: np.array([v], np.float64) for k, v in dict(x=x, y=y, theta=heading, v=0.0, prev_cmd=0.0).items()
        }
        self.command, self.steering, self.previous, self.arrived, self.clock = 0.0, 0.0, 0.0, -math.inf, now

    def command_arrived(self, v: float, steering: float, now: float) -> None:
        self.advance(now)
        self.previous, self.command, self.steering, self.arrived = self.command, float(v), float(steering), now

    def advance(self, now: float) -> None:
        dt = now - self.clock
        if dt <= 0:
            return
        held = dict(self.state, prev_cmd=np.array([self.previous]))
        self.state = robot_sim.robot_step(
            held, dt, self.command, self.steering, self.robot, command_age=self.clock - self.arrived
        )
        self.clock = now

    def tracked(self) -> tuple:
        r, s = self.robot, self.state
        return (
            float(s["x"][0] + self.rng.normal(0, r.position_noise)),
            float(s["y"][0] + self.rng.normal(0, r.position_noise)),
            float(s["theta"][0] + self.rng.normal(0, r.heading_noise)),
            float(s["v"][0] + self.rng.normal(0, r.speed_noise)),
        )

    def true_pose(self) -> dict:
        return {k: float(self.state[k][0]) for k in ("x", "y", "theta", "v")}


class RobotNode:
    """The simulator's wiring: commands in, the tracked pose out at the tracker's rate."""

    def __init__(self, ros, node, p: dict):
        if p["pose_type"] not in ("PoseStamped", "Odometry"):
            raise RosStartError(f"pose_type:={p['pose_type']}; allowed: PoseStamped, Odometry")
        if not p["rate"] > 0:
            raise RosStartError(f"rate:={p['rate']}; allowed: a rate above 0 Hz")
        try:
            robot = robot_sim.load_robot(p["robot"])
            self.arena = resolve_arena(p["map"])
        except (OSError, ValueError) as error:
            raise RosStartError(str(error)) from None
        self.ros, self.node, self.done, self.ticks = ros, node, False, 0
        start = start_pose(self.arena, p["seed"], (p["start_x"], p["start_y"], p["start_heading"]))
        self.sim = SimulatedRobot(robot, start, time.monotonic(), p["seed"])
        self.log = open(p["log"], "w") if p["log"] else None
        self.odometry = p["pose_type"] == "Odometry"
        self.pose_pub = node.create_publisher(ros.Odometry if self.odometry else ros.PoseStamped, p["pose_topic"], 10)
        self.scan_pub = node.create_publisher(ros.LaserScan, p["scan_topic"], 10) if p["scan_topic"] else None
        node.create_subscription(ros.Twist, p["cmd_topic"], self.on_command, 10)
        node.create_timer(1.0 / p["rate"], self.tick)
        where = f"({start[0]:.3f}, {start[1]:.3f}, {start[2]:.3f})"
        node.get_logger().info(f"robot {p['robot']!r} at {where} on map {self.arena.name!r}")

    def on_command(self, msg):
        now = time.monotonic()
        self.sim.command_arrived(msg.linear.x, msg.angular.z, now)
        if self.log:
            self.log.write(json.dumps({"command": [msg.linear.x, msg.angular.z], "t": now}) + "\n")

    def pose_message(self, stamp):
        """The tracked pose as the tracker publishes it: PoseStamped, or Odometry with the speed."""
        x, y, heading, speed = self.sim.tracked()
        if self.odometry:
            msg = self.ros.Odometry()
            msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, "map", "base_link"
            pose = msg.pose.pose
            msg.twist.twist.linear.x = speed
        else:
            msg = self.ros.PoseStamped()
            msg.header.stamp, msg.header.frame_id = stamp, "map"
            pose = msg.pose
        pose.position.x, pose.position.y = x, y
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = quaternion_of(heading)
        return msg

    def tick(self):
        now = time.monotonic()
        self.sim.advance(now)
        stamp = self.node.get_clock().now().to_msg()
        self.pose_pub.publish(self.pose_message(stamp))
        if self.log:
            self.log.write(json.dumps({"pose": self.sim.true_pose(), "t": now}) + "\n")
        self.ticks += 1
        if self.scan_pub is not None and self.ticks % 10 == 1:
            self.scan_pub.publish(laser_scan(self.ros, stamp, self.arena, self.sim.true_pose()))

    def stop(self, reason: str) -> None:
        self.done = True

    def close(self) -> None:
        if self.log:
            self.log.close()


def main(argv=None) -> int:
    exit_on_help(argv, __doc__, DEFAULTS)
    for name, value in LOCALHOST_ENV.items():
        os.environ.setdefault(name, value)
    return run_node("vtsrl_robot", DEFAULTS, RobotNode, argv)


def laser_scan(ros, stamp, arena, pose: dict):
    """A 360-beam scan of the map's lines from the true pose, beam 0 along the heading."""

    points = virtual_scan(pose["x"], pose["y"], pose["theta"], arena.all_segments, rays=SCAN_BEAMS)
    msg = ros.LaserScan()
    msg.header.stamp, msg.header.frame_id = stamp, "base_link"
    msg.angle_min, msg.angle_increment = 0.0, 2.0 * math.pi / SCAN_BEAMS
    msg.angle_max = msg.angle_increment * (SCAN_BEAMS - 1)
    msg.range_min, msg.range_max = 0.0, LIDAR_MAX_RANGE
    ranges = np.hypot(points[:, 0] - pose["x"], points[:, 1] - pose["y"])
    msg.ranges = [float(r) if r < LIDAR_MAX_RANGE else math.inf for r in ranges]
    return msg


if __name__ == "__main__":
    raise SystemExit(main())
