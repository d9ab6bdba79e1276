"""A ROS 2 node that drives the Limo with an exported policy (`ros2 run`-free: plain Python).

    python -m train.ros_node --ros-args -p policy:=runs/<run>/policy.onnx -p goal_x:=1.2 -p goal_y:=1.2 \
        [-p pose_topic:=/vrpn_client_node/limo/pose] [-p pose_type:=PoseStamped|Odometry] \
        [-p cmd_topic:=/cmd_vel] [-p scan_topic:=/scan] [-p max_pose_age:=0.2] [-p record:=runs/drive-1] \
        [-p map:=paper|<map file>]

Everything that decides lives in `vtsrl.controller.Controller` (tested here without ROS): this file
only wires ROS to it. On each decision the node publishes (V, steering) as a Twist (linear.x the
speed in m/s, angular.z the steering angle in rad, the Limo's Ackermann convention and the one the
bag reader takes) and sets a one-shot timer for the action's duration D; when the timer fires it
decides again. It publishes a zero Twist and stops when the goal is reached, when the pose leaves
the map, and when the pose is stale. Without `scan_topic` the observation's lidar part is the
virtual scan of the known map: `map`, or the one the policy's metadata names. `record` starts
`ros2 bag record` of the pose and command topics into that folder, a bag `make dynamics DATA=...` /
`make finetune DATA=...` read as they are.

rclpy is not on the package registries: install ROS 2 (Humble or later) and run this with its
Python; nothing else in vtsrl imports this module.
"""

import subprocess

from envs.limo.arena import resolve_arena
from vtsrl.controller import Controller, scan_points, signed_speed, yaw_of
from vtsrl.onnx_policy import OnnxPolicy


def main(argv=None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import LaserScan

    class PolicyNode(Node):
        def __init__(self):
            super().__init__("vtsrl_policy")
            p = {
                name: self.declare_parameter(name, default).value
                for name, default in (
                    ("policy", ""),
                    ("goal_x", 0.0),
                    ("goal_y", 0.0),
                    ("pose_topic", "/vrpn_client_node/limo/pose"),
                    ("pose_type", "PoseStamped"),
                    ("cmd_topic", "/cmd_vel"),
                    ("scan_topic", ""),
                    ("max_pose_age", 0.2),
                    ("record", ""),
                    ("map", ""),
                )
            }
            if not p["policy"]:
                raise SystemExit("parameter policy:=<path to policy.onnx> is required")
            if p["pose_type"] not in ("PoseStamped", "Odometry"):
                raise SystemExit(f"pose_type:={p['pose_type']}; allowed: PoseStamped, Odometry")
            policy = OnnxPolicy(p["policy"])
            if policy.trained_maps and not p["map"]:
                raise SystemExit(
                    f"this policy was trained over {len(policy.trained_maps)} arenas: "
                    "name the one it drives, map:=<file>"
                )
            arena = resolve_arena(p["map"] or policy.map)
            if policy.map_sha256 and not policy.trained_maps and arena.content_hash() != policy.map_sha256:
                self.get_logger().warning(f"map {arena.name!r} is not the map {policy.map!r} the policy was trained on")
            self.controller = Controller(
                policy,
                goal=(p["goal_x"], p["goal_y"]),
                d_min=policy.d_min,
                d_max=policy.d_max,
                fixed_duration=policy.fixed_duration,
                max_pose_age=p["max_pose_age"],
                arena=arena,
            )
            self.publisher = self.create_publisher(Twist, p["cmd_topic"], 10)
            odometry = p["pose_type"] == "Odometry"
            self.create_subscription(Odometry if odometry else PoseStamped, p["pose_topic"], self.on_pose, 10)
            if p["scan_topic"]:
                self.create_subscription(LaserScan, p["scan_topic"], self.on_scan, 10)
            self.scan, self.last_pose, self.timer, self.done = None, None, None, False
            self.recorder = (
                subprocess.Popen(["ros2", "bag", "record", "-o", p["record"], p["pose_topic"], p["cmd_topic"]])
                if p["record"]
                else None
            )

        def now(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def on_pose(self, msg):
            pose = msg.pose.pose if hasattr(msg, "twist") else msg.pose
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            x, y, heading = pose.position.x, pose.position.y, yaw_of(pose.orientation)
            if hasattr(msg, "twist"):
                speed = msg.twist.twist.linear.x
            elif self.last_pose is not None and t > self.last_pose[0]:
                speed = signed_speed(self.last_pose[1:3], (x, y), heading, t - self.last_pose[0])
            else:
                speed = 0.0
            self.last_pose = (t, x, y)
            self.controller.on_pose(self.now(), x, y, heading, speed)
            if self.timer is None and not self.done:
                self.decide()  # the first pose starts the drive

        def on_scan(self, msg):
            self.scan = msg

        def decide(self):
            if self.timer is not None:
                self.timer.cancel()
                self.timer = None
            lidar = None
            if self.scan is not None and self.controller.pose is not None:
                _, x, y, heading, _ = self.controller.pose
                s = self.scan
                lidar = scan_points(x, y, heading, s.ranges, s.angle_min, s.angle_increment, s.range_max)
            decision = self.controller.decide(self.now(), lidar_points=lidar)
            command = Twist()
            if decision.stop:
                self.publisher.publish(command)  # zero: stand still
                self.get_logger().info(f"stopped: {decision.reason}")
                self.done = True
                return
            command.linear.x, command.angular.z = decision.v, decision.steering
            self.publisher.publish(command)
            self.timer = self.create_timer(decision.hold, self.decide)  # one shot: cancelled when it fires

    rclpy.init(args=argv)
    node = PolicyNode()
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    finally:
        node.publisher.publish(Twist())
        if node.recorder is not None:
            node.recorder.terminate()
            node.recorder.wait()
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
