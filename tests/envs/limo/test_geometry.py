"""Geometry and kinematics of envs/limo against the independent NumPy reference (tests/envs/limo/numpy_reference.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from envs.limo import geometry, kinematics, map_data

EXAMPLES = settings(max_examples=75, deadline=None)
MAX_RANGE = 4.0
TOL = 1e-4  # float32 on a 3 m map: far above rounding, far below any real disagreement

coordinate = st.floats(-1.45, 1.45, allow_nan=False)
heading = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
LIDAR_SEGMENTS = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
REGION_ONEHOT = jnp.asarray(np.eye(map_data.NUM_REGIONS, dtype=np.float32)[map_data.INNER_REGION_OF_EDGE].T)
OUTER_ONEHOT = jnp.ones((1, len(map_data.OUTER_SEGMENTS)), jnp.float32)

# Jitted once here, so each hypothesis example is one compiled call.
lidar_distances = jax.jit(
    lambda origin, heading: geometry.lidar_distances(
        origin, geometry.ray_directions(heading, ref.NUM_RAYS), LIDAR_SEGMENTS, MAX_RANGE
    )
)
lidar_points = jax.jit(
    jax.vmap(lambda origin, heading: geometry.lidar_points(origin, heading, ref.NUM_RAYS, LIDAR_SEGMENTS, MAX_RANGE))
)
crossings = jax.jit(lambda p0, p1: geometry.segment_crossings(p0, p1, jnp.asarray(map_data.ALL_SEGMENTS)))
line_distances = jax.jit(lambda p0, p1: geometry.segment_distances(p0, p1, jnp.asarray(map_data.INNER_SEGMENTS)))
inside = jax.jit(
    lambda p: (
        geometry.inside_polygons(p, jnp.asarray(map_data.INNER_SEGMENTS), REGION_ONEHOT),
        geometry.inside_polygons(p, jnp.asarray(map_data.OUTER_SEGMENTS), OUTER_ONEHOT)[0],
    )
)
ackermann = jax.jit(
    lambda x, y, v, th, dt, vt, de, mu, pw: kinematics.ackermann_step(kinematics.Pose(x, y, v, th), dt, vt, de, mu, pw)
)


def f32(*values):
    return np.asarray(values, np.float32)


def test_map_matches_reference():
    """The env's map arrays are the segments, goals and start of docs/reference.md."""

    def as_set(segments):
        # A segment and its reverse are the same line.
        rounded = np.round(np.asarray(segments, np.float64), 5)
        return {tuple(s) if tuple(s[:2]) <= tuple(s[2:]) else tuple(np.r_[s[2:], s[:2]]) for s in rounded}

    assert as_set(map_data.INNER_SEGMENTS) == as_set(ref.INNER_SEGMENTS)
    assert as_set(map_data.OUTER_SEGMENTS) == as_set(ref.OUTER_SEGMENTS)
    assert len(map_data.ALL_SEGMENTS) == 28
    np.testing.assert_allclose(map_data.GOALS, ref.GOALS)
    np.testing.assert_allclose(map_data.START, ref.START)
    assert map_data.START_NOISE == ref.START_NOISE


@EXAMPLES
@given(x=coordinate, y=coordinate, theta=heading)
def test_lidar_matches_reference(x, y, theta):
    origin = np.array([x, y])
    # On a painted line every ray of the JAX code sees it at distance 0 and the reference's
    # collinear rays do not: a measure-zero case, left out.
    assume(ref.distance_to_segments(origin) > 1e-3)
    expected, _ = ref.lidar(origin, theta, max_range=MAX_RANGE)
    got = np.asarray(lidar_distances(f32(x, y), np.float32(theta)))
    compared = 0
    for k in range(ref.NUM_RAYS):
        angle = theta + 2 * math.pi * k / ref.NUM_RAYS
        if ref.ray_is_degenerate(origin, angle, expected[k], TOL):
            continue
        compared += 1
        assert got[k] == pytest.approx(expected[k], abs=TOL), f"ray {k}"
    assert compared >= ref.NUM_RAYS // 2  # nice coordinates can line several rays up with corners


def test_lidar_hits_lie_on_segments_and_nothing_closer_crosses():
    """For many random origins: each hit point is on some segment, the ray from the origin to just
    short of the hit crosses no segment, and inside the map every ray hits before max range."""
    rng = np.random.default_rng(0)
    origins = rng.uniform(-1.4, 1.4, (300, 2))
    headings = rng.uniform(-math.pi, math.pi, 300)
    points = np.asarray(lidar_points(origins.astype(np.float32), headings.astype(np.float32)), np.float64)
    inside_count = 0
    for origin, theta, hits in zip(origins, headings, points):
        if ref.distance_to_segments(origin) < 1e-3:
            continue
        in_map = ref.inside_map(origin)
        inside_count += in_map
        for k, hit in enumerate(hits):
            distance = np.linalg.norm(hit - origin)
            angle = theta + 2 * math.pi * k / ref.NUM_RAYS
            direction = np.array([math.cos(angle), math.sin(angle)])
            # The point lies on the ray of angle `angle`.
            assert abs((hit - origin) @ np.array([-direction[1], direction[0]])) < TOL
            if in_map:
                assert distance < MAX_RANGE - 1e-3, "a ray inside the map missed every segment"
            if distance >= MAX_RANGE - 1e-6:
                continue
            assert ref.distance_to_segments(hit) < TOL, "hit point is on no segment"
            short = origin + (distance - 10 * TOL) * direction
            if distance > 10 * TOL and not ref.ray_is_degenerate(origin, angle, distance, TOL):
                assert not any(ref.segments_intersect(origin, short, s[:2], s[2:]) for s in ref.ALL_SEGMENTS), (
                    "a closer segment crosses the ray"
                )
    assert inside_count > 150


def test_ray_zero_is_along_heading():
    """A real lidar turns with the robot: from the pocket's mouth, facing +x, ray 0 reaches the
    right-down region's left wall at x = 0.5; facing -x it reaches the pocket's back wall at x = -0.57."""
    forward = np.asarray(lidar_distances(f32(-0.2, -0.55), np.float32(0.0)))
    backward = np.asarray(lidar_distances(f32(-0.2, -0.55), np.float32(math.pi)))
    assert forward[0] == pytest.approx(0.7, abs=TOL)
    assert backward[0] == pytest.approx(0.37, abs=TOL)
    # Ray 5 is a quarter turn counter-clockwise: facing +x it looks up at the pocket's top (y = -0.3).
    assert forward[5] == pytest.approx(0.25, abs=TOL)


@EXAMPLES
@given(x0=coordinate, y0=coordinate, x1=coordinate, y1=coordinate)
def test_segment_crossings_match_reference(x0, y0, x1, y1):
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    got = np.asarray(crossings(f32(x0, y0), f32(x1, y1)))
    for i, segment in enumerate(ref.ALL_SEGMENTS):
        if ref.crossing_is_ambiguous(p0, p1, segment, TOL):
            continue
        assert bool(got[i]) == ref.segments_intersect(p0, p1, segment[:2], segment[2:]), f"segment {i}"


def test_segment_crossings_hand_cases():
    # Straight through the pocket's top wall (y = -0.3, x in [-0.57, 0]) and the arm's top (y = 0).
    got = np.asarray(crossings(f32(-0.3, -0.5), f32(-0.3, 0.1)))
    assert got[6] and got[0] and got.sum() == 2
    # Parallel to a wall, beside it: nothing.
    assert not np.asarray(crossings(f32(-0.5, -0.35), f32(-0.1, -0.35))).any()
    # Ending exactly on a line counts (endpoints included).
    assert np.asarray(crossings(f32(-0.3, -0.5), f32(-0.3, -0.3)))[6]


def dense_segment_distance(p0, p1, segment, samples=501):
    """The distance between two segments by brute force: the closest pair of densely sampled points."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    a = p0 + t * (p1 - p0)
    b = segment[:2] + t * (segment[2:] - segment[:2])
    gaps = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    return gaps.min()


@EXAMPLES
@given(x0=coordinate, y0=coordinate, x1=coordinate, y1=coordinate)
def test_segment_distances_match_dense_sampling(x0, y0, x1, y1):
    """The clearance rule's distance from a move to each line, against the closest sampled pair."""
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    got = np.asarray(line_distances(f32(x0, y0), f32(x1, y1)))
    for i, segment in enumerate(ref.INNER_SEGMENTS):
        # the sampled pair is within half a sampling step (at most 4.1 m / 500) of each true point
        assert got[i] == pytest.approx(dense_segment_distance(p0, p1, segment), abs=6e-3), f"segment {i}"


def test_segment_distances_hand_cases():
    # Parallel to the pocket's top wall (y = -0.3, x in [-0.57, 0]), 5 cm below it.
    beside = np.asarray(line_distances(f32(-0.5, -0.35), f32(-0.1, -0.35)))
    assert beside[6] == pytest.approx(0.05, abs=1e-6)
    # Straight through it: 0.
    assert np.asarray(line_distances(f32(-0.3, -0.5), f32(-0.3, 0.1)))[6] == 0.0


@EXAMPLES
@given(x=coordinate, y=coordinate)
def test_point_in_polygon_matches_reference(x, y):
    point = np.array([x, y])
    assume(ref.distance_to_segments(point) > 1e-5)
    regions, in_map = inside(f32(x, y))
    expected = [ref.point_in_polygon(point, polygon) for polygon in ref.REGION_POLYGONS]
    assert list(np.asarray(regions)) == expected
    assert bool(in_map) == ref.point_in_polygon(point, ref.OUTER_POLYGON)


def test_point_in_polygon_hand_cases():
    regions, in_map = inside(f32(-0.2, -0.5))  # the start, in the mouth of the C
    assert not np.asarray(regions).any() and bool(in_map)
    regions, _ = inside(f32(-0.8, -0.5))  # the C's back
    assert list(np.asarray(regions)) == [True, False, False, False]
    regions, _ = inside(f32(0.75, -0.75))
    assert list(np.asarray(regions)) == [False, False, False, True]
    _, in_map = inside(f32(1.35, 1.35))  # in the frame, but beyond the cut corner
    assert not bool(in_map)


@EXAMPLES
@given(
    x=st.floats(-1.4, 1.4),
    y=st.floats(-1.4, 1.4),
    v=st.floats(-1, 1),
    theta=st.floats(-math.pi, math.pi),
    dt=st.floats(0.02, 0.5),
    v_target=st.floats(-1, 1),
    delta=st.floats(-1, 1),
    mu_k=st.floats(0, 0.5),
    power=st.floats(-5, 5),
)
def test_ackermann_step_matches_reference(x, y, v, theta, dt, v_target, delta, mu_k, power):
    got = ackermann(*(np.float32(a) for a in (x, y, v, theta, dt, v_target, delta, mu_k, power)))
    expected = ref.ackermann_step(x, y, v, theta, dt, v_target, delta, mu_k, power)
    # theta moves by up to |V| / L tan(1) dt ~ 5 rad: compare it with a relative tolerance too.
    for name, g, e in zip(("x", "y", "v", "theta"), (got.x, got.y, got.v, got.theta), expected):
        assert float(g) == pytest.approx(e, rel=1e-5, abs=1e-5), name


def test_kinematic_model_reaches_commanded_speed():
    """With mu_k = 0 and P = 0, V_new = V_target whatever V was."""
    pose = ackermann(*f32(0, 0, 0.9, 0, 0.1, -0.4, 0.0, 0, 0))
    assert float(pose.v) == pytest.approx(-0.4, abs=1e-6)
    assert float(pose.x) == pytest.approx(-0.04, abs=1e-6) and float(pose.y) == pytest.approx(0.0, abs=1e-6)
