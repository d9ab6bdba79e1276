"""The ground-truth robot: each documented difference from the nominal model, checked on its own."""

import dataclasses
import json
import math

import numpy as np
import pytest
from numpy_reference import arc_displacement

from envs.dynamics_pipeline import recording, robot_sim
from envs.limo.kinematics import GRAVITY, WHEELBASE_M

ROBOT = robot_sim.DEFAULT_ROBOT


def _state(n, v=0.0, prev_cmd=0.0, x=0.0, y=0.0):
    return {
        "x": np.full(n, x),
        "y": np.full(n, y),
        "theta": np.zeros(n),
        "v": np.full(n, v),
        "prev_cmd": np.full(n, prev_cmd),
    }


def test_friction_map_patches_and_soft_edges():
    carpet = ROBOT.patches[0]
    inside = ROBOT.friction(np.array([-0.8]), np.array([0.9]))
    assert abs(inside[0] - (ROBOT.base_friction + carpet.mu)) < 1e-9
    bare = ROBOT.friction(np.array([0.1]), np.array([0.1]))  # no patch there
    assert abs(bare[0] - ROBOT.base_friction) < 1e-9
    edge = ROBOT.friction(np.array([carpet.x1]), np.array([0.9]))  # on the patch's right edge
    assert abs(edge[0] - (ROBOT.base_friction + carpet.mu / 2)) < 1e-6
    assert robot_sim.SHIFTED_ROBOT.friction(np.array([-0.8]), np.array([0.9]))[0] != inside[0]


def test_motor_lag_matches_an_integrated_ode():
    """Closed form vs a fine Euler integration of dv/dt = (gain*cmd - tau*mu*g*sign - v) / tau."""
    dt, cmd, v0 = 0.3, 0.8, 0.1
    state = _state(1, v=v0, prev_cmd=cmd, x=0.1, y=0.1)  # prev_cmd = cmd: the dead time changes nothing
    v_end = robot_sim.robot_step(state, np.array([dt]), np.array([cmd]), np.array([0.0]), ROBOT)["v"][0]
    mu = ROBOT.friction(np.array([0.1]), np.array([0.1]))[0]
    v, h = v0, 1e-5
    for _ in range(int(round(dt / h))):
        v += h * (ROBOT.motor_gain * cmd - ROBOT.motor_tau * mu * GRAVITY - v) / ROBOT.motor_tau
    assert abs(v_end - v) < 1e-5
    assert v_end < cmd  # the lag and friction keep it short of the command


def test_response_depends_on_duration_and_dead_time():
    durations = np.array([0.01, 0.02, 0.1, 0.5, 3.0])
    n = len(durations)
    out = robot_sim.robot_step(_state(n, x=0.1, y=0.1), durations, np.ones(n), np.zeros(n), ROBOT)
    assert abs(out["v"][0]) < 1e-12  # shorter than the dead time: the new command has not arrived
    assert np.all(np.diff(out["v"]) > 0)
    mu = ROBOT.friction(np.array([0.1]), np.array([0.1]))[0]
    assert abs(out["v"][-1] - (ROBOT.motor_gain - ROBOT.motor_tau * mu * GRAVITY)) < 1e-4  # steady state
    # Within the dead time the previous command still drives.
    carried = robot_sim.robot_step(
        _state(1, prev_cmd=1.0, x=0.1, y=0.1), np.array([0.01]), np.array([0.0]), np.zeros(1), ROBOT
    )["v"][0]
    assert carried > 0.01


def _integrated(state, dt, cmd, delta, robot, h=1e-5):
    """One robot's hold by a fine Euler integration of the continuous model (uniform floor): the
    previous command for the dead time, then cmd; steering at once."""
    x, y, theta, v = (float(state[k][0]) for k in ("x", "y", "theta", "v"))
    mu = robot.base_friction
    for k in range(int(round(dt / h))):
        command = float(state["prev_cmd"][0]) if k * h < robot.dead_time else cmd
        drive = robot.motor_gain * command
        setpoint = math.copysign(max(abs(drive) - robot.motor_tau * mu * GRAVITY, 0.0), drive)
        v += h * (setpoint - v) / robot.motor_tau
        theta += h * v / WHEELBASE_M * math.tan(delta)
        x, y = x + h * v * math.cos(theta), y + h * v * math.sin(theta)
    return x, y, theta, v


@pytest.mark.parametrize(
    "dt,cmd,delta,v0,prev", [(0.4, 0.9, 0.8, 0.0, 0.0), (0.25, -0.6, -0.5, 0.3, 0.5), (0.03, 1.0, 1.0, 0.6, 0.6)]
)
def test_a_hold_follows_the_continuous_model(dt, cmd, delta, v0, prev):
    """Catches the pose moved by one Euler step (along the end heading, at the end speed), the
    arc's length taken as end speed x dt instead of the lagging speed's integral, or the dead time
    ignored: against a fine integration of the continuous model."""
    robot = dataclasses.replace(ROBOT, patches=())
    state = _state(1, v=v0, prev_cmd=prev, x=0.1, y=-0.2)
    state["theta"] = np.array([0.7])
    out = robot_sim.robot_step(state, dt, cmd, delta, robot)
    x, y, theta, v = _integrated(state, dt, cmd, delta, robot)
    assert abs(out["x"][0] - x) < 2e-5 and abs(out["y"][0] - y) < 2e-5
    assert abs(out["theta"][0] - theta) < 1e-4 and abs(out["v"][0] - v) < 1e-4


def test_the_tracker_sees_every_piece_of_a_hold():
    seen = []
    robot_sim.robot_step(
        _state(1), 0.237, 0.5, 0.2, ROBOT, seen=lambda a, t, s: seen.append(float(t[0])) if a[0] else None
    )
    assert seen[-1] == pytest.approx(0.237) and np.all(np.diff(seen) > 0)
    assert np.diff([0.0] + seen).max() <= robot_sim.MAX_PIECE_S + 1e-12


def test_dataset_size_continuity_noise_and_gap_to_nominal():
    data = robot_sim.generate(5_000, seed=1)
    assert len(data) == 5_000
    same = data.segment[1:] == data.segment[:-1]
    # One tracker reading is both a row's NextPos and the next row's Pos.
    np.testing.assert_array_equal(data.next_pos[:-1][same], data.inputs[1:, :2][same])
    x = data.inputs
    assert x[:, 4].min() >= 0.02 and x[:, 4].max() <= 0.5
    assert np.abs(x[:, 5]).max() <= 1 and np.abs(x[:, 6]).max() <= 1
    # With the interval's mean speed (the next row's V) the arc of the env's step lands on the next
    # tracked position up to the tracking noise (sqrt(2) x 0.3 mm per axis, and the speed's error).
    v_mean, row = x[1:, 2][same], x[:-1][same]
    dx, dy = arc_displacement(row[:, 3], v_mean * row[:, 4], np.tan(row[:, 6]) / WHEELBASE_M)
    residual = np.linalg.norm(row[:, :2] + np.stack([dx, dy], 1) - data.next_pos[:-1][same], axis=1)
    assert np.sqrt(np.mean(residual**2)) < 1.5e-3
    # The nominal model (the commanded speed for the whole hold) misses by centimetres.
    dx, dy = arc_displacement(row[:, 3], row[:, 5] * row[:, 4], np.tan(row[:, 6]) / WHEELBASE_M)
    nominal = np.linalg.norm(row[:, :2] + np.stack([dx, dy], 1) - data.next_pos[:-1][same], axis=1)
    assert np.sqrt(np.mean(nominal**2)) > 0.02


def test_the_rows_are_those_of_the_recording_a_recorder_makes():
    drive = robot_sim.generate_recording(700, seed=6, num_robots=3)
    rows = robot_sim.generate(700, seed=6, num_robots=3)
    again = recording.rows(drive)
    assert len(rows) == 700
    np.testing.assert_array_equal(rows.inputs, again.inputs)
    np.testing.assert_array_equal(rows.next_pos, again.next_pos)
    # commands at the tracker's rate or faster between them, each hold's end a tracked pose
    assert np.diff(drive.poses[:, 0]).max() <= robot_sim._Tracker.GAP_S + 0.02
    assert np.all(np.isin(np.round(drive.commands[:, 0], 9), np.round(drive.poses[:, 0], 9)))


def test_tracking_noise_level_and_shifted_variant():
    quiet = dataclasses.replace(ROBOT, position_noise=0.0, heading_noise=0.0, speed_noise=0.0)
    # Same seed, so same trajectories in the draw order; only noise is added on top.
    a = robot_sim.generate(2_000, seed=2, robot=ROBOT)
    b = robot_sim.generate(2_000, seed=2, robot=quiet)
    diff = (a.inputs[:, :2] - b.inputs[:, :2]).ravel()
    assert 0.2e-3 < diff.std() < 0.5e-3
    shifted = robot_sim.SHIFTED_ROBOT
    assert (shifted.motor_tau, shifted.motor_gain, shifted.dead_time) != (
        ROBOT.motor_tau,
        ROBOT.motor_gain,
        ROBOT.dead_time,
    )
    assert math.isclose(ROBOT.position_noise, 0.0003)


def test_a_robot_file_round_trips_and_a_bad_one_is_refused_naming_the_field(tmp_path):
    path = tmp_path / "lab.json"
    robot_sim.write_robot(path, robot_sim.SHIFTED_ROBOT)
    assert robot_sim.load_robot(str(path)) == robot_sim.SHIFTED_ROBOT
    assert robot_sim.load_robot("default") == ROBOT
    faults = [
        ({"motor_tau": -0.1}, "motor_tau = -0.1; allowed: 0.001 to 1.0"),
        ({"motor_gain": "fast"}, "motor_gain must be a number"),
        ({"wheels": 4}, r"unknown field\(s\) \['wheels'\]"),
        ({"patches": [{"x0": 1, "y0": 0, "x1": 0, "y1": 1, "mu": 0.1}]}, r"patches\[0\]: x0 = 1.0 must be below x1"),
        ({"patches": [{"x0": 0, "y0": 0, "x1": 1, "y1": 1}]}, r"patches\[0\] must be an object with exactly"),
    ]
    for raw, message in faults:
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(raw))
        with pytest.raises(robot_sim.RobotError, match=message):
            robot_sim.load_robot(str(bad))
    with pytest.raises(robot_sim.RobotError, match="neither a robot's name"):
        robot_sim.load_robot("carpet")


def test_a_random_robot_lies_between_the_named_two():
    a, b = robot_sim.random_robot(1), robot_sim.random_robot(2)
    assert a != b and a == robot_sim.random_robot(1)
    for name in ("base_friction", "motor_tau", "motor_gain", "dead_time"):
        low, high = sorted((getattr(ROBOT, name), getattr(robot_sim.SHIFTED_ROBOT, name)))
        assert low <= getattr(a, name) <= high
    assert robot_sim.robot_from_dict(robot_sim.robot_to_dict(a)) == a
