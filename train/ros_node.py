"""A ROS 2 node that drives the Limo with an exported policy (plain Python, no `ros2 run`).

    python -m train.ros_node --ros-args -p policy:=runs/<run>/policy.onnx -p goal_x:=1.2 -p goal_y:=1.2 \\
        [-p pose_topic:=/vrpn_client_node/limo/pose] [-p pose_type:=PoseStamped|Odometry] \\
        [-p cmd_topic:=/cmd_vel] [-p scan_topic:=/scan] [-p max_pose_age:=0.2] [-p record:=runs/drive-2] \\
        [-p map:=paper|<map file>] [-p log:=runs/decisions.jsonl] [-p use_sim_time:=true] [-p line_guard:=0.05]

rclpy comes with the `ros` extra (`make venv ROS=1`: ROS 2 Jazzy's rclpy and message wheels from
the package registries); nothing else in vtsrl imports this module, and it loads NumPy and
onnxruntime but not JAX.

Everything that decides lives in `vtsrl.controller.Controller` (tested without ROS): this node wires
ROS to it. On each decision it publishes (V, steering) as a `Twist` (linear.x the speed in m/s,
angular.z the steering angle in rad, the Limo's Ackermann convention and the one the bag reader
takes) and sets a one-shot timer for the action's duration D; when the timer fires it decides again
from the latest pose. It publishes a zero `Twist` and stops, on the pose or the watchdog tick that
shows it (every 20 ms between poses), when the goal is reached, when the pose leaves the map, when a
pose is not finite, when the pose is older than `max_pose_age`, when the node's clock goes back (a
simulated clock restarted), and when no pose came within `startup_timeout` s of the start (naming
the message types found on the pose topic if they are not the one it takes). Ctrl-C or SIGTERM
stops it too: a zero `Twist` is the last thing it publishes.

Without `scan_topic` the observation's lidar part is the virtual scan of the known map: `map`, or
the one the policy's metadata names. `record` writes the pose and command topics as a new ROS 2 bag
in that folder (rosbags, no ros2 CLI), message by message: a bag `make finetune DATA=...` reads as
it is. `log` writes one JSON line per decision (the pose it used, when, the hold) and one for the
stop. A missing policy file, one of another layout, or a `record` folder that exists is one line at
start and exit status 2. `line_guard` (m, 0: off) is the controller's: a hold whose predicted arc
comes within it of a line is cut short and decided again (`vtsrl.controller.guarded_hold`).
"""

import json
import math
import time
from pathlib import Path

import numpy as np

from envs.limo.arena import resolve_arena
from train.ros_common import RosStartError, exit_on_help, run_node
from vtsrl.controller import Controller, line_guard_problem, scan_points, yaw_of
from vtsrl.onnx_policy import OnnxPolicy
from vtsrl.policy import PolicyFileError

DEFAULTS = {
    "policy": "",
    "goal_x": 0.0,
    "goal_y": 0.0,
    "pose_topic": "/vrpn_client_node/limo/pose",
    "pose_type": "PoseStamped",
    "cmd_topic": "/cmd_vel",
    "scan_topic": "",
    "max_pose_age": 0.2,
    "record": "",
    "map": "",
    "log": "",
    "startup_timeout": 10.0,
    "line_guard": 0.0,
}
POSE_TYPES = {"PoseStamped": "geometry_msgs/msg/PoseStamped", "Odometry": "nav_msgs/msg/Odometry"}
WATCHDOG_S = 0.02


def load(p: dict):
    """(policy, arena) for the node's parameters; RosStartError with the one line to print."""
    if not p["policy"]:
        raise RosStartError("parameter policy:=<path to policy.onnx> is required")
    if p["pose_type"] not in POSE_TYPES:
        raise RosStartError(f"pose_type:={p['pose_type']}; allowed: {', '.join(POSE_TYPES)}")
    out_of_range = line_guard_problem(p["line_guard"])  # checked before anything is read
    if out_of_range:
        raise RosStartError(f"line_guard:={p['line_guard']}{out_of_range}")
    if p["record"] and Path(p["record"]).exists():
        raise RosStartError(f"record:={p['record']} already exists: name a new folder (nothing was written)")
    if not Path(p["policy"]).is_file():
        raise RosStartError(f"policy:={p['policy']}: no such file (export one with `make export RUN=runs/<run>`)")
    try:
        policy = OnnxPolicy(p["policy"])
    except (PolicyFileError, OSError) as error:
        raise RosStartError(str(error)) from None
    problem = line_guard_problem(p["line_guard"], policy.fixed_duration)
    if problem:
        raise RosStartError(f"line_guard:={p['line_guard']}{problem}")
    if policy.trained_maps and not p["map"]:
        raise RosStartError(
            f"this policy was trained over {len(policy.trained_maps)} arenas: name the one it drives, map:=<file>"
        )
    try:
        arena = resolve_arena(p["map"] or policy.map)
    except (OSError, ValueError) as error:
        raise RosStartError(str(error)) from None
    return policy, arena


class PolicyNode:
    """The node's wiring: poses in, commands out, a one-shot timer per hold, a watchdog between poses."""

    def __init__(self, ros, node, p: dict):
        self.ros, self.node, self.p = ros, node, p
        policy, arena = load(p)
        if policy.map_sha256 and not policy.trained_maps and arena.content_hash() != policy.map_sha256:
            node.get_logger().warning(f"map {arena.name!r} is not the map {policy.map!r} the policy was trained on")
        self.controller = Controller(
            policy,
            goal=(p["goal_x"], p["goal_y"]),
            d_min=policy.d_min,
            d_max=policy.d_max,
            fixed_duration=policy.fixed_duration,
            max_pose_age=p["max_pose_age"],
            arena=arena,
            line_guard=p["line_guard"],
        )
        self.controller.act(np.zeros((1, policy.obs_size), np.float32))  # onnxruntime's first call is slow
        self.publisher = node.create_publisher(ros.Twist, p["cmd_topic"], 10)
        odometry = p["pose_type"] == "Odometry"
        node.create_subscription(ros.Odometry if odometry else ros.PoseStamped, p["pose_topic"], self.on_pose, 10)
        self.scan = None
        if p["scan_topic"]:
            node.create_subscription(ros.LaserScan, p["scan_topic"], lambda msg: setattr(self, "scan", msg), 10)
        self.recorder = self._recorder() if p["record"] else None
        self.log = open(p["log"], "w") if p["log"] else None
        self.hold_timer, self.done, self.reason = None, False, None
        # the wait for a first pose counts on the wall clock: a simulated clock may start anywhere
        self.started, self.last_now, self.pose_arrived, self.checked_types = (
            time.monotonic(),
            -math.inf,
            None,
            -math.inf,
        )
        node.create_timer(WATCHDOG_S, self.watchdog)

    def _recorder(self):
        from envs.dynamics_pipeline import bags

        pose_msg, command, pose_msgtype, cmd_msgtype = bags.message_builders(self.p["pose_type"])
        self._pose_msg, self._command_msg = pose_msg, command
        writer = bags.BagWriter(
            self.p["record"], "sqlite3", {self.p["pose_topic"]: pose_msgtype, self.p["cmd_topic"]: cmd_msgtype}
        )
        # the first pose starts the drive: its command must not wait for the serializers to be built
        writer.warm_up(self.p["pose_topic"], pose_msg(0, 0.0, 0.0, 0.0, 0.0))
        writer.warm_up(self.p["cmd_topic"], command(0, 0.0, 0.0))
        return writer

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _clock_went_back(self, now: float) -> bool:
        back = now < self.last_now - 1e-9
        if back:
            self.stop(f"the clock went back from {self.last_now:.3f} to {now:.3f} s")
        self.last_now = max(self.last_now, now)
        return back

    def on_pose(self, msg):
        now = self.now()
        if self.done or self._clock_went_back(now):
            return
        pose = msg.pose.pose if hasattr(msg, "twist") else msg.pose
        x, y, heading = pose.position.x, pose.position.y, yaw_of(pose.orientation)
        self.pose_arrived = time.perf_counter()
        self.controller.on_pose(now, x, y, heading)
        if self.recorder is not None and self.controller.fault is None:
            speed = msg.twist.twist.linear.x if hasattr(msg, "twist") else 0.0
            self.recorder.write(
                int(now * 1e9), self.p["pose_topic"], self._pose_msg(int(now * 1e9), x, y, heading, speed)
            )
        reason = self.controller.stop_reason(now)
        if reason is not None:
            self.stop(reason)
        elif self.hold_timer is None:
            self.decide()  # the first pose starts the drive

    def watchdog(self):
        now = self.now()
        if self.done or self._clock_went_back(now):
            return
        if self.controller.pose is None and self.controller.fault is None:
            if time.monotonic() - self.started > self.p["startup_timeout"]:
                self.stop(
                    f"no pose on {self.p['pose_topic']} within {self.p['startup_timeout']} s" + self._pose_topic_types()
                )
            elif time.monotonic() - self.checked_types > 1.0:
                self.checked_types = time.monotonic()
                found = self._pose_topic_types()
                if found:
                    self.node.get_logger().error(found.lstrip("; "))
            return
        reason = self.controller.stop_reason(now)
        if reason is not None:
            self.stop(reason)

    def _pose_topic_types(self) -> str:
        """What publishes on the pose topic with another type than the one taken ("" if nothing)."""
        wanted = POSE_TYPES[self.p["pose_type"]]
        others = {i.topic_type for i in self.node.get_publishers_info_by_topic(self.p["pose_topic"])} - {wanted}
        if not others:
            return ""
        taken = f"this node takes {wanted} (pose_type:={self.p['pose_type']})"
        return f"; the topic carries {', '.join(sorted(others))}, {taken}"

    def decide(self):
        if self.hold_timer is not None:
            self.hold_timer.cancel()
            self.node.destroy_timer(self.hold_timer)
            self.hold_timer = None
        if self.done:
            return
        lidar = None
        if self.scan is not None and self.controller.pose is not None:
            _, x, y, heading = self.controller.pose
            s = self.scan
            lidar = scan_points(x, y, heading, s.ranges, s.angle_min, s.angle_increment, s.range_max)
        now = self.now()
        decision = self.controller.decide(now, lidar_points=lidar)
        if decision.stop:
            self.stop(decision.reason)
            return
        self.publish(decision.v, decision.steering, now)
        self.hold_timer = self.node.create_timer(decision.hold, self.decide)
        if self.log:
            pose_age = time.perf_counter() - self.pose_arrived
            self.log.write(
                json.dumps(
                    {
                        "t": now,
                        "pose_t": self.controller.pose[0],
                        "pose_to_command_s": pose_age,
                        "hold": decision.hold,
                        "asked_hold": decision.asked_hold,
                        "v": decision.v,
                        "steering": decision.steering,
                    }
                )
                + "\n"
            )

    def publish(self, v: float, steering: float, now: float) -> None:
        command = self.ros.Twist()
        command.linear.x, command.angular.z = float(v), float(steering)
        self.publisher.publish(command)
        if self.recorder is not None:
            self.recorder.write(int(now * 1e9), self.p["cmd_topic"], self._command_msg(int(now * 1e9), v, steering))

    def stop(self, reason: str) -> None:
        """Stand still: a zero Twist, once; the node then ends."""
        if self.done:
            return
        self.done, self.reason = True, reason
        if self.hold_timer is not None:
            self.hold_timer.cancel()
        self.publish(0.0, 0.0, self.now())
        self.node.get_logger().info(f"stopped: {reason}")
        if self.log:
            self.log.write(json.dumps({"t": self.now(), "stop": reason}) + "\n")

    def close(self) -> None:
        self.stop("shut down")  # nothing if already stopped: the zero Twist was the last message
        if self.recorder is not None:
            self.recorder.close()
        if self.log:
            self.log.close()


def main(argv=None) -> int:
    exit_on_help(argv, __doc__, DEFAULTS)
    return run_node("vtsrl_policy", DEFAULTS, PolicyNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
