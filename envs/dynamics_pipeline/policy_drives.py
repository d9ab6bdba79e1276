"""Step 4 of the sim-to-real workflow on the simulated robot: the exported policy drives the
ground-truth robot simulator through the same `Controller` the ROS 2 node runs, and the drive is
recorded as a bag in the layout `read_bag` takes, so step 5 fine-tunes on it with no conversion.

What a real run would record, and nothing more: the tracker's pose (with its noise) at
`pose_rate_hz` and at every decision, the command the node published at each decision, and a zero
command when the controller stops. Between decisions the robot moves continuously
(`robot_sim.robot_step`, in pieces of at most 1/pose_rate_hz s, each piece's end a tracked pose).
The controller sees what the node would: every tracked pose.

Each task starts at the map's start (its noise, the heading facing +x within +-0.1 rad) at rest,
drives to one goal and ends when the controller stops (goal reached, off the map) or after
`max_decisions`. A task is clean when the goal is reached and no piece of the driven path touches
a line or enters a region (the pieces are short, so this judges the path itself, not a chord).
"""

import dataclasses
import math

import numpy as np

from envs.dynamics_pipeline import bags, recording, robot_sim
from envs.limo import map_data
from envs.limo.arena import Arena, points_in_polygon, segment_distance
from vtsrl.controller import Controller

HEADING_NOISE = robot_sim.START_HEADING_NOISE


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
    actions: list = dataclasses.field(default_factory=list)  # (hold, v, steering) each decision asked for
    observations: list = dataclasses.field(default_factory=list)  # the observation each decision acted on
    guarded: int = 0  # holds the controller's line guard cut short


def _wrapped(angle) -> float:
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def _touches_a_line(p, q, arena: Arena) -> bool:
    piece = (p[0], p[1], q[0], q[1])
    if any(segment_distance(piece, tuple(s)) == 0.0 for s in arena.inner_segments):
        return True
    return any(bool(points_in_polygon(q[0], q[1], polygon)) for polygon in arena.region_polygons)


def drive_one(policy, goal, rng, robot=robot_sim.DEFAULT_ROBOT, arena: Arena = map_data.PAPER,
              max_decisions: int = 200, pose_rate_hz: float = 100.0, start=None,
              line_guard: float = 0.0) -> Drive:  # fmt: skip
    """One task: the policy drives the simulated robot from `start` (x, y, heading; by default the
    map's start with its noise, drawn from rng) to `goal`; `line_guard` is the controller's (m, 0: off)."""
    controller = Controller(
        policy, goal, d_min=policy.d_min, d_max=policy.d_max, fixed_duration=policy.fixed_duration, arena=arena,
        line_guard=line_guard,
    )  # fmt: skip
    if start is None:
        noise = arena.start_noise
        x0, y0 = (np.asarray(arena.start, np.float64) + rng.uniform(-noise, noise, 2)).tolist()
        heading = rng.uniform(-HEADING_NOISE, HEADING_NOISE)
    else:
        x0, y0, heading = map(float, start)
    actions, observations, guarded = [], [], 0
    state = {k: np.array([v]) for k, v in dict(x=x0, y=y0, theta=heading, v=0.0, prev_cmd=0.0).items()}
    t, poses, commands, path, clean = 0.0, [], [], [], True

    def track(at, s):
        pose = (
            at,
            float(s["x"][0] + rng.normal(0, robot.position_noise)),
            float(s["y"][0] + rng.normal(0, robot.position_noise)),
            _wrapped(s["theta"][0] + rng.normal(0, robot.heading_noise)),
            float(s["v"][0] + rng.normal(0, robot.speed_noise)),
        )
        poses.append(pose)
        path.append((float(s["x"][0]), float(s["y"][0])))
        controller.on_pose(*pose[:4])

    track(t, state)
    reason = "decision limit"
    for _ in range(max_decisions):
        decision = controller.decide(t)
        if decision.stop:
            reason = decision.reason
            break
        commands.append((t, decision.v, decision.steering))
        actions.append((decision.asked_hold, decision.v, decision.steering))
        guarded += decision.hold < decision.asked_hold
        observations.append(decision.obs)
        pieces = []  # the hold's integration pieces, each end seen by the tracker

        def seen(active, elapsed, s):
            if active[0]:
                pieces.append((float(elapsed[0]), s))

        state = robot_sim.robot_step(
            state, decision.hold, decision.v, decision.steering, robot, max_piece=1.0 / pose_rate_hz, seen=seen
        )
        stopped = None
        for elapsed, s in pieces:
            before = path[-1]
            clean = clean and not _touches_a_line(before, (float(s["x"][0]), float(s["y"][0])), arena)
            track(t + elapsed, s)
            stopped = controller.stop_reason(t + elapsed)  # a node stops on the pose that calls for it
            if stopped is not None:
                break
        if stopped is not None:
            t += elapsed
            reason = stopped
            break
        t += decision.hold
    commands.append((t, 0.0, 0.0))
    reached = reason == "goal reached"
    return Drive(tuple(map(float, goal)), reason, reached and clean, len(commands) - 1, t, poses, commands, path,
                 actions, observations, guarded)  # fmt: skip


def drive_tasks(policy, tasks_per_goal: int, seed: int = 0, robot=robot_sim.DEFAULT_ROBOT,
                arena: Arena = map_data.PAPER, max_decisions: int = 200, line_guard: float = 0.0) -> list:  # fmt: skip
    """`tasks_per_goal` drives to each of the arena's goals, in goal order."""
    rng = np.random.default_rng(seed)
    return [
        drive_one(policy, goal, rng, robot, arena, max_decisions, line_guard=line_guard)
        for goal in arena.goals
        for _ in range(tasks_per_goal)
    ]


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple:
    """The Wilson score interval of a success rate (95 % by default): unlike the normal one it stays
    inside [0, 1] and is not empty at 0 or all successes."""
    if trials <= 0:
        return (math.nan, math.nan)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return (max(0.0, centre - half), min(1.0, centre + half))


def summary(drives: list) -> dict:
    """The figures a user reads after a drive: clean success with its 95 % interval, per goal, where
    the drives stopped, actions and time."""
    clean = [d for d in drives if d.clean]
    reasons, goals = {}, {}
    for d in drives:
        reasons[d.reason] = reasons.get(d.reason, 0) + 1
        goals.setdefault(d.goal, []).append(d.clean)
    return {
        "tasks": len(drives),
        "clean_success_rate": len(clean) / len(drives),
        "clean_success_interval": [round(b, 4) for b in wilson_interval(len(clean), len(drives))],
        "goal_reached_rate": sum(d.reason == "goal reached" for d in drives) / len(drives),
        "clean_success_per_goal": {f"{x:g},{y:g}": sum(v) / len(v) for (x, y), v in goals.items()},
        "stops": reasons,
        "left_the_map": reasons.get("left the map", 0),
        "actions_mean": float(np.mean([d.decisions for d in clean])) if clean else math.nan,
        "seconds_mean": float(np.mean([d.seconds for d in clean])) if clean else math.nan,
        "commands_per_drive": sum(d.decisions for d in drives) / len(drives),
        "commands": sum(d.decisions for d in drives),
        "guarded_holds": sum(d.guarded for d in drives),
    }


def recording_of(drives: list, gap: float = 2.0) -> recording.Recording:
    """The drives as one recording, one after another `gap` seconds apart: a pause longer than the
    reader's command gap, so each drive is its own history there."""
    return recording.join([recording.Recording(d.poses, d.commands) for d in drives], gap=gap)


def write_drives(
    path,
    drives: list,
    storage: str = "sqlite3",
    pose_topic: str = bags.DEFAULT_POSE_TOPIC,
    cmd_topic: str = bags.DEFAULT_CMD_TOPIC,
    pose_type: str = "PoseStamped",
) -> None:
    """The drives as one new bag (`bags.write_recording` takes `storage` and `path`)."""
    bags.write_recording(path, recording_of(drives), storage, pose_topic, cmd_topic, pose_type)
