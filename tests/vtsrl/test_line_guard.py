"""The controller's line guard: the distance from a move's pieces to the lines against dense
sampling, and the hold cut where a straight or turning arc would come within the margin of a line
(the cut point worked out by hand), and never where the robot only keeps its distance or drives away."""

import math

import numpy as np
import pytest

from vtsrl.controller import Controller, guarded_hold, piece_line_distances

WALL = np.array([[0.5, -1.0, 0.5, 1.0]])  # a line across the x axis at x = 0.5


def _dense_distance(p, segment, n=1001):
    """Least distance between two segments by sampling both densely (NumPy, independent of the code)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    a = p[None, :2] + t * (p[None, 2:] - p[None, :2])
    b = segment[None, :2] + t * (segment[None, 2:] - segment[None, :2])
    return float(np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)))


def test_piece_distances_match_dense_sampling():
    rng = np.random.default_rng(0)
    starts, ends = rng.uniform(-1, 1, (20, 2)), rng.uniform(-1, 1, (20, 2))
    lines = rng.uniform(-1, 1, (3, 4))
    got = piece_line_distances(starts, ends, lines)
    for i in range(20):
        want = min(_dense_distance(np.r_[starts[i], ends[i]], line) for line in lines)
        assert got[i] == pytest.approx(want, abs=3e-3), i
    assert np.any(got == 0.0) and np.any(got > 0.05)  # crossings and clear pieces both drawn


def test_a_hold_toward_a_line_ends_before_the_margin():
    # 0.29 m from the wall, 1 m/s for 0.5 s: pieces of 5 cm; the fifth (0.41-0.46) ends within 5 cm
    hold = guarded_hold((0.21, 0.0, 0.0), 0.5, 1.0, 0.0, 0.0, WALL, margin=0.05, min_hold=0.1)
    assert hold == pytest.approx(0.2)
    # a measured speed above the command counts (the motor keeps it): 2 m/s reach, 10 cm pieces
    # pieces [0.2 + 0.1 i, 0.3 + 0.1 i]: the third (i = 2) ends within 5 cm of x = 0.5
    assert guarded_hold((0.2, 0.0, 0.0), 0.5, 1.0, 0.0, 2.0, WALL, margin=0.05, min_hold=0.02) == pytest.approx(0.1)
    # nor under min_hold: 6 cm from the wall the first piece is already too close
    assert guarded_hold((0.44, 0.0, 0.0), 0.5, 1.0, 0.0, 0.0, WALL, margin=0.05, min_hold=0.1) == pytest.approx(0.1)


def test_a_line_the_robot_is_already_near_does_not_blunt_the_guard_for_another():
    # 3 cm above a line along the x axis (kept, not approached) and 0.3 m short of the wall ahead
    floor = np.array([[-1.0, -0.03, 1.0, -0.03]])
    both = np.concatenate([WALL, floor])
    alone = guarded_hold((0.21, 0.0, 0.0), 0.5, 1.0, 0.0, 0.0, WALL, margin=0.05, min_hold=0.02)
    assert (
        guarded_hold((0.21, 0.0, 0.0), 0.5, 1.0, 0.0, 0.0, both, margin=0.05, min_hold=0.02)
        == alone
        == pytest.approx(0.2)
    )


def test_a_robot_still_rolling_the_other_way_is_guarded_that_way():
    # moving forward at 0.8 m/s toward the wall, told to reverse slowly: the roll forward is checked
    ahead = guarded_hold((0.21, 0.0, 0.0), 0.5, -0.1, 0.0, 0.8, WALL, margin=0.05, min_hold=0.02)
    assert ahead < 0.5
    # reversing at 1 m/s with the wall behind, told to stop (v = 0): checked backwards
    behind = guarded_hold((0.79, 0.0, 0.0), 0.5, 0.0, 0.0, -1.0, WALL, margin=0.05, min_hold=0.02)
    assert behind == pytest.approx(0.2)  # as the wall ahead, mirrored


def test_a_turning_hold_is_cut_where_its_arc_nears_the_line():
    steering = 0.3
    radius = 0.204 / math.tan(steering)  # the Limo's wheelbase over tan(steering)
    hold = guarded_hold((0.0, 0.0, 0.0), 0.5, 1.0, steering, 0.0, WALL, margin=0.05, min_hold=0.02)
    # the arc's x after s metres is radius * sin(s / radius); the cut is at the start of the first
    # 5 cm piece whose far end is within 5 cm of x = 0.5
    s = np.arange(1, 11) * 0.05
    first = int(np.argmax(0.5 - radius * np.sin(s / radius) < 0.05))
    assert hold == pytest.approx(0.5 * first / 10) and 0.0 < hold < 0.5


@pytest.mark.parametrize(
    "pose, v, steering",
    [((0.47, -0.5, math.pi / 2), 1.0, 0.0), ((0.3, 0.0, 0.0), -1.0, 0.0), ((0.2, 0.0, 0.0), 0.1, 0.0)],
    ids=["along the line, 3 cm off", "reversing away", "slow: stops 5 cm short of the margin"],
)
def test_a_hold_that_keeps_its_distance_is_not_cut(pose, v, steering):
    assert guarded_hold(pose, 0.5, v, steering, 0.0, WALL, margin=0.05, min_hold=0.1) == 0.5


def test_the_controller_cuts_the_hold_only_with_the_guard_on_and_keeps_what_was_asked():
    def toward_the_right_region(obs):
        return np.tile([0.5, 1.0, 0.0], (len(obs), 1))

    plain = Controller(toward_the_right_region, goal=(1.2, 1.2))
    guarded = Controller(toward_the_right_region, goal=(1.2, 1.2), line_guard=0.05)
    for c in (plain, guarded):
        c.on_pose(0.0, 0.2, -0.7, 0.0)  # 0.3 m short of the lower right region's edge at x = 0.5
    assert plain.decide(0.0).hold == 0.5
    d = guarded.decide(0.0)
    assert d.asked_hold == 0.5 and d.hold == pytest.approx(0.2)  # as the wall above: the fifth piece
    assert guarded.last_duration == d.hold  # the next observation reports the hold driven


@pytest.mark.parametrize(
    "fields, message",
    [({"line_guard": -0.01}, r"line_guard -0.01; allowed: \[0, 0.3\]"),
     ({"line_guard": 0.05, "guard_min_hold": 0.9}, r"guard_min_hold 0.9: allowed \[d_min, d_max\]"),
     ({"line_guard": 0.05, "fixed_duration": 0.05}, r"line_guard 0.05: only for a policy that chooses its holds")],
)  # fmt: skip
def test_bad_guard_settings_name_the_field_and_the_allowed_values(fields, message):
    with pytest.raises(ValueError, match=message):
        Controller(lambda obs: obs, goal=(1.2, 1.2), **fields)
