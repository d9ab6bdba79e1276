"""A ground-truth "robot" for the dynamics model: no real Limo data is available here.

It moves continuously, as a robot does, and differs from the nominal model (mu_k = 0, P = 0:
the commanded speed at once, for the whole hold) in exactly these documented ways:

1. Floor friction that varies over regions: mu(x, y) is a base value plus rectangular patches
   (carpet, tape, a worn lane) with soft edges `edge_width` wide.
2. A motor whose response lags the command: the speed follows a first-order loop with time
   constant `motor_tau` toward `motor_gain * command`, and friction offsets the loop's set point by
   motor_tau * mu * g against the commanded direction (so the robot settles short of the command,
   more so on high-friction floor). A new command takes effect only after `dead_time`; until then
   the previous command still drives. Short holds therefore reach little of a new command, long
   ones nearly the steady state.
3. Tracking noise like OptiTrack's (< 0.5 mm): Gaussian noise of `position_noise` per axis on every
   tracked position, `heading_noise` on the tracked heading and `speed_noise` on the odometry's.

Between decisions the robot is integrated in pieces of at most `MAX_PIECE_S`, each exact for its
motor loop (the speed's exponential and the distance it covers in closed form) and its path (an arc
of curvature tan(delta) / L, steering being instant), with the friction of the piece's start: the
path of a hold is the arc the env's step drives (`envs.limo.kinematics`), and its arc length is the
integral of the lagging speed. A learned (mu_k, P) that gives the hold's mean speed therefore
reproduces the robot up to the tracking noise and the friction's change within a hold.

A robot's constants come by name (`default`, `shifted`: another floor and motor for fine-tuning)
or from a JSON file of the same fields (`load_robot`, checked with messages that name the field).
Everything is vectorised over robots in NumPy (data generation runs once, on the host).
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from envs.limo.arc import GRAVITY, WHEELBASE_M, arc_end

MAX_PIECE_S = 0.01  # the longest piece a hold is integrated in (a tracker at 100 Hz sees each piece end)
START_HEADING_NOISE = 0.1  # rad: a start heading's noise, as the env's default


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
    speed_noise: float = 0.002  # m/s, std of the odometry's speed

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
ROBOTS = {"default": DEFAULT_ROBOT, "shifted": SHIFTED_ROBOT}

# What a robot file may hold: each constant's allowed range (a Limo on a lab floor, with room)
RANGES = {
    "base_friction": (0.0, 0.2),
    "edge_width": (1e-3, 0.5),
    "motor_tau": (1e-3, 1.0),
    "motor_gain": (0.3, 1.5),
    "dead_time": (0.0, 0.2),
    "position_noise": (0.0, 0.05),
    "heading_noise": (0.0, 0.2),
    "speed_noise": (0.0, 0.2),
}
PATCH_MU_RANGE = (-0.2, 0.5)


class RobotError(ValueError):
    """A robot description that cannot be used; the message names the field and what it allows."""


def robot_to_dict(robot: RobotParams) -> dict:
    return dataclasses.asdict(robot) | {"patches": [dataclasses.asdict(p) for p in robot.patches]}


def robot_from_dict(raw, source: str = "robot") -> RobotParams:
    """A RobotParams from a dict of its fields (missing ones take the default robot's); RobotError
    naming the field otherwise."""
    if not isinstance(raw, dict):
        raise RobotError(f"{source}: a robot is a JSON object of its constants, got {type(raw).__name__}")
    allowed = {f.name for f in dataclasses.fields(RobotParams)}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise RobotError(f"{source}: unknown field(s) {unknown}; allowed: {sorted(allowed)}")
    values = {}
    for name, (low, high) in RANGES.items():
        if name in raw:
            values[name] = _number(raw[name], f"{source}: {name}", low, high)
    if "patches" in raw:
        if not isinstance(raw["patches"], list):
            raise RobotError(f"{source}: patches must be a list of {{x0, y0, x1, y1, mu}} objects")
        values["patches"] = tuple(_patch(p, f"{source}: patches[{i}]") for i, p in enumerate(raw["patches"]))
    return dataclasses.replace(DEFAULT_ROBOT, **values)


def _number(value, where: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RobotError(f"{where} must be a number in [{low}, {high}], got {value!r}")
    if not low <= value <= high:
        raise RobotError(f"{where} = {value}; allowed: {low} to {high}")
    return float(value)


def _patch(raw, where: str) -> FloorPatch:
    keys = {"x0", "y0", "x1", "y1", "mu"}
    if not isinstance(raw, dict) or set(raw) != keys:
        got = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise RobotError(f"{where} must be an object with exactly {sorted(keys)}, got {got}")
    corners = {k: _number(raw[k], f"{where}.{k}", -10.0, 10.0) for k in ("x0", "y0", "x1", "y1")}
    for a, b in (("x0", "x1"), ("y0", "y1")):
        if corners[a] >= corners[b]:
            raise RobotError(f"{where}: {a} = {corners[a]} must be below {b} = {corners[b]}")
    return FloorPatch(**corners, mu=_number(raw["mu"], f"{where}.mu", *PATCH_MU_RANGE))


def load_robot(spec) -> RobotParams:
    """A robot by name (`default`, `shifted`) or from a JSON file of its constants."""
    if isinstance(spec, RobotParams):
        return spec
    if spec in ROBOTS:
        return ROBOTS[spec]
    path = Path(spec)
    if not path.is_file():
        raise RobotError(f"robot {spec!r}: neither a robot's name ({', '.join(ROBOTS)}) nor a robot file (JSON)")
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise RobotError(f"{path}: not a readable JSON robot file ({error})") from error
    return robot_from_dict(raw, str(path))


def write_robot(path, robot: RobotParams) -> None:
    Path(path).write_text(json.dumps(robot_to_dict(robot), indent=2) + "\n")


def random_robot(seed: int) -> RobotParams:
    """A robot whose floor and motor are drawn from the span of the named two (their constants'
    ranges, three patches anywhere on the map): for checking that nothing is tuned to either."""
    rng = np.random.default_rng(seed)
    between = lambda a, b: float(rng.uniform(min(a, b), max(a, b)))  # noqa: E731
    patches = []
    for _ in range(3):
        x0, y0 = rng.uniform(-1.5, 0.7, 2)
        w, h = rng.uniform(0.6, 1.5, 2)
        patches.append(FloorPatch(float(x0), float(y0), float(min(x0 + w, 1.5)), float(min(y0 + h, 1.5)),
                                  float(rng.uniform(-0.02, 0.05))))  # fmt: skip
    d, s = DEFAULT_ROBOT, SHIFTED_ROBOT
    return RobotParams(
        base_friction=between(d.base_friction, s.base_friction),
        patches=tuple(patches),
        motor_tau=between(d.motor_tau, s.motor_tau),
        motor_gain=between(d.motor_gain, s.motor_gain),
        dead_time=between(d.dead_time, s.dead_time),
    )


def _sigmoid(z):
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _pieces(duration, max_piece: float) -> np.ndarray:
    return np.maximum(1, np.ceil(np.asarray(duration) / max_piece - 1e-9)).astype(int)


def _drive(state: dict, duration, command, delta, robot: RobotParams, max_piece: float, seen=None) -> dict:
    """`duration` (per robot) under one motor command and steering, in equal pieces of at most
    `max_piece`, each exact for the motor loop and the arc; `seen(active, elapsed, state)` is told
    each piece's end."""
    duration = np.broadcast_to(np.asarray(duration, np.float64), np.shape(state["x"]))
    pieces = _pieces(duration, max_piece)
    h = duration / pieces
    kappa = np.tan(delta) / WHEELBASE_M
    drive = robot.motor_gain * np.asarray(command, np.float64)
    x, y, theta, v = state["x"], state["y"], state["theta"], state["v"]
    for k in range(int(pieces.max(initial=1))):
        active = k < pieces
        step = np.where(active, h, 0.0)
        # Friction opposes the commanded direction; a command too weak to beat it settles at rest.
        offset = robot.motor_tau * robot.friction(x, y) * GRAVITY
        setpoint = np.sign(drive) * np.maximum(np.abs(drive) - offset, 0.0)
        decay = np.exp(-step / robot.motor_tau)
        length = setpoint * step + (v - setpoint) * robot.motor_tau * (1.0 - decay)
        v = setpoint + (v - setpoint) * decay
        turn = kappa * length
        x, y = arc_end(x, y, theta, length, turn)
        theta = theta + turn
        if seen is not None:
            seen(active, (k + 1) * h, dict(state, x=x, y=y, theta=theta, v=v))
    return dict(state, x=x, y=y, theta=theta, v=v)


def robot_step(
    state: dict, dt, v_cmd, delta, robot: RobotParams, max_piece: float = MAX_PIECE_S, seen=None, command_age=0.0
) -> dict:
    """dt of holding (v_cmd, delta) for N robots. state: x, y, theta, v (the true speed), prev_cmd
    (arrays (N,)). The previous command drives until v_cmd is `dead_time` old (it is `command_age`
    old at the start: 0 for a new command), then v_cmd; `seen(active, elapsed, state)` is told each
    piece's end (elapsed from the start)."""
    dt = np.asarray(dt, np.float64)
    lag = np.clip(robot.dead_time - np.asarray(command_age, np.float64), 0.0, dt)
    early = None if seen is None else (lambda active, t, s: seen(active & (lag > 0), t, s))
    state = _drive(state, lag, state["prev_cmd"], delta, robot, max_piece, early)
    late = None if seen is None else (lambda active, t, s: seen(active, lag + t, s))
    state = _drive(state, dt - lag, v_cmd, delta, robot, max_piece, late)
    return dict(state, prev_cmd=np.broadcast_to(np.asarray(v_cmd, np.float64), np.shape(state["x"])).copy())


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


class _Tracker:
    """Each robot's recording: the tracker's poses (true pose plus noise) and the commands sent,
    on the robot's own clock; a finished episode is followed by a stop and a pause of GAP_S."""

    GAP_S = 2.0

    def __init__(self, rng, robot: RobotParams, n: int):
        self.rng, self.robot, self.n = rng, robot, n
        self.clock = np.zeros(n)
        self.poses = [[] for _ in range(n)]
        self.commands = [[] for _ in range(n)]

    def track(self, which, t, state):
        r, n = self.robot, self.n
        noisy = (
            state["x"] + self.rng.normal(0, r.position_noise, n),
            state["y"] + self.rng.normal(0, r.position_noise, n),
            _wrap(state["theta"] + self.rng.normal(0, r.heading_noise, n)),
            state["v"] + self.rng.normal(0, r.speed_noise, n),
        )
        for i in np.flatnonzero(which):
            self.poses[i].append((t[i], *(float(a[i]) for a in noisy)))

    def command(self, which, v_cmd, delta):
        for i in np.flatnonzero(which):
            self.commands[i].append((self.clock[i], float(v_cmd[i]), float(delta[i])))

    def recording(self, i: int):
        from envs.dynamics_pipeline.recording import Recording  # flax: not for the robot node, which only drives

        return Recording(np.asarray(self.poses[i]), np.asarray(self.commands[i]))


def generate_recording(num_rows: int, seed: int, robot: RobotParams = DEFAULT_ROBOT, num_robots: int = 64):
    """What a recorder sees of `num_rows` commands of mixed random and goal-seeking driving: the
    tracker's poses (at each integration piece's end, 100 Hz or faster) and the commands.

    `num_robots` robots drive in parallel; the recording holds one robot's drives after another.
    An episode ends after a random 20-300 commands or when the robot leaves the floor (|x| or
    |y| > 1.45); a stop command closes it, and after a pause the next starts at rest at a fresh
    pose. Per episode a random share (10-90 %) of the commands are uniformly random, the rest drive
    toward a random goal (a new one when within 0.15 m).
    """
    rng = np.random.default_rng(seed)
    n = num_robots
    steps = -(-num_rows // n)
    quota = np.clip(num_rows - steps * np.arange(n), 0, steps)  # rows robot by robot
    state = _fresh(rng, n)
    goal = rng.uniform(-1.2, 1.2, (n, 2))
    p_random = rng.uniform(0.1, 0.9, n)
    left = rng.integers(20, 301, n)
    tracker = _Tracker(rng, robot, n)
    tracker.track(np.ones(n, bool), tracker.clock, state)
    for t in range(steps):
        live = t < quota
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

        tracker.command(live, v_cmd, delta)
        start = tracker.clock.copy()
        state = robot_step(state, dt, v_cmd, delta, robot, seen=lambda a, e, s: tracker.track(a & live, start + e, s))
        state["theta"] = _wrap(state["theta"])
        tracker.clock = np.where(live, start + dt, tracker.clock)

        # Goals reached get replaced; finished episodes stop, and restart at rest somewhere else.
        reached = np.linalg.norm(goal - np.stack([state["x"], state["y"]], axis=1), axis=1) < 0.15
        goal = np.where(reached[:, None], rng.uniform(-1.2, 1.2, (n, 2)), goal)
        left = left - 1
        done = (left <= 0) | (np.abs(state["x"]) > 1.45) | (np.abs(state["y"]) > 1.45)
        ending = live & (done | (t + 1 == quota))
        tracker.command(ending, np.zeros(n), np.zeros(n))
        if done.any():
            fresh = _fresh(rng, n)
            state = {k: np.where(done, fresh[k], state[k]) for k in state}
            goal = np.where(done[:, None], rng.uniform(-1.2, 1.2, (n, 2)), goal)
            p_random = np.where(done, rng.uniform(0.1, 0.9, n), p_random)
            left = np.where(done, rng.integers(20, 301, n), left)
            restart = live & done & (t + 1 < quota)
            tracker.clock = np.where(restart, tracker.clock + tracker.GAP_S, tracker.clock)
            tracker.track(restart, tracker.clock, state)
    from envs.dynamics_pipeline.recording import join

    return join([tracker.recording(i) for i in range(n) if quota[i] > 0], gap=tracker.GAP_S)


def generate(num_rows: int, seed: int, robot: RobotParams = DEFAULT_ROBOT, num_robots: int = 64):
    """The rows of `generate_recording`'s recording (`recording.rows`): what a fit reads from it."""
    from envs.dynamics_pipeline.recording import rows

    return rows(generate_recording(num_rows, seed, robot, num_robots), source="the simulated recording")
