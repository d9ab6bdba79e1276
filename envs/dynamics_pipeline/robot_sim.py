"""A ground-truth "robot" for the dynamics model: no real Limo data is available here.

It differs from the nominal model (mu_k = 0, P = 0, i.e. V_new = V_target) in exactly these
documented ways, and in no other:

1. Floor friction that varies over regions: mu(x, y) is a base value plus rectangular patches
   (carpet, tape, a worn lane) with soft edges `edge_width` wide.
2. A motor whose response lags the command and depends on the duration: the speed follows a
   first-order loop with time constant `motor_tau` toward `motor_gain * command`, and friction
   offsets the loop's set point by motor_tau * mu * g against the commanded direction (so the robot
   settles short of the command, more so on high-friction floor). A new command takes effect only
   after `dead_time`; until then the previous command still drives. Short durations therefore
   reach little of a new command, long ones nearly the steady state.
3. Tracking noise like OptiTrack's (< 0.5 mm): Gaussian noise of `position_noise` per axis on every
   recorded position, plus small noise on the recorded heading and speed.

The pose is integrated with the paper's Ackermann update using the robot's true end speed, so the
rows are what the nominal integrator would produce with the right V_new: a perfect (mu_k, P) of the
learned model can reproduce the robot up to the tracking noise, and every gap between the nominal
model and the robot is one of the three items above.

`SHIFTED_ROBOT` is another floor and other motor constants, for fine-tuning.
Everything is vectorised over robots in NumPy (data generation runs once, on the host).
"""

import dataclasses
import math

import numpy as np

from envs.dynamics_pipeline import dynamics_data
from envs.limo.kinematics import GRAVITY, WHEELBASE_M


@dataclasses.dataclass(frozen=True)
class FloorPatch:
    x0: float
    y0: float
    x1: float
    y1: float
    mu: float  # friction added to the base inside the patch


@dataclasses.dataclass(frozen=True)
class RobotParams:
    base_friction: float = 0.02
    patches: tuple = (
        FloorPatch(-1.5, 0.2, -0.2, 1.5, 0.05),  # carpet, upper left
        FloorPatch(0.3, -1.5, 1.5, -0.2, 0.025),  # rubber mat, lower right
        FloorPatch(-0.4, -0.9, 0.4, -0.1, -0.012),  # polished lane through the start pocket
    )
    edge_width: float = 0.03  # m, width of the soft patch edges
    motor_tau: float = 0.12  # s
    motor_gain: float = 0.92
    dead_time: float = 0.015  # s
    position_noise: float = 0.0003  # m, std per axis (OptiTrack: < 0.5 mm)
    heading_noise: float = 0.002  # rad, std
    speed_noise: float = 0.002  # m/s, std of the recorded speed

    def friction(self, x, y):
        mu = np.full(np.shape(x), self.base_friction)
        s = self.edge_width / 4.0  # logistic scale: the edge goes from 12 % to 88 % over edge_width
        for p in self.patches:
            inside = (
                _sigmoid((x - p.x0) / s)
                * _sigmoid((p.x1 - x) / s)
                * _sigmoid((y - p.y0) / s)
                * _sigmoid((p.y1 - y) / s)
            )
            mu = mu + p.mu * inside
        return np.maximum(mu, 0.0)


DEFAULT_ROBOT = RobotParams()
SHIFTED_ROBOT = RobotParams(
    base_friction=0.035,
    patches=(
        FloorPatch(-1.5, -1.5, -0.3, -0.2, 0.04),
        FloorPatch(0.0, 0.3, 1.5, 1.5, 0.03),
        FloorPatch(-0.5, 0.5, 0.5, 1.5, -0.02),
    ),
    motor_tau=0.2,
    motor_gain=0.85,
    dead_time=0.03,
)


def _sigmoid(z):
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _settle(v0, command, duration, mu, robot: RobotParams):
    """Speed after `duration` of the first-order motor loop driving toward `command` on friction mu."""
    drive = robot.motor_gain * command
    offset = robot.motor_tau * mu * GRAVITY
    # Friction opposes the commanded direction; a command too weak to beat it settles at rest.
    setpoint = np.sign(drive) * np.maximum(np.abs(drive) - offset, 0.0)
    return setpoint + (v0 - setpoint) * np.exp(-duration / robot.motor_tau)


def robot_step(state: dict, dt, v_cmd, delta, robot: RobotParams) -> dict:
    """One control period for N robots. state: x, y, theta, v, prev_cmd (arrays (N,))."""
    mu = robot.friction(state["x"], state["y"])
    lag = np.minimum(dt, robot.dead_time)
    v_mid = _settle(state["v"], state["prev_cmd"], lag, mu, robot)
    v_end = _settle(v_mid, v_cmd, dt - lag, mu, robot)
    theta = state["theta"] + (v_end / WHEELBASE_M) * np.tan(delta) * dt
    return {
        "x": state["x"] + v_end * np.cos(theta) * dt,
        "y": state["y"] + v_end * np.sin(theta) * dt,
        "theta": theta,
        "v": v_end,
        "prev_cmd": np.asarray(v_cmd, float),
    }


def _wrap(a):
    return np.mod(a + math.pi, 2.0 * math.pi) - math.pi


def _fresh(rng, n):
    """Start poses: a third at the env's start (facing the pocket's opening), the rest anywhere."""
    at_start = rng.random(n) < 1.0 / 3.0
    x = np.where(at_start, -0.2 + rng.uniform(-0.05, 0.05, n), rng.uniform(-1.2, 1.2, n))
    y = np.where(at_start, -0.5 + rng.uniform(-0.05, 0.05, n), rng.uniform(-1.2, 1.2, n))
    theta = np.where(at_start, rng.uniform(-0.1, 0.1, n), rng.uniform(-math.pi, math.pi, n))
    zero = np.zeros(n)
    return {"x": x, "y": y, "theta": theta, "v": zero, "prev_cmd": zero.copy()}


def _durations(rng, n):
    """Half uniform on [0.02, 0.5] s, half log-uniform so short control periods are well covered."""
    log_uniform = np.exp(rng.uniform(math.log(0.02), math.log(0.5), n))
    return np.where(rng.random(n) < 0.5, rng.uniform(0.02, 0.5, n), log_uniform)


def generate(
    num_rows: int, seed: int, robot: RobotParams = DEFAULT_ROBOT, num_robots: int = 64
) -> dynamics_data.DynamicsData:
    """`num_rows` recorded rows of mixed random and goal-seeking driving.

    `num_robots` robots drive in parallel; each robot's rows are consecutive in the result. An
    episode ends after a random 20-300 steps or when the robot leaves the floor (|x| or |y| > 1.45);
    the next starts at rest at a fresh pose. Per episode a random share (10-90 %) of the steps are
    uniformly random actions, the rest drive toward a random goal (a new one when within 0.15 m).
    """
    rng = np.random.default_rng(seed)
    n = num_robots
    steps = -(-num_rows // n)
    state = _fresh(rng, n)
    goal = rng.uniform(-1.2, 1.2, (n, 2))
    p_random = rng.uniform(0.1, 0.9, n)
    left = rng.integers(20, 301, n)
    episode = np.arange(n)
    next_episode = n
    meas = lambda s: (s["x"] + rng.normal(0, robot.position_noise, n), s["y"] + rng.normal(0, robot.position_noise, n))
    mx, my = meas(state)
    cols = {
        k: np.empty((steps, n))
        for k in ("x", "y", "v", "yaw_rate", "dt", "v_cmd", "delta", "next_x", "next_y", "heading", "episode")
    }
    prev_delta = np.zeros(n)
    for t in range(steps):
        dt = _durations(rng, n)
        to_goal = goal - np.stack([state["x"], state["y"]], axis=1)
        dist = np.linalg.norm(to_goal, axis=1)
        err = _wrap(np.arctan2(to_goal[:, 1], to_goal[:, 0]) - state["theta"])
        seek_v = np.clip(1.2 * dist, 0.15, 1.0) * np.where(np.cos(err) > 0, 1.0, 0.3)
        seek_v = np.clip(seek_v * rng.uniform(0.6, 1.1, n), -1.0, 1.0)
        seek_delta = np.clip(1.5 * err + rng.normal(0, 0.1, n), -1.0, 1.0)
        random = rng.random(n) < p_random
        v_cmd = np.where(random, rng.uniform(-1, 1, n), seek_v)
        delta = np.where(random, rng.uniform(-1, 1, n), seek_delta)

        cols["x"][t], cols["y"][t] = mx, my
        cols["heading"][t] = _wrap(state["theta"] + rng.normal(0, robot.heading_noise, n))
        cols["v"][t] = state["v"] + rng.normal(0, robot.speed_noise, n)
        cols["yaw_rate"][t] = state["v"] / WHEELBASE_M * np.tan(prev_delta)
        cols["dt"][t], cols["v_cmd"][t], cols["delta"][t] = dt, v_cmd, delta
        cols["episode"][t] = episode

        state = robot_step(state, dt, v_cmd, delta, robot)
        state["theta"] = _wrap(state["theta"])
        prev_delta = delta
        mx, my = meas(state)
        cols["next_x"][t], cols["next_y"][t] = mx, my

        # Goals reached get replaced; finished episodes restart at rest somewhere else.
        reached = np.linalg.norm(goal - np.stack([state["x"], state["y"]], axis=1), axis=1) < 0.15
        goal = np.where(reached[:, None], rng.uniform(-1.2, 1.2, (n, 2)), goal)
        left = left - 1
        done = (left <= 0) | (np.abs(state["x"]) > 1.45) | (np.abs(state["y"]) > 1.45)
        if done.any():
            fresh = _fresh(rng, n)
            state = {k: np.where(done, fresh[k], state[k]) for k in state}
            goal = np.where(done[:, None], rng.uniform(-1.2, 1.2, (n, 2)), goal)
            p_random = np.where(done, rng.uniform(0.1, 0.9, n), p_random)
            left = np.where(done, rng.integers(20, 301, n), left)
            k = int(done.sum())
            episode = episode.copy()
            episode[done] = np.arange(next_episode, next_episode + k)
            next_episode += k
            prev_delta = np.where(done, 0.0, prev_delta)
            fx, fy = meas(state)
            mx, my = np.where(done, fx, mx), np.where(done, fy, my)

    flat = {k: v.T.reshape(-1)[:num_rows] for k, v in cols.items()}  # robot by robot
    inputs = np.stack(
        [flat["x"], flat["y"], flat["v"], flat["heading"], flat["dt"], flat["v_cmd"], flat["delta"]], axis=1
    )
    # Renumber episodes in order of appearance so the column is increasing.
    _, first = np.unique(flat["episode"], return_index=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    episode_ids = rank[np.searchsorted(np.unique(flat["episode"]), flat["episode"])]
    return dynamics_data.DynamicsData(
        inputs=inputs,
        next_pos=np.stack([flat["next_x"], flat["next_y"]], axis=1),
        yaw_rate=flat["yaw_rate"],
        segment=episode_ids.astype(np.int64),
    )
