"""The robot's controller core: its stop rules, its hold timer and its virtual scan."""

import numpy as np
import pytest

from vtsrl.controller import Controller, hold_speed, scan_points, virtual_scan


def constant_policy(duration=0.3, v=0.5, steering=-0.2):
    return lambda obs: np.tile([duration, v, steering], (len(obs), 1))


def test_the_controller_holds_the_policys_command_for_its_duration():
    c = Controller(constant_policy(0.3, 0.5, -2.0), goal=(1.2, 1.2))
    c.on_pose(0.0, -0.2, -0.5, 0.0)
    d = c.decide(0.01)
    assert not d.stop and d.hold == pytest.approx(0.3) and d.v == 0.5
    assert d.steering == -1.0  # clipped to what the robot (and the env) executes
    assert d.obs[4] == 0.0  # from rest, as the env's reset
    c.on_pose(0.3, -0.1, -0.5, 0.0)
    obs = c.decide(0.31).obs  # the previous command and duration are in the next observation
    assert obs[6] == pytest.approx((0.3 - 0.02) / 0.48) and list(obs[7:9]) == [0.5, -1.0]
    assert obs[4] == pytest.approx(0.1 / 0.3)  # 10 cm straight ahead between the two decisions' poses


@pytest.mark.parametrize(
    "pose,t,reason",
    [
        (None, 0.0, "no pose yet"),
        ((0.0, -0.2, -0.5, 0.0), 0.5, "stale pose"),
        ((0.0, 1.5, 0.0, 0.0), 0.0, "left the map"),
        ((0.0, 1.35, 1.35, 0.0), 0.0, "left the map"),  # in the cut corner of the octagon
        ((0.0, 1.1, 1.15, 0.0), 0.0, "goal reached"),
    ],
)
def test_the_controller_stops_the_robot(pose, t, reason):
    c = Controller(constant_policy(), goal=(1.2, 1.2), max_pose_age=0.2)
    if pose is not None:
        c.on_pose(*pose)
    d = c.decide(t)
    assert d.stop and d.reason.startswith(reason) and d.v == 0.0


def test_a_fixed_rate_policy_holds_the_fixed_duration():
    c = Controller(lambda obs: np.tile([0.4, 0.1], (len(obs), 1)), goal=(1.2, 1.2), fixed_duration=0.05)
    c.on_pose(0.0, -0.2, -0.5, 0.0)
    d = c.decide(0.0)
    assert (d.hold, d.v, d.steering) == (0.05, 0.4, 0.1)


def test_the_virtual_scan_matches_the_envs_lidar():
    import jax.numpy as jnp

    from envs.limo import geometry, map_data

    segments = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
    rng = np.random.default_rng(0)
    for x, y, heading in zip(rng.uniform(-1.3, 1.3, 40), rng.uniform(-1.3, 1.3, 40), rng.uniform(-4, 4, 40)):
        env_points = geometry.lidar_points(jnp.asarray([x, y], jnp.float32), jnp.float32(heading), 20, segments, 4.0)
        np.testing.assert_allclose(virtual_scan(x, y, heading), np.asarray(env_points), atol=2e-5)


def _laser_scan(x, y, heading, beams=360, angle_min=-np.pi):
    """The ranges a 360-beam lidar at the pose would return on the map: beam i along heading +
    angle_min + i 2 pi / beams, each the first ray of a virtual scan turned to that direction."""
    increment = 2.0 * np.pi / beams
    ranges = []
    for i in range(beams):
        point = virtual_scan(x, y, heading + angle_min + i * increment)[0]
        ranges.append(np.hypot(point[0] - x, point[1] - y))
    return np.asarray(ranges), angle_min, increment


def test_a_real_scan_gives_the_observation_the_virtual_scan_gives():
    rng = np.random.default_rng(1)
    for x, y, heading in zip(rng.uniform(-1.3, 1.3, 5), rng.uniform(-1.3, 1.3, 5), rng.uniform(-4, 4, 5)):
        ranges, angle_min, increment = _laser_scan(x, y, heading)
        points = scan_points(x, y, heading, ranges, angle_min, increment, range_max=12.0)
        np.testing.assert_allclose(points, virtual_scan(x, y, heading), atol=1e-9)


def test_a_beam_without_a_return_reports_the_point_at_the_lidars_range():
    ranges, angle_min, increment = _laser_scan(0.0, 0.0, 0.0)
    ray_3 = int(round((3 * 2 * np.pi / 20 - angle_min) / increment))  # the beam ray 3 reads
    ranges[ray_3], ranges[ray_3 + 180 - 360] = np.inf, 20.0  # no return; beyond range_max (ray 13)
    points = scan_points(0.0, 0.0, 0.0, ranges, angle_min, increment, range_max=12.0)
    for ray in (3, 13):
        angle = ray * 2 * np.pi / 20
        np.testing.assert_allclose(points[ray], [4.0 * np.cos(angle), 4.0 * np.sin(angle)], atol=1e-12)


def _integrated_arc(x, y, heading, speed, steering, dt, steps=20_000):
    """The pose after dt at a constant speed and steering, by a fine Euler integration of the
    bicycle model (independent of the closed forms under test), and the poses along the way."""
    from envs.limo.kinematics import WHEELBASE_M

    h, along = dt / steps, []
    for _ in range(steps):
        heading += speed / WHEELBASE_M * np.tan(steering) * h
        x, y = x + speed * np.cos(heading) * h, y + speed * np.sin(heading) * h
        along.append((x, y, heading))
    return np.asarray(along)


@pytest.mark.parametrize("speed,steering,dt", [(0.6, 0.0, 0.3), (0.8, 0.7, 0.4), (-0.5, -0.9, 0.35), (0.05, 0.3, 0.02)])
def test_the_speed_of_a_hold_comes_back_from_its_end_poses(speed, steering, dt):
    """Catches a chord taken for the arc (the speed short by the sinc), the sign of a reversing
    hold lost, or the mean heading taken at the start."""
    path = _integrated_arc(0.1, -0.2, 0.4, speed, steering, dt)
    end = path[-1]
    got = hold_speed((0.1, -0.2), 0.4, end[:2], end[2] - 0.4, dt)
    assert got == pytest.approx(speed, rel=1e-3)


def test_the_controller_measures_a_hold_through_a_turn_of_more_than_half_a_circle():
    """Between two decisions the robot turns by 3.6 rad: the heading change must be summed over the
    tracker's poses (the end poses alone give it modulo 2 pi), or the observed speed comes out wrong."""
    c = Controller(constant_policy(0.5, 1.0, 1.0), goal=(1.2, 1.2))
    c.on_pose(0.0, -0.2, -0.5, 0.0)
    d = c.decide(0.0)
    path = _integrated_arc(-0.2, -0.5, 0.0, 0.95, 1.0, d.hold)
    assert path[-1, 2] > np.pi  # more than half a circle
    for k in range(0, len(path), 200):  # a tracker at 100 Hz or so
        c.on_pose((k + 1) * d.hold / len(path), *path[k][:2], (path[k][2] + np.pi) % (2 * np.pi) - np.pi)
    c.on_pose(d.hold, *path[-1][:2], (path[-1][2] + np.pi) % (2 * np.pi) - np.pi)
    assert c.decide(d.hold).obs[4] == pytest.approx(0.95, rel=1e-3)


def test_the_controller_follows_the_map_it_is_given():
    """On the hallway (4 x 2.4 m), (1.8, 0.0) is inside the map though outside the paper's, and the
    virtual scan sees the hallway's lines: from (-1.5, -0.7) facing +x the box at x = -0.3 is 1.2 m
    ahead (a hand computation), where on the paper's map that ray meets another line."""
    from envs.limo.arena import resolve_arena

    hallway = resolve_arena("hallway")
    c = Controller(constant_policy(), goal=(1.5, 0.7), arena=hallway)
    c.on_pose(0.0, 1.8, 0.0, 0.0)
    assert not c.decide(0.0).stop
    c.on_pose(0.0, 2.1, 0.0, 0.0)
    assert c.decide(0.0).reason == "left the map"
    ahead = virtual_scan(-1.5, -0.7, 0.0, hallway.all_segments)[0]
    assert np.hypot(ahead[0] + 1.5, ahead[1] + 0.7) == pytest.approx(1.2, abs=1e-5)
    paper_ahead = virtual_scan(-1.5, -0.7, 0.0)[0]
    assert np.hypot(paper_ahead[0] + 1.5, paper_ahead[1] + 0.7) != pytest.approx(1.2, abs=1e-3)
