"""The ROS 2 nodes for real, over DDS on this machine: the policy node against a tracker played by
the test (its faults, each a test) and against the robot node (the closed loop, marked slow).

rclpy comes with the `ros` extra (make venv ROS=1); CI installs it, and there a missing rclpy fails
these tests instead of skipping them. Every process here runs with ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST, ROS_LOCALHOST_ONLY=1 and a ROS_DOMAIN_ID of this test session's own."""

import importlib.util
import json
import math
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("rclpy") is None:
    if os.environ.get("CI"):
        raise RuntimeError("rclpy is not installed, and CI runs the ROS tests: make venv ROS=1")
    pytest.skip("rclpy is not installed (make venv ROS=1)", allow_module_level=True)

from experiments.robot import ros_loop  # noqa: E402
from train.ros_common import LOCALHOST_ENV  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "experiments" / "robot" / "results" / "policies" / "moseac-s0.onnx"
DOMAIN = random.Random(os.getpid() * 7919 + int(time.time())).randint(1, 100)
POSE_TOPIC, CMD_TOPIC = "/vrpn_client_node/limo/pose", "/cmd_vel"
START = (-0.2, -0.5, 0.0)


@pytest.fixture(scope="module")
def ros():
    """rclpy in this process, in the session's domain, traffic on this machine."""
    os.environ.update({**LOCALHOST_ENV, "ROS_DOMAIN_ID": str(DOMAIN)})
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("vtsrl_test_tracker", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield {"node": node, "executor": executor, "PoseStamped": PoseStamped, "Twist": Twist, "Clock": Clock}
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


class Tracker:
    """The test as the motion tracker: poses on the pose topic; the commands the node sends, with
    their arrival times."""

    def __init__(self, ros, pose_type=None, clock=False):
        self.ros, self.node = ros, ros["node"]
        self.pose_pub = self.node.create_publisher(pose_type or ros["PoseStamped"], POSE_TOPIC, 10)
        self.clock_pub = self.node.create_publisher(ros["Clock"], "/clock", 10) if clock else None
        self.commands = []
        self.sub = self.node.create_subscription(ros["Twist"], CMD_TOPIC, self._command, 10)

    def _command(self, msg):
        self.commands.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def pose(self, x, y, heading=0.0):
        msg = self.ros["PoseStamped"]()
        msg.header.frame_id = "map"
        msg.pose.position.x, msg.pose.position.y = float(x), float(y)
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(heading / 2), math.cos(heading / 2)
        self.pose_pub.publish(msg)

    def clock(self, seconds: float):
        msg = self.ros["Clock"]()
        msg.clock.sec, msg.clock.nanosec = int(seconds), int(round((seconds % 1) * 1e9))
        self.clock_pub.publish(msg)

    def spin(self, seconds: float, every=None):
        """Spin for `seconds`, calling `every()` at 100 Hz."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if every is not None:
                every()
            self.ros["executor"].spin_once(timeout_sec=0.01)

    def until(self, condition, timeout: float, every=None) -> float:
        start = time.monotonic()
        while not condition():
            assert time.monotonic() - start < timeout, "timed out"
            self.spin(0.01, every)
        return time.monotonic()

    def moving(self):
        return [c for c in self.commands if (c[1], c[2]) != (0.0, 0.0)]

    def close(self):
        self.node.destroy_publisher(self.pose_pub)
        if self.clock_pub is not None:
            self.node.destroy_publisher(self.clock_pub)
        self.node.destroy_subscription(self.sub)


def start_policy_node(tmp_path, policy=POLICY, **parameters):
    log = tmp_path / "decisions.jsonl"
    params = {"policy": policy, "goal_x": 1.2, "goal_y": 1.2, "log": log, "max_pose_age": 0.2, **parameters}
    process = subprocess.Popen(ros_loop.node_command("train.ros_node", **params), env=ros_loop.ros_env(DOMAIN),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    return process, log


def stop_logged(log: Path) -> str:
    lines = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    return next(line["stop"] for line in lines if "stop" in line)


def _drive_until_moving(ros, tmp_path, **parameters):
    tracker = Tracker(ros, clock=parameters.get("use_sim_time") == "true")
    process, log = start_policy_node(tmp_path, **parameters)
    tracker.until(lambda: tracker.moving(), 30.0, every=lambda: tracker.pose(*START))
    return tracker, process, log


def test_the_pose_stream_stopping_stops_the_robot_within_max_pose_age(ros, tmp_path):
    tracker, process, log = _drive_until_moving(ros, tmp_path)
    last_pose = time.monotonic()
    tracker.until(lambda: tracker.commands[-1][1:] == (0.0, 0.0), 5.0)
    # max_pose_age, then a watchdog tick and the delivery, with room for a loaded machine
    assert tracker.commands[-1][0] - last_pose < 0.2 + 0.15
    assert process.wait(10) == 0 and stop_logged(log).startswith("stale pose")
    tracker.close()


@pytest.mark.parametrize("pose, reason", [((2.0, 0.0), "left the map"), ((math.nan, -0.5), "pose not finite")])
def test_a_pose_off_the_map_or_not_finite_stops_the_robot_on_that_pose(ros, tmp_path, pose, reason):
    tracker, process, log = _drive_until_moving(ros, tmp_path)
    tracker.pose(*pose)
    sent = time.monotonic()
    tracker.until(lambda: tracker.commands[-1][1:] == (0.0, 0.0), 5.0, every=lambda: None)
    assert tracker.commands[-1][0] - sent < 0.15  # on that pose, not a watchdog's max_pose_age later
    assert process.wait(10) == 0 and stop_logged(log).startswith(reason)
    tracker.close()


def test_a_pose_message_of_another_type_is_named_and_the_robot_never_moves(ros, tmp_path):
    tracker = Tracker(ros, pose_type=ros["Twist"])
    process, log = start_policy_node(tmp_path, startup_timeout=3.0)
    tracker.spin(5.0, every=lambda: tracker.pose_pub.publish(ros["Twist"]()))
    assert process.wait(10) == 0
    assert not tracker.moving()
    assert "geometry_msgs/msg/Twist" in stop_logged(log) and "no pose" in stop_logged(log)
    tracker.close()


@pytest.mark.parametrize("fault", ["missing", "not an onnx file", "record exists", "line guard out of range"])
def test_a_bad_start_is_one_clear_line_and_no_traceback(tmp_path, fault):
    policy = tmp_path / "policy.onnx"
    parameters = {}
    if fault == "not an onnx file":
        policy.write_text("not a model")
    elif fault == "record exists":
        policy = POLICY
        (tmp_path / "bag").mkdir()
        parameters["record"] = tmp_path / "bag"
    elif fault == "line guard out of range":
        policy, parameters["line_guard"] = POLICY, 0.5
    process, _ = start_policy_node(tmp_path, policy=policy, **parameters)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 2
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert {"missing": "no such file", "not an onnx file": "not a readable ONNX policy",
            "record exists": "already exists",
            "line guard out of range": "line_guard:=0.5; allowed: [0, 0.3]"}[fault] in lines[0]  # fmt: skip


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_hold_leaves_a_zero_twist_as_the_last_message(ros, tmp_path, sig):
    tracker, process, log = _drive_until_moving(ros, tmp_path)
    process.send_signal(sig)
    tracker.spin(1.0, every=lambda: tracker.pose(*START))
    assert process.wait(10) == 0
    tracker.spin(0.3)
    assert tracker.commands[-1][1:] == (0.0, 0.0) and stop_logged(log) == f"signal {sig.name}"
    tracker.close()


def test_simulated_time_that_jumps_back_stops_the_robot(ros, tmp_path):
    now = [100.0]

    def tick():
        now[0] += 0.01
        tracker.clock(now[0])
        tracker.pose(*START)

    tracker = Tracker(ros, clock=True)
    process, log = start_policy_node(tmp_path, use_sim_time="true")
    tracker.until(lambda: tracker.moving(), 30.0, every=tick)
    now[0] -= 5.0
    tracker.until(lambda: tracker.commands[-1][1:] == (0.0, 0.0), 5.0, every=tick)
    assert process.wait(10) == 0 and stop_logged(log).startswith("the clock went back")
    tracker.close()


def test_the_processes_started_keep_ros_traffic_on_this_machine(ros, tmp_path):
    tracker = Tracker(ros)
    process, log = start_policy_node(tmp_path)
    environment = ros_loop._environment(process.pid)
    process.send_signal(signal.SIGTERM)
    process.wait(10)
    tracker.close()
    assert environment["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and environment["ROS_LOCALHOST_ONLY"] == "1"
    assert environment["ROS_DOMAIN_ID"] == str(DOMAIN)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"  # and this process's own


@pytest.mark.slow
def test_the_closed_loop_over_dds_ends_as_the_simulated_drive_does_and_holds_each_command(tmp_path):
    """The policy node and the robot node, each a process, to each of the 8 goals from the same
    starts as `dynamics drive`'s loop (policy_drives.drive_one): the same verdicts within the noise
    of timing, each command held for its D to within the tolerance measured here, and the drives'
    bag read by `make finetune` as it is."""
    from envs.dynamics_pipeline import policy_drives, robot_sim
    from envs.dynamics_pipeline.bags import read_bag
    from envs.limo import map_data
    from train import dynamics
    from vtsrl.onnx_policy import OnnxPolicy

    bag = tmp_path / "drives"
    result = ros_loop.run(str(POLICY), "default", tasks_per_goal=1, seed=5, out=bag)
    begin = ros_loop.starts(map_data.PAPER, 8, 5)
    policy, rng = OnnxPolicy(POLICY), np.random.default_rng(5)
    simulated = [policy_drives.drive_one(policy, g, rng, robot_sim.DEFAULT_ROBOT, start=s)
                 for g, s in zip(map_data.PAPER.goals, begin)]  # fmt: skip
    over_dds = result["drives"]
    assert [d.reason for d in simulated] == ["goal reached"] * 8
    assert sum(d.clean for d in over_dds) >= sum(d.clean for d in simulated) - 1
    assert sum(d.reason == "goal reached" for d in over_dds) >= 7
    for d, s in zip(over_dds, simulated):
        assert abs(d.decisions - s.decisions) <= 2
    # measured (docs/on-the-robot.md): hold error median 4 ms, worst 10 ms, latency median 10 ms, both cores busy;
    # the bounds leave room for the other test worker beside it
    assert result["hold_error_median_s"] < 0.020 and result["hold_error_worst_s"] < 0.100
    assert result["latency_median_s"] < 0.050
    for environment in result["environments"]:
        for process in environment.values():
            assert process["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and process["ROS_LOCALHOST_ONLY"] == "1"
    rows = read_bag(bag)
    assert len(rows) == sum(d.decisions for d in over_dds)
    tuned = tmp_path / "model.msgpack"
    init = str(dynamics.BUNDLED_TRANSFORMER)
    flags = ["--init", init, "--data", str(bag), "--out", str(tuned), "--max-epochs-per-stage", "1"]
    assert dynamics.main(["fine-tune", *flags]) == 0
    assert tuned.exists()
