"""The robot's controller, without ROS: what a ROS node (or any other loop on the robot) calls.

It keeps the latest pose, builds the 49-float observation exactly as LimoEnv does (the closed-loop
test holds the two together), asks the exported policy for (D, V, steering), and says how long to
hold the command. It stops the robot when the goal is reached, when the pose leaves the map, and
when the pose is stale (no pose for longer than `max_pose_age`: a lost tracker must not leave the
last command running). NumPy only, plus onnxruntime through `vtsrl.onnx_policy`.

    controller = Controller(OnnxPolicy("policy.onnx"), goal=(1.2, 1.2), d_min=0.02, d_max=0.5)
    controller.on_pose(t, x, y, heading)               # from the tracker's callback, at its rate
    decision = controller.decide(t)                    # when the last command's hold has run out
    if decision.stop: publish zero and end; else: publish (decision.v, decision.steering) and
    call decide again after decision.hold seconds (a one-shot timer)

The observation's speed is the mean speed of the last hold, measured from the poses at the last
two decisions (`hold_speed`, the heading change summed over the poses between them): the speed the
env's step moves with, so the policy sees on the robot the quantity it was trained on, not the
odometry's instantaneous speed, which a lagging motor makes different.

The lidar part of the observation is the virtual scan of the known map (the env's own, so a policy
sees on the robot what it saw in training); a node with a real scan can pass its 20 points to
`decide(t, lidar_points=...)` instead.
"""

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from envs.limo import map_data
from envs.limo.arc import WHEELBASE_M, arc_end
from envs.limo.arena import Arena, point_segment_distances, points_in_polygon

NUM_RAYS = 20
POSITION_SCALE = 1.5  # as LimoEnv: positions, goals and lidar points are divided by it
LIDAR_MAX_RANGE = 4.0
GOAL_RADIUS = 0.2
GUARD_PIECES = 10  # the predicted arc is checked in this many pieces
GUARD_SLACK = 1e-3  # m: a hold that keeps the robot's distance to within this is not cut
LINE_GUARD_RANGE = (0.0, 0.3)  # m: the line guard's allowed margins (0: off)


def virtual_scan(
    x: float, y: float, heading: float, segments=map_data.ALL_SEGMENTS, max_range=LIDAR_MAX_RANGE, rays: int = NUM_RAYS
):
    """(rays, 2) hit points of rays from (x, y), ray k at heading + k * 2 pi / rays, on the map's
    segments; the point at max_range where a ray hits nothing."""
    angles = heading + np.arange(rays) * (2.0 * np.pi / rays)
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (R, 2)
    p, q = np.asarray(segments[:, :2], np.float64), np.asarray(segments[:, 2:], np.float64)
    e = q - p  # (S, 2)
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # cross(d, e): (R, S)
    w = p[None] - np.array([x, y])[None, None]  # from the origin to each segment's start
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom  # along the ray
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / denom  # along the segment
    hit = (np.abs(denom) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
    distance = np.clip(np.min(np.where(hit, t, max_range), axis=1), 0.0, max_range)
    return np.array([x, y])[None] + distance[:, None] * d


def scan_points(x: float, y: float, heading: float, ranges, angle_min: float, angle_increment: float, range_max: float):
    """A lidar scan (sensor_msgs/LaserScan: `ranges` from `angle_min` in steps of `angle_increment`,
    in the robot's frame) as the observation's (NUM_RAYS, 2) points: ray k at heading + k 2 pi /
    NUM_RAYS takes the nearest beam's range; a beam with no return (inf, nan, beyond range_max)
    reports the point at LIDAR_MAX_RANGE, as the env's rays that hit nothing do."""
    ranges = np.asarray(ranges, np.float64)
    relative = np.arange(NUM_RAYS) * (2.0 * np.pi / NUM_RAYS)
    beam = np.round(((relative - angle_min) % (2.0 * np.pi)) / angle_increment).astype(int) % ranges.size
    distance = ranges[beam]
    distance = np.where(np.isfinite(distance) & (distance <= range_max), distance, LIDAR_MAX_RANGE)
    angles = heading + relative
    return np.array([x, y])[None] + np.minimum(distance, LIDAR_MAX_RANGE)[:, None] * np.stack(
        [np.cos(angles), np.sin(angles)], axis=1
    )


def yaw_of(q) -> float:
    """The heading (rad) of an orientation quaternion (x, y, z, w attributes, as ROS messages carry)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def hold_speed(start_xy, start_heading, end_xy, turn, dt):
    """The mean speed (m/s) over a hold, from the poses at its start and end: the signed length of
    the arc of constant curvature from the start pose to the end point turning by `turn` (the chord
    over sinc(turn / 2)), negative when the chord points against the mean heading (reversing), over
    the hold's dt. This is the speed the env's Ackermann step moves with and its observation holds.
    NumPy, elementwise over leading axes."""
    d = np.asarray(end_xy, np.float64) - np.asarray(start_xy, np.float64)
    turn = np.asarray(turn, np.float64)
    mid = np.asarray(start_heading, np.float64) + 0.5 * turn
    along = d[..., 0] * np.cos(mid) + d[..., 1] * np.sin(mid)
    arc = np.hypot(d[..., 0], d[..., 1]) / np.maximum(np.sinc(turn / (2.0 * np.pi)), 1e-3)
    return np.where(along >= 0.0, arc, -arc) / dt


def wrapped(angle):
    """The angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def piece_line_distance_matrix(starts, ends, segments) -> np.ndarray:
    """(P, S) distance from each piece (starts[i] -> ends[i], each (P, 2)) to each segment (S, 4):
    0 where the piece crosses it, else the least of the four endpoint-to-segment distances."""
    starts, ends = np.asarray(starts, np.float64), np.asarray(ends, np.float64)
    segments = np.asarray(segments, np.float64)

    def cross(o, p, q):  # z of (p - o) x (q - o), broadcast over (P, S)
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    s0, s1 = starts[:, None, :], ends[:, None, :]
    a, b = segments[None, :, :2], segments[None, :, 2:]
    crosses = (cross(s0, s1, a) * cross(s0, s1, b) < 0) & (cross(a, b, s0) * cross(a, b, s1) < 0)
    ends_to_lines = np.minimum(point_segment_distances(starts, segments), point_segment_distances(ends, segments))
    pieces = np.concatenate([starts, ends], axis=1)
    lines_to_piece = [point_segment_distances(segments[:, k : k + 2], pieces).T for k in (0, 2)]
    return np.where(crosses, 0.0, np.minimum(ends_to_lines, np.minimum(*lines_to_piece)))


def piece_line_distances(starts, ends, segments) -> np.ndarray:
    """(P,) least distance from each piece to any of the segments."""
    return np.min(piece_line_distance_matrix(starts, ends, segments), axis=1)


def _cut_along(x, y, heading, reach, hold, steering, segments, margin, min_hold, pieces) -> float:
    lengths = reach * np.arange(pieces + 1) / pieces
    xs, ys = arc_end(x, y, heading, lengths, lengths / WHEELBASE_M * math.tan(steering))
    points = np.stack([xs, ys], axis=1)
    now = point_segment_distances(points[0], segments)  # (S,): each line's distance now
    # a piece is near when it comes within the margin of a line and closer to that line than the robot is
    near = np.any(
        piece_line_distance_matrix(points[:-1], points[1:], segments) < np.minimum(margin, now - GUARD_SLACK), axis=1
    )
    if not near.any():
        return hold
    return min(hold, max(min_hold, hold * int(np.argmax(near)) / pieces))


def guarded_hold(pose, hold, v, steering, speed, segments, margin, min_hold, pieces=GUARD_PIECES) -> float:
    """The hold, cut short where the arc predicted for it would come within `margin` of a line and
    closer to that line than the robot is now: the kinematic arc of (v, steering) from `pose` (x, y,
    heading), as long as the larger of the commanded and the measured speed drives in the hold (a
    lagging motor keeps the speed it has), in `pieces` pieces, each way the robot may move (the
    command's and, where it differs, the measured speed's: a robot told to reverse still rolls on
    first); the hold ends at the last piece before the first such one, never under `min_hold` (nor
    longer than asked). A policy that holds long is asked again near the lines, where the robot's
    lag and the model's error cost most."""
    x, y, heading = map(float, pose)
    if hold <= min_hold or margin <= 0:
        return hold
    reach = max(abs(v), abs(speed)) * hold
    directions = {math.copysign(1.0, v) if v != 0 else math.copysign(1.0, speed)}
    if speed != 0:
        directions.add(math.copysign(1.0, speed))
    return min(
        _cut_along(x, y, heading, sign * reach, hold, steering, segments, margin, min_hold, pieces)
        for sign in sorted(directions)
    )


def line_guard_problem(line_guard: float, fixed_duration=None) -> Optional[str]:
    """What is wrong with a line guard for a policy, said after its value (None: nothing): the
    controller, the drive command and the policy node each put their own name for it in front."""
    low, high = LINE_GUARD_RANGE
    if not low <= line_guard <= high:
        return f"; allowed: [{low:g}, {high:g}] m (0: off)"
    if line_guard > 0 and fixed_duration is not None:
        return ": only for a policy that chooses its holds (this one holds a fixed D)"
    return None


@dataclasses.dataclass(frozen=True)
class Decision:
    stop: bool
    reason: str = ""  # why the robot stops: "goal reached", "left the map", "stale pose", "no pose yet", ...
    v: float = 0.0  # m/s
    steering: float = 0.0  # rad
    hold: float = 0.0  # s: how long to hold (v, steering) before deciding again
    asked_hold: float = 0.0  # s: the hold the policy asked for (longer than `hold` when the line guard cut it)
    obs: Optional[np.ndarray] = None  # the observation the policy acted on


class Controller:
    def __init__(
        self,
        policy: Callable,
        goal,
        d_min: float = 0.02,
        d_max: float = 0.5,
        fixed_duration: Optional[float] = None,
        goal_radius: float = GOAL_RADIUS,
        max_pose_age: float = 0.2,
        arena: Arena = map_data.PAPER,
        line_guard: float = 0.0,
        guard_min_hold: float = 0.1,
    ):
        """`policy`: an OnnxPolicy, or any obs (n, 49) -> (n, 3) robot-unit action (n, 2 at a fixed
        duration); `arena`: the map whose lines the virtual scan sees and whose boundary stops it;
        `line_guard` (m, 0: off): holds whose predicted arc comes within it of a line are cut short
        (`guarded_hold`), to no less than `guard_min_hold` s."""
        problem = line_guard_problem(line_guard, fixed_duration)
        if problem:
            raise ValueError(f"line_guard {line_guard}{problem}")
        if line_guard > 0 and not d_min <= guard_min_hold <= d_max:
            raise ValueError(f"guard_min_hold {guard_min_hold}: allowed [d_min, d_max] = [{d_min}, {d_max}] s")
        self.act = policy.act if hasattr(policy, "act") else policy
        self.goal = np.asarray(goal, np.float64)
        self.d_min, self.d_max, self.fixed_duration = d_min, d_max, fixed_duration
        self.goal_radius, self.max_pose_age = goal_radius, max_pose_age
        self.arena, self._segments = arena, arena.all_segments
        self.line_guard, self.guard_min_hold = line_guard, guard_min_hold
        self.pose = None  # (t, x, y, heading)
        self.last_duration = d_min  # the observation's "0 at the start": (D - d_min) / (d_max - d_min) = 0
        self.last_command = np.zeros(2)
        self.speed = 0.0  # the mean speed of the last hold (0 from rest, as the env's reset)
        self._decided_at = None  # the pose at the last decision
        self._turn = 0.0  # the heading change since then, summed pose to pose
        self.fault = None  # a tracker fault that stops the robot for good

    def on_pose(self, t: float, x: float, y: float, heading: float) -> None:
        """A tracked pose. One that is not finite (a tracker's glitch) is not taken: it is a fault
        the robot stops on (`stop_reason`)."""
        if not all(math.isfinite(float(v)) for v in (t, x, y, heading)):
            self.fault = f"pose not finite (t={t}, x={x}, y={y}, heading={heading})"
            return
        if self.pose is not None:
            self._turn += wrapped(float(heading) - self.pose[3])
        self.pose = (float(t), float(x), float(y), float(heading))

    def stop_reason(self, t: float) -> Optional[str]:
        """Why the robot must stand still at time t, or None: no pose yet, a pose not finite, the
        pose stale (older than max_pose_age), the pose outside the map, the goal reached. A node
        checks it on every pose and on a watchdog between poses, not only when a hold ends."""
        if self.fault is not None:
            return self.fault
        if self.pose is None:
            return "no pose yet"
        pose_t, x, y, _ = self.pose
        if t - pose_t > self.max_pose_age:
            return f"stale pose ({t - pose_t:.3f} s old)"
        if not points_in_polygon(x, y, self.arena.boundary):
            return "left the map"
        if np.hypot(x - self.goal[0], y - self.goal[1]) <= self.goal_radius:
            return "goal reached"
        return None

    def observation(self, lidar_points=None) -> np.ndarray:
        _, x, y, heading = self.pose
        points = (
            virtual_scan(x, y, heading, self._segments)
            if lidar_points is None
            else np.asarray(lidar_points, np.float64)
        )
        return np.concatenate(
            [
                np.array([x, y]) / POSITION_SCALE,
                self.goal / POSITION_SCALE,
                [self.speed, wrapped(heading) / math.pi, (self.last_duration - self.d_min) / (self.d_max - self.d_min)],
                self.last_command,
                points.reshape(-1) / POSITION_SCALE,
            ]
        ).astype(np.float32)

    def _measure_hold(self) -> None:
        """The mean speed of the hold that ends now, from the pose at its decision to this one."""
        if self._decided_at is not None:
            t0, x0, y0, heading0 = self._decided_at
            span = self.pose[0] - t0
            if span > 0:  # no pose since the last decision: the robot's last measure stands
                self.speed = float(hold_speed((x0, y0), heading0, self.pose[1:3], self._turn, span))
        self._decided_at, self._turn = self.pose, 0.0

    def decide(self, t: float, lidar_points=None) -> Decision:
        reason = self.stop_reason(t)
        if reason is not None:
            return Decision(stop=True, reason=reason)
        self._measure_hold()
        obs = self.observation(lidar_points)
        action = np.asarray(self.act(obs[None]), np.float64)[0]
        if self.fixed_duration is None:
            hold, v, steering = float(np.clip(action[0], self.d_min, self.d_max)), action[1], action[2]
        else:
            hold, v, steering = self.fixed_duration, action[0], action[1]
        command = np.clip([v, steering], -1.0, 1.0)  # what the env executes, and what the next obs reports
        asked = hold
        if self.line_guard > 0:
            hold = guarded_hold(
                self.pose[1:], hold, command[0], command[1], self.speed, self._segments, self.line_guard,
                self.guard_min_hold,
            )  # fmt: skip
        self.last_duration, self.last_command = hold, command
        return Decision(
            stop=False, v=float(command[0]), steering=float(command[1]), hold=hold, asked_hold=asked, obs=obs
        )
