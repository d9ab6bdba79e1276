"""Step 4 of the sim-to-real workflow on the simulated robot: the exported policy drives the
ground-truth robot simulator through the same `Controller` the ROS 2 node runs, and the drive is
recorded as a bag in the layout `read_bag` takes, so step 5 fine-tunes on it with no conversion.

What a real run would record, and nothing more: the tracker's pose (with its noise) at
`pose_rate_hz` and at every decision, the command the node published at each decision, and a zero
command when the controller stops. Between decisions the robot is stepped in pieces of at most
1/pose_rate_hz s (the motor loop composes exactly over pieces; the pose is integrated finer than
one Ackermann step per command, as a real robot moves). The controller sees what the node would:
the latest tracked pose and the odometry's speed.

Each task starts at the map's start (its noise, the heading facing +x within +-0.1 rad) at rest,
drives to one goal and ends when the controller stops (goal reached, off the map) or after
`max_decisions`. A task is clean when the goal is reached and no piece of the driven path touches
a line or enters a region (the pieces are short, so this judges the path itself, not a chord).
"""

import dataclasses
import math

import numpy as np

from envs.dynamics_pipeline import bags, robot_sim
from envs.limo import map_data
from envs.limo.arena import Arena, points_in_polygon, segment_distance
from vtsrl.controller import Controller

HEADING_NOISE = 0.1  # rad: the start heading's noise, as the env's default


@dataclasses.dataclass
class Drive:
    """One task on the robot: its outcome and what the recorder saw, in seconds from the drive's start."""

    goal: tuple
    reason: str  # why it stopped: "goal reached", "left the map", "decision limit"
    clean: bool
    decisions: int
    seconds: float
    poses: list  # (t, x, y, heading, speed) as tracked
    commands: list  # (t, v, steering); the last one is the stop's zero
    path: list  # (x, y) the robot's true positions at the same times as `poses`


def _wrapped(angle) -> float:
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def _touches_a_line(p, q, arena: Arena) -> bool:
    piece = (p[0], p[1], q[0], q[1])
    if any(segment_distance(piece, tuple(s)) == 0.0 for s in arena.inner_segments):
        return True
    return any(bool(points_in_polygon(q[0], q[1], polygon)) for polygon in arena.region_polygons)


def drive_one(policy, goal, rng, robot=robot_sim.DEFAULT_ROBOT, arena: Arena = map_data.PAPER,
              max_decisions: int = 200, pose_rate_hz: float = 100.0) -> Drive:  # fmt: skip
    """One task: the policy drives the simulated robot from the start to `goal`."""
    controller = Controller(
        policy, goal, d_min=policy.d_min, d_max=policy.d_max, fixed_duration=policy.fixed_duration, arena=arena
    )
    noise = arena.start_noise
    x0, y0 = (np.asarray(arena.start, np.float64) + rng.uniform(-noise, noise, 2)).tolist()
    heading = rng.uniform(-HEADING_NOISE, HEADING_NOISE)
    state = {k: np.array([v]) for k, v in dict(x=x0, y=y0, theta=heading, v=0.0, prev_cmd=0.0).items()}
    t, poses, commands, path, clean = 0.0, [], [], [], True

    def track():
        pose = (
            t,
            float(state["x"][0] + rng.normal(0, robot.position_noise)),
            float(state["y"][0] + rng.normal(0, robot.position_noise)),
            _wrapped(state["theta"][0] + rng.normal(0, robot.heading_noise)),
            float(state["v"][0] + rng.normal(0, robot.speed_noise)),
        )
        poses.append(pose)
        path.append((float(state["x"][0]), float(state["y"][0])))
        controller.on_pose(*pose)

    track()
    reason = "decision limit"
    for _ in range(max_decisions):
        decision = controller.decide(t)
        if decision.stop:
            reason = decision.reason
            break
        commands.append((t, decision.v, decision.steering))
        pieces = max(1, math.ceil(decision.hold * pose_rate_hz - 1e-9))
        for _ in range(pieces):
            before = (float(state["x"][0]), float(state["y"][0]))
            state = robot_sim.robot_step(state, decision.hold / pieces, decision.v, decision.steering, robot)
            clean = clean and not _touches_a_line(before, (float(state["x"][0]), float(state["y"][0])), arena)
            t += decision.hold / pieces
            track()
    commands.append((t, 0.0, 0.0))
    reached = reason == "goal reached"
    return Drive(tuple(map(float, goal)), reason, reached and clean, len(commands) - 1, t, poses, commands, path)


def drive_tasks(policy, tasks_per_goal: int, seed: int = 0, robot=robot_sim.DEFAULT_ROBOT,
                arena: Arena = map_data.PAPER, max_decisions: int = 200) -> list:  # fmt: skip
    """`tasks_per_goal` drives to each of the arena's goals, in goal order."""
    rng = np.random.default_rng(seed)
    return [
        drive_one(policy, goal, rng, robot, arena, max_decisions) for goal in arena.goals for _ in range(tasks_per_goal)
    ]


def summary(drives: list) -> dict:
    """The figures a user reads after a drive: clean success, where it stopped, actions and time."""
    clean = [d for d in drives if d.clean]
    reasons = {}
    for d in drives:
        reasons[d.reason] = reasons.get(d.reason, 0) + 1
    return {
        "tasks": len(drives),
        "clean_success_rate": len(clean) / len(drives),
        "goal_reached_rate": sum(d.reason == "goal reached" for d in drives) / len(drives),
        "stops": reasons,
        "actions_mean": float(np.mean([d.decisions for d in clean])) if clean else math.nan,
        "seconds_mean": float(np.mean([d.seconds for d in clean])) if clean else math.nan,
        "commands": sum(d.decisions for d in drives),
    }


def write_drives(
    path,
    drives: list,
    storage: str = "sqlite3",
    pose_topic: str = bags.DEFAULT_POSE_TOPIC,
    cmd_topic: str = bags.DEFAULT_CMD_TOPIC,
    pose_type: str = "PoseStamped",
    gap: float = 2.0,
) -> None:
    """The drives as one recording (a new bag, as `bags.write_messages` takes `storage` and `path`),
    one after another `gap` seconds apart: a pause longer than `read_bag`'s command gap, so each
    drive is its own history there."""
    pose_msg, command, pose_msgtype, cmd_msgtype = bags.message_builders(pose_type)
    messages, offset = [], 10**9
    for d in drives:
        stamp = lambda t: offset + int(round(t * 1e9))  # noqa: E731
        messages += [(stamp(p[0]), pose_topic, pose_msg(stamp(p[0]), *p[1:])) for p in d.poses]
        messages += [(stamp(c[0]), cmd_topic, command(stamp(c[0]), c[1], c[2])) for c in d.commands]
        offset = stamp(d.seconds) + int(round(gap * 1e9))
    messages.sort(key=lambda m: (m[0], m[1] == cmd_topic))  # time order; at a tie the pose first
    bags.write_messages(path, storage, {pose_topic: pose_msgtype, cmd_topic: cmd_msgtype}, messages)
