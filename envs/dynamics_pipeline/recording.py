"""What a recorder on the robot sees, and the dynamics model's rows made from it.

A `Recording` is the tracker's poses at its own rate and the commands the robot was sent, in
seconds. A ROS bag reads as one (`bags.read_recording`), the robot simulator's drives are one
(`robot_sim.generate_recording`, `policy_drives`), and `rows` turns any of them into the rows the
model is fitted on, so every source gives the same rows for the same motion.

A row is one command interval: each command is held until the next. Its input is the pose at the
interval's start (the latest pose at or before it) with the command and the interval's length; its
target is the pose at the interval's end. Its speed V is the *mean speed of the interval before*
(0 at the start of a drive): the signed arc length between that interval's start and end poses
(`vtsrl.controller.hold_speed`, the heading change unwrapped through the poses between them) over
their time apart. That is the V the env's Ackermann step produces and the robot's controller
observes, so a model fitted on rows sees what the env and the robot give it. A pause between
commands longer than `max_command_gap` ends a drive: that interval is no row, and the next command
starts a new history (a new segment).

A tracker drops a pose now and then (a busy computer, a marker lost for a frame). An interval with
no pose within `max_pose_age` of its start or end is no row, nor is the one after it (its V would
be measured across the gap), and the history breaks there; a recording where more than
`max_missing_fraction` of the intervals lack a pose is refused, naming the first such command: it
was recorded without the tracker at its rate.
"""

import dataclasses
import math
import warnings

import numpy as np

from envs.dynamics_pipeline.dynamics_data import DataError, DynamicsData
from envs.limo.arc import WHEELBASE_M
from vtsrl.controller import hold_speed

MAX_POSE_AGE_S = 0.05  # a pose this close to a command's start or end stands for the pose there
MAX_COMMAND_GAP_S = 1.0
MAX_MISSING_FRACTION = 0.02


class MissingPoseWarning(UserWarning):
    """Some command intervals of a recording had no pose near their start or end and were left out."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """Poses (P, 5): t (s), x, y (m), heading (rad), odometry speed (m/s, NaN if none); commands
    (C, 3): t (s), V_target (m/s), steering (rad). Both in time order."""

    poses: np.ndarray
    commands: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "poses", np.asarray(self.poses, np.float64).reshape(-1, 5))
        object.__setattr__(self, "commands", np.asarray(self.commands, np.float64).reshape(-1, 3))

    @property
    def end(self) -> float:
        """The time of its last message."""
        last = [a[-1, 0] for a in (self.poses, self.commands) if len(a)]
        return max(last) if last else 0.0

    def shifted(self, seconds: float) -> "Recording":
        shift = lambda a: np.concatenate([a[:, :1] + seconds, a[:, 1:]], axis=1)  # noqa: E731
        return Recording(shift(self.poses), shift(self.commands))


def join(recordings, gap: float = 2.0, start: float = 1.0) -> Recording:
    """The recordings one after another, the first starting at `start` s and each next one `gap` s
    after the previous one's last message: a pause longer than the reader's command gap, so each
    is its own drive."""
    parts, t = [], start
    for r in recordings:
        first = min(a[0, 0] for a in (r.poses, r.commands) if len(a))
        moved = r.shifted(t - first)
        parts.append(moved)
        t = moved.end + gap
    return Recording(
        np.concatenate([p.poses for p in parts]) if parts else np.zeros((0, 5)),
        np.concatenate([p.commands for p in parts]) if parts else np.zeros((0, 3)),
    )


def unwrapped_headings(poses: np.ndarray) -> np.ndarray:
    """The tracker's headings made continuous: each pose's heading change from the one before taken
    in [-pi, pi), which holds while the tracker runs faster than the robot can turn half a circle."""
    turns = np.mod(np.diff(poses[:, 3]) + math.pi, 2.0 * math.pi) - math.pi
    return poses[0, 3] + np.concatenate([[0.0], np.cumsum(turns)]) if len(poses) else np.zeros(0)


def rows(
    recording: Recording,
    max_pose_age: float = MAX_POSE_AGE_S,
    max_command_gap: float = MAX_COMMAND_GAP_S,
    source: str = "the recording",
    pose_topic: str = "poses",
    cmd_topic: str = "commands",
    max_missing_fraction: float = MAX_MISSING_FRACTION,
) -> DynamicsData:
    """The rows of a recording (see the module docstring); DataError naming the first command
    without a pose near it when more than `max_missing_fraction` of the intervals lack one (fewer:
    those left out, with a MissingPoseWarning), or a recording with no command interval."""
    poses, cmds = recording.poses, recording.commands
    if len(cmds) < 2 or len(poses) == 0:
        raise DataError(f"{source}: {len(cmds)} command(s) and {len(poses)} pose(s); a drive needs more")
    t0, t1 = cmds[:-1, 0], cmds[1:, 0]
    dt = t1 - t0
    kept = (dt > 0) & (dt <= max_command_gap)
    if not kept.any():
        raise DataError(f"{source}: topic {cmd_topic}: no command interval of {max_command_gap} s or less")
    pose_t = poses[:, 0]

    def latest(t):
        j = np.searchsorted(pose_t, t + 1e-9, side="right") - 1  # the latest pose at or before t
        return np.maximum(j, 0), (j < 0) | (t - pose_t[np.maximum(j, 0)] > max_pose_age)

    (start, late_start), (end, late_end) = latest(t0), latest(t1)
    missing = kept & (late_start | late_end)
    if missing.any():
        i = int(np.flatnonzero(missing)[0])
        what, t, jj = ("start", t0, start[i]) if late_start[i] else ("end", t1, end[i])
        before = pose_t[jj] <= t[i] + 1e-9
        earlier = f"{t[i] - pose_t[jj]:.3f} s earlier" if before else "none"
        message = (
            f"{source}: topic {pose_topic}: no pose within {max_pose_age} s before the {what} of command {i} "
            f"(t = {t[i]:.6f} s); the nearest earlier one is {earlier}; {int(missing.sum())} of "
            f"{int(kept.sum())} command intervals lack a pose"
        )
        if missing.sum() > max_missing_fraction * kept.sum():
            raise DataError(f"{message} (at most {max_missing_fraction:.0%} may)")
        warnings.warn(f"{message}: those and the interval after each left out", MissingPoseWarning, stacklevel=2)
    heading = unwrapped_headings(poses)
    span = pose_t[end] - pose_t[start]
    speed = np.where(
        span > 0,
        hold_speed(poses[start, 1:3], poses[start, 3], poses[end, 1:3], heading[end] - heading[start],
                   np.where(span > 0, span, 1.0)),
        0.0,
    )  # fmt: skip
    # A drive's first interval starts from rest (V = 0): no interval of the same drive before it.
    continues = np.concatenate([[False], kept[:-1]]) & kept
    after_missing = np.concatenate([[False], missing[:-1]]) & continues
    kept_rows = kept & ~missing & ~after_missing
    episode = np.cumsum(~kept_rows)
    v_before = np.where(continues, np.concatenate([[0.0], speed[:-1]]), 0.0)
    delta_before = np.where(continues, np.concatenate([[0.0], cmds[:-2, 2]]), 0.0)
    k = np.flatnonzero(kept_rows)
    inputs = np.stack(
        [poses[start, 1], poses[start, 2], v_before, poses[start, 3], dt, cmds[:-1, 1], cmds[:-1, 2]], axis=1
    )
    segment = np.unique(episode[k], return_inverse=True)[1]
    return DynamicsData(
        inputs=inputs[k],
        next_pos=poses[end][k][:, 1:3],
        yaw_rate=(v_before / WHEELBASE_M * np.tan(delta_before))[k],
        segment=segment.astype(np.int64),
    )
