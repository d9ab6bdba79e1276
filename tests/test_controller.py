"""The robot's controller core: its stop rules, its hold timer and its virtual scan."""

import numpy as np
import pytest

from vtsrl.controller import Controller, virtual_scan


def constant_policy(duration=0.3, v=0.5, steering=-0.2):
    return lambda obs: np.tile([duration, v, steering], (len(obs), 1))


def test_the_controller_holds_the_policys_command_for_its_duration():
    c = Controller(constant_policy(0.3, 0.5, -2.0), goal=(1.2, 1.2))
    c.on_pose(0.0, -0.2, -0.5, 0.0, 0.0)
    d = c.decide(0.01)
    assert not d.stop and d.hold == pytest.approx(0.3) and d.v == 0.5
    assert d.steering == -1.0  # clipped to what the robot (and the env) executes
    c.on_pose(0.3, -0.1, -0.5, 0.0, 0.4)
    obs = c.decide(0.31).obs  # the previous command and duration are in the next observation
    assert obs[6] == pytest.approx((0.3 - 0.02) / 0.48) and list(obs[7:9]) == [0.5, -1.0]


@pytest.mark.parametrize(
    "pose,t,reason",
    [
        (None, 0.0, "no pose yet"),
        ((0.0, -0.2, -0.5, 0.0, 0.0), 0.5, "stale pose"),
        ((0.0, 1.5, 0.0, 0.0, 0.0), 0.0, "left the map"),
        ((0.0, 1.35, 1.35, 0.0, 0.0), 0.0, "left the map"),  # in the cut corner of the octagon
        ((0.0, 1.1, 1.15, 0.0, 0.0), 0.0, "goal reached"),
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
    c.on_pose(0.0, -0.2, -0.5, 0.0, 0.0)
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
