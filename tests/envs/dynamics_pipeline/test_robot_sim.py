"""The ground-truth robot: each documented difference from the nominal model, checked on its own."""

import dataclasses
import math

import numpy as np

from envs.dynamics_pipeline import robot_sim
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


def test_pose_is_the_ackermann_update_with_the_true_end_speed():
    rng = np.random.default_rng(0)
    n = 50
    state = {
        "x": rng.uniform(-1, 1, n),
        "y": rng.uniform(-1, 1, n),
        "theta": rng.uniform(-3, 3, n),
        "v": rng.uniform(-1, 1, n),
        "prev_cmd": rng.uniform(-1, 1, n),
    }
    dt, cmd, delta = rng.uniform(0.02, 0.5, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    out = robot_sim.robot_step(state, dt, cmd, delta, ROBOT)
    theta = state["theta"] + out["v"] / WHEELBASE_M * np.tan(delta) * dt
    np.testing.assert_allclose(out["x"], state["x"] + out["v"] * np.cos(theta) * dt, atol=1e-12)
    np.testing.assert_allclose(out["y"], state["y"] + out["v"] * np.sin(theta) * dt, atol=1e-12)


def test_dataset_size_continuity_noise_and_gap_to_nominal():
    data = robot_sim.generate(5_000, seed=1)
    assert len(data) == 5_000
    same = data.segment[1:] == data.segment[:-1]
    # One OptiTrack reading is both a row's NextPos and the next row's Pos.
    np.testing.assert_array_equal(data.next_pos[:-1][same], data.inputs[1:, :2][same])
    x = data.inputs
    assert x[:, 4].min() >= 0.02 and x[:, 4].max() <= 0.5
    assert np.abs(x[:, 5]).max() <= 1 and np.abs(x[:, 6]).max() <= 1
    # With the true end speed (the next row's measured speed), the Ackermann step reproduces the next
    # measured position up to tracking noise: residual std ~ sqrt(2) x 0.3 mm plus speed noise x dt.
    v_end = x[1:, 2][same]
    row = x[:-1][same]
    theta = row[:, 3] + v_end / WHEELBASE_M * np.tan(row[:, 6]) * row[:, 4]
    pred = row[:, :2] + (v_end * row[:, 4])[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    residual = np.linalg.norm(pred - data.next_pos[:-1][same], axis=1)
    assert np.sqrt(np.mean(residual**2)) < 1.5e-3
    # The nominal model (V_new = V_target) misses by centimetres.
    theta_n = row[:, 3] + row[:, 5] / WHEELBASE_M * np.tan(row[:, 6]) * row[:, 4]
    nominal = row[:, :2] + (row[:, 5] * row[:, 4])[:, None] * np.stack([np.cos(theta_n), np.sin(theta_n)], 1)
    nominal_rmse = np.sqrt(np.mean(np.sum((nominal - data.next_pos[:-1][same]) ** 2, axis=1)))
    assert nominal_rmse > 0.02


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
