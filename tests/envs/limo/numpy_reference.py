"""An independent plain-NumPy (float64, loops) model of the Limo env, for the tests to compare against.

Written from docs/reference.md, not from envs/limo: the map is restated here, and each test
uses a different algorithm from the JAX code where one exists (orientation tests for segment
crossing, the winding number for point in polygon, a per-ray per-segment linear solve for lidar).
"""

import math

import numpy as np

# --- the map, restated from docs/reference.md --------------------------------------------------------
INNER_SEGMENTS = np.array(
    [
        # zone_left_down
        (0, 0, -1, 0),
        (-1, 0, -1, -1),
        (-1, -1, 0, -1),
        (0, -1, 0, -0.75),
        (0, -0.75, -0.57, -0.75),
        (-0.57, -0.75, -0.57, -0.3),
        (-0.57, -0.3, 0, -0.3),
        (0, -0.3, 0, 0),
        # zone_left_up
        (0, 0.4, 0, 1),
        (0, 1, -1, 1),
        (-1, 1, -1, 0.4),
        (-1, 0.4, 0, 0.4),
        # zone_right_up
        (0.5, 0, 1, 0),
        (1, 0, 1, 1),
        (1, 1, 0.5, 1),
        (0.5, 1, 0.5, 0),
        # zone_right_down
        (0.5, -1, 0.5, -0.5),
        (0.5, -0.5, 1, -0.5),
        (1, -0.5, 1, -1),
        (1, -1, 0.5, -1),
    ],
    dtype=np.float64,
)
OUTER_SEGMENTS = np.array(
    [
        (1.4, -1.2, 1.2, -1.4),
        (1.2, -1.4, -1.2, -1.4),
        (-1.2, -1.4, -1.4, -1.2),
        (-1.4, -1.2, -1.4, 1.2),
        (-1.4, 1.2, -1.2, 1.4),
        (-1.2, 1.4, 1.2, 1.4),
        (1.2, 1.4, 1.4, 1.2),
        (1.4, 1.2, 1.4, -1.2),
    ],
    dtype=np.float64,
)
ALL_SEGMENTS = np.concatenate([INNER_SEGMENTS, OUTER_SEGMENTS])
# Each region's polygon is the chain of its segments' start points, in order.
REGION_POLYGONS = [INNER_SEGMENTS[a:b, :2] for a, b in ((0, 8), (8, 12), (12, 16), (16, 20))]
OUTER_POLYGON = OUTER_SEGMENTS[:, :2]
GOALS = np.array([(1.2, 1.2), (1.2, -1.2), (-1.2, 1.2), (-1.2, -1.2), (1.2, 0), (0, 1.2), (-1.2, 0), (0, -1.2)])
START = np.array((-0.2, -0.5))
START_NOISE = 0.05

MASS, WHEELBASE, GRAVITY = 4.2, 0.204, 9.81
D_MIN, D_MAX = 0.02, 0.5
NUM_RAYS = 20
SCALE = 1.5
GOAL_RADIUS = 0.2
R_GOAL, R_LINE, R_BOUNDARY = 500.0, -30.0, -100.0


# --- geometry -----------------------------------------------------------------------------------
def ray_hit_distance(origin, direction, segment):
    """Distance along a unit ray to one segment, or inf. Solves origin + t d = a + u (b - a)."""
    a, b = np.asarray(segment[:2], float), np.asarray(segment[2:], float)
    matrix = np.array([[direction[0], a[0] - b[0]], [direction[1], a[1] - b[1]]])
    if abs(np.linalg.det(matrix)) < 1e-12:  # parallel (a collinear ray is a measure-zero case)
        return math.inf
    t, u = np.linalg.solve(matrix, a - np.asarray(origin, float))
    return t if (t >= 0.0 and 0.0 <= u <= 1.0) else math.inf


def lidar(origin, heading, segments=ALL_SEGMENTS, num_rays=NUM_RAYS, max_range=4.0):
    """(distances (R,), points (R, 2)): ray k at heading + 2 pi k / R, nearest hit or max_range."""
    distances, points = np.empty(num_rays), np.empty((num_rays, 2))
    for k in range(num_rays):
        angle = heading + 2.0 * math.pi * k / num_rays
        direction = np.array([math.cos(angle), math.sin(angle)])
        best = max_range
        for segment in segments:
            best = min(best, ray_hit_distance(origin, direction, segment))
        distances[k] = best
        points[k] = np.asarray(origin, float) + best * direction
    return distances, points


def _orientation(p, q, r):
    value = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    return 0 if value == 0 else (1 if value > 0 else -1)


def _on_segment(p, q, r):
    """r collinear with p-q: does it lie within the segment's bounding box?"""
    return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])


def segments_intersect(p, q, a, b):
    """Do segments p-q and a-b share a point (touching counts)? Classic orientation test."""
    o1, o2, o3, o4 = _orientation(p, q, a), _orientation(p, q, b), _orientation(a, b, p), _orientation(a, b, q)
    if o1 != o2 and o3 != o4:
        return True
    return (
        (o1 == 0 and _on_segment(p, q, a))
        or (o2 == 0 and _on_segment(p, q, b))
        or (o3 == 0 and _on_segment(a, b, p))
        or (o4 == 0 and _on_segment(a, b, q))
    )


def point_segment_distance(point, segment):
    p, a, b = np.asarray(point, float), np.asarray(segment[:2], float), np.asarray(segment[2:], float)
    edge = b - a
    if np.dot(edge, edge) == 0.0:  # a zero-length move (or one too short to square)
        return float(np.linalg.norm(p - a))
    u = np.clip(np.dot(p - a, edge) / np.dot(edge, edge), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + u * edge)))


def segment_segment_distance(p, q, segment):
    """Smallest distance between segment p-q and `segment` (0 when they intersect)."""
    a, b = segment[:2], segment[2:]
    if segments_intersect(p, q, a, b):
        return 0.0
    pq = np.concatenate([p, q])
    return min(
        point_segment_distance(p, segment),
        point_segment_distance(q, segment),
        point_segment_distance(a, pq),
        point_segment_distance(b, pq),
    )


def crossing_is_ambiguous(p, q, segment, tol):
    """A crossing verdict can flip under a perturbation of size tol only if some endpoint is that
    close to the other segment (collinear and touching cases included)."""
    a, b = np.asarray(segment[:2]), np.asarray(segment[2:])
    pq = np.concatenate([p, q])
    return (
        min(
            point_segment_distance(p, segment),
            point_segment_distance(q, segment),
            point_segment_distance(a, pq),
            point_segment_distance(b, pq),
        )
        < tol
    )


def winding_number(points, polygon):
    """Winding numbers of a closed polygon around points (..., 2); non-zero means inside.
    Loops over edges; vectorized over points so that line-of-sight sampling stays quick."""
    points = np.asarray(points, float)
    px, py = points[..., 0], points[..., 1]
    winding = np.zeros(px.shape, int)
    n = len(polygon)
    for i in range(n):
        (ax, ay), (bx, by) = polygon[i], polygon[(i + 1) % n]
        side = (bx - ax) * (py - ay) - (px - ax) * (by - ay)  # > 0: point left of the edge
        winding += ((ay <= py) & (py < by) & (side > 0)).astype(int)
        winding -= ((by <= py) & (py < ay) & (side < 0)).astype(int)
    return winding


def point_in_polygon(point, polygon):
    return bool(winding_number(point, polygon) != 0)


def distance_to_segments(point, segments=ALL_SEGMENTS):
    return min(point_segment_distance(point, s) for s in segments)


def ray_is_degenerate(origin, angle, reach, tol):
    """A ray passing within tol of a segment endpoint before `reach` may switch between hitting that
    corner and a farther wall under float32 rounding: no disagreement worth testing there."""
    direction = np.array([math.cos(angle), math.sin(angle)])
    for endpoint in np.concatenate([ALL_SEGMENTS[:, :2], ALL_SEGMENTS[:, 2:]]):
        w = endpoint - np.asarray(origin, float)
        along = w @ direction
        if -tol <= along <= reach + tol and abs(w[0] * direction[1] - w[1] * direction[0]) < tol:
            return True
    return False


def inside_map(point):
    return point_in_polygon(point, OUTER_POLYGON)


def in_any_region(point):
    return any(point_in_polygon(point, polygon) for polygon in REGION_POLYGONS)


def line_of_sight(p, q, samples=400):
    """Does the straight segment p-q stay inside the boundary and out of every enclosed region,
    without touching an inner line?"""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    points = (1 - s) * np.asarray(p, float) + s * np.asarray(q, float)
    if np.any(winding_number(points, OUTER_POLYGON) == 0):
        return False
    if any(np.any(winding_number(points, polygon) != 0) for polygon in REGION_POLYGONS):
        return False
    return not any(segments_intersect(p, q, a[:2], a[2:]) for a in INNER_SEGMENTS)


# --- kinematics, action, observation, task reward -----------------------------------------------
def ackermann_step(x, y, v, theta, dt, v_target, delta, mu_k=0.0, power=0.0, substeps=200):
    """The paper's V_new, then the pose integrated over dt at that speed and steering: the ODE
    x' = V cos(theta), y' = V sin(theta), theta' = V tan(delta) / L by classic Runge-Kutta."""
    a_net = power / MASS + (v_target - v) / dt - mu_k * GRAVITY
    v_new = v + a_net * dt
    yaw_rate = (v_new / WHEELBASE) * math.tan(delta)

    def f(state):
        return np.array([v_new * math.cos(state[2]), v_new * math.sin(state[2]), yaw_rate])

    state, h = np.array([x, y, theta], float), dt / substeps
    for _ in range(substeps):
        k1 = f(state)
        k2 = f(state + 0.5 * h * k1)
        k3 = f(state + 0.5 * h * k2)
        k4 = f(state + h * k3)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state[0], state[1], v_new, state[2]


def arc_displacement(theta, length, curvature):
    """(dx, dy) of driving `length` along a circle of signed `curvature` from heading theta, by the
    circle's centre (a different formula from the env's chord form); straight where curvature = 0.
    Vectorised."""
    theta, length, curvature = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (theta, length, curvature)))
    turning = np.abs(curvature) > 1e-9
    k = np.where(turning, curvature, 1.0)
    end = theta + curvature * length
    dx = np.where(turning, (np.sin(end) - np.sin(theta)) / k, length * np.cos(theta))
    dy = np.where(turning, (np.cos(theta) - np.cos(end)) / k, length * np.sin(theta))
    return dx, dy


def wrap_angle(theta):
    """To [-pi, pi)."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


def decode_action(action, fixed_duration=None):
    """NaN read as 0, clip to [-1, 1], then (duration, V_target, delta)."""
    a = [0.0 if math.isnan(float(c)) else min(1.0, max(-1.0, float(c))) for c in action]
    if fixed_duration is not None:
        assert len(a) == 2
        return fixed_duration, a[0], a[1]
    assert len(a) == 3
    return D_MIN + (a[0] + 1.0) / 2.0 * (D_MAX - D_MIN), a[1], a[2]


def observation(x, y, v, theta, goal, last_duration, last_command, max_range=4.0):
    """The observation's layout: pos/1.5, goal/1.5, V, theta/pi, (D - 0.02)/0.48, (V_target, delta), lidar/1.5."""
    obs = np.empty(49)
    obs[0:2] = np.array([x, y]) / SCALE
    obs[2:4] = np.asarray(goal, float) / SCALE
    obs[4] = v
    obs[5] = wrap_angle(theta) / math.pi
    obs[6] = (last_duration - D_MIN) / (D_MAX - D_MIN)
    obs[7:9] = last_command
    _, points = lidar((x, y), theta, max_range=max_range)
    for k in range(NUM_RAYS):
        obs[9 + 2 * k] = points[k, 0] / SCALE
        obs[10 + 2 * k] = points[k, 1] / SCALE
    return obs


def task_reward(p0, p1, goal, d0, d_prev, progress="paper", distance=None):
    """(reward, terminated, flags) in the env's order: boundary, inner line / region, goal, progress."""
    p0, p1, goal = np.asarray(p0, float), np.asarray(p1, float), np.asarray(goal, float)
    crossed_outer = any(segments_intersect(p0, p1, s[:2], s[2:]) for s in OUTER_SEGMENTS)
    out_of_map = crossed_outer or not inside_map(p1)
    crossed_line = any(segments_intersect(p0, p1, s[:2], s[2:]) for s in INNER_SEGMENTS)
    in_region = in_any_region(p1)
    reached = np.linalg.norm(p1 - goal) <= GOAL_RADIUS
    d = np.linalg.norm(p1 - goal) if distance is None else distance
    flags = dict(
        out_of_map=out_of_map,
        crossed_line=crossed_line,
        in_region=in_region,
        success=(not out_of_map and not (crossed_line or in_region) and reached),
    )
    if out_of_map:
        return R_BOUNDARY, True, flags
    if crossed_line or in_region:
        return R_LINE, False, flags
    if reached:
        return R_GOAL, True, flags
    return (d0 - d) if progress == "paper" else (d_prev - d), False, flags


def env_step(x, y, v, theta, goal, d0, d_prev, action, progress="paper", fixed_duration=None):
    """One kinematic-model step from a pose: the next obs, reward, terminated and flags."""
    duration, v_target, delta = decode_action(action, fixed_duration)
    x1, y1, v1, theta1 = ackermann_step(x, y, v, theta, duration, v_target, delta)
    reward, terminated, flags = task_reward((x, y), (x1, y1), goal, d0, d_prev, progress)
    obs = observation(x1, y1, v1, theta1, goal, duration, (v_target, delta))
    return dict(obs=obs, reward=reward, terminated=terminated, duration=duration, p1=np.array([x1, y1]), **flags)
