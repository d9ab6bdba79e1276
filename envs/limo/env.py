"""LimoEnv: the AgileX Limo on the MOSEAC map, as a pure-functional brax environment.

The env knows nothing of learning algorithms: `state.reward` is the task reward R_t and
`state.metrics["duration"]` the step's duration D; SAC, SEAC and MOSEAC shape these in `vtsrl/`.

Conventions a user must know (all documented in the README):
- Start heading: by default the robot faces the opening of the start pocket (+x) with
  U(-0.1, 0.1) rad of noise, as a robot placed by hand would be; `start_heading="uniform"` draws it
  from U(-pi, pi).
- Auto-reset (the default) happens inside `step`: a finished episode's next state is a fresh start
  drawn from the key held in the state, and the observation the episode ended on is kept in
  `state.info["final_obs"]`, so a learner can bootstrap through a time limit. With
  `auto_reset=False` the env is a plain brax env for `brax.envs.training.wrap`.
- NaN actions: with `checked=True` the step raises through `jax.experimental.checkify`
  (wrap the call in `checkify.checkify`); otherwise NaN components are read as 0.
- Lidar: a ray that hits nothing (only possible outside the map) reports its point at
  `lidar_max_range`, so no NaN reaches an observation.
"""

import contextlib
import dataclasses
import io
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.experimental import checkify

with contextlib.redirect_stdout(io.StringIO()):  # mujoco's optional-warp import prints to stdout
    from brax.envs.base import Env, State

from envs.limo import (
    dynamics_models,  # noqa: F401  registers "transformer", "mlp" and checkpoint paths
    geometry,
)
from envs.limo.arena import combined_hash, resolve_arena, resolve_maps
from envs.limo.config import LimoConfig
from envs.limo.dynamics import HISTORY_LEN, NUM_INPUT_FEATURES, make_dynamics
from envs.limo.geodesic import build_geodesic_field, geodesic_distance, stack_geodesic_fields
from envs.limo.kinematics import Pose, ackermann_step, arc_end
from envs.limo.map_arrays import map_arrays, stacked_map_arrays

OBS_SIZE = 49
NUM_RAYS = 20
POSITION_SCALE = 1.5  # positions, goals and lidar points are divided by this in the observation


@struct.dataclass
class LimoState:
    """Everything the step needs, per environment (the brax State's pipeline_state)."""

    pose: Pose
    goal: jnp.ndarray  # (2,)
    goal_index: jnp.ndarray  # int32
    start_distance: jnp.ndarray  # d0
    last_distance: jnp.ndarray  # d after the previous step
    last_duration: jnp.ndarray
    last_command: jnp.ndarray  # (2,) clipped (V_target, delta) just executed
    history: jnp.ndarray  # (HISTORY_LEN, 7) dynamics inputs, oldest first
    history_valid: jnp.ndarray  # (HISTORY_LEN,) bool
    steps: jnp.ndarray  # int32, steps taken in this episode
    elapsed: jnp.ndarray  # seconds driven in this episode
    key: jnp.ndarray  # for the next auto-reset


# "progress" is d_prev - d in meters (per `distance`) whatever R_t contains, and "charge" the line or
# boundary part of R_t (0 on other steps): a learner may shape with the one and re-weight the other.
# "arc_on_line" / "arc_out_of_map": the same rules judged along the driven arc (0 unless the config
# judges arcs).
METRIC_NAMES = (
    "duration",
    "success",
    "in_region",
    "crossed_line",
    "out_of_map",
    "episode_time",
    "episode_steps",
    "goal_index",
    "progress",
    "charge",
    "arc_on_line",
    "arc_out_of_map",
)
ARC_POINTS = 8  # points sampled along a move's arc, its end included


class LimoEnv(Env):
    """`LimoEnv(dynamics="kinematic")`, `LimoEnv(fixed_duration=1/20)`, or `LimoEnv(LimoConfig(...))`."""

    def __init__(self, config: Optional[LimoConfig] = None, **overrides):
        config = config or LimoConfig()
        unknown = set(overrides) - {f.name for f in dataclasses.fields(LimoConfig)}
        if unknown:
            raise ValueError(
                f"unknown LimoEnv field(s) {sorted(unknown)}; allowed: "
                f"{[f.name for f in dataclasses.fields(LimoConfig)]}"
            )
        self.config = dataclasses.replace(config, **overrides)
        cfg = self.config
        exploring = cfg.random_start_fraction > 0
        geodesic = cfg.distance == "geodesic"
        self.dynamics = make_dynamics(cfg.dynamics)
        if not cfg.maps:
            self.arenas = (resolve_arena(cfg.map),)
            self.arena = arena = self.arenas[0]
            if cfg.goal_radius is None:
                self.config = dataclasses.replace(cfg, goal_radius=arena.goal_radius)
            (goals,) = self._goals_by_map()
            self._goals = jnp.asarray(goals)
            self._map = map_arrays(arena, goals, exploring)
            self._goal_map = None  # one map: its arrays are the step's constants
            self._goal_radius = None
            self._geodesic = self._built_geodesic_field(cfg.geodesic_clearance) if geodesic else None
            return
        # Many maps: one table of every map's goals; an episode's goal picks its map, so the state
        # needs no map index and evaluation tasks spread over (map, goal) pairs as over goals.
        self.arenas = resolve_maps(cfg.maps)
        self.arena = self.arenas[0]
        goals = self._goals_by_map()
        self._goals = jnp.asarray(np.concatenate(goals))
        self._goal_map = jnp.asarray(np.repeat(np.arange(len(goals)), [len(g) for g in goals]), jnp.int32)
        radius = [cfg.goal_radius or a.goal_radius for a, g in zip(self.arenas, goals) for _ in g]
        self._goal_radius = jnp.asarray(radius, jnp.float32)
        self._map = stacked_map_arrays(self.arenas, exploring)
        self._geodesic = self._built_geodesic_field(cfg.geodesic_clearance) if geodesic else None

    # brax Env interface -------------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return 2 if self.config.fixed_duration is not None else 3

    @property
    def num_goals(self) -> int:
        return int(self._goals.shape[0])

    @property
    def goals(self) -> np.ndarray:
        return np.asarray(self._goals)

    @property
    def goal_maps(self) -> np.ndarray:
        """(num_goals,) the index in `arenas` of each goal's map."""
        return np.zeros(self.num_goals, np.int32) if self._goal_map is None else np.asarray(self._goal_map)

    @property
    def map_hash(self) -> str:
        """The content hash of the map, or of the list of maps, this env drives on."""
        return self.arena.content_hash() if not self.config.maps else combined_hash(self.arenas)

    @property
    def geodesic_field(self):
        """The goals' geodesic distance field (None unless distance="geodesic")."""
        return self._geodesic

    def geodesic_field_with(self, clearance: float):
        """The goals' geodesic field kept `clearance` from the lines: the env's own when it has that
        one, else built (for every map's goals when there are many)."""
        if self._geodesic is not None and self.config.geodesic_clearance == clearance:
            return self._geodesic
        return self._built_geodesic_field(clearance)

    def _goals_by_map(self) -> list:
        """Each map's goals (float32 NumPy, read from the config and arenas: the env may be built
        while JAX traces)."""
        if not self.config.maps:
            cfg = self.config
            return [np.asarray(self.arena.goals if cfg.goals is None else cfg.goals, np.float32)]
        return [np.asarray(a.goals, np.float32) for a in self.arenas]

    def _built_geodesic_field(self, clearance: float):
        fields = [
            build_geodesic_field(g, clearance=clearance, arena=a) for a, g in zip(self.arenas, self._goals_by_map())
        ]
        return fields[0] if not self.config.maps else stack_geodesic_fields(fields)

    @property
    def backend(self) -> str:
        return "jax"

    def reset(self, rng: jax.Array, goal_index=None) -> State:
        limo = self._initial_state(rng, goal_index)
        obs = self.observe(limo)
        zero = jnp.zeros((), jnp.float32)
        metrics = {name: zero for name in METRIC_NAMES}
        metrics["goal_index"] = limo.goal_index.astype(jnp.float32)
        info = {"truncation": zero, "terminated": zero, "final_obs": obs}
        return State(pipeline_state=limo, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def reset_to_goal(self, rng: jax.Array, goal_index) -> State:
        """A reset with a chosen goal (evaluation tasks, curricula): the start and its noise drawn
        from rng as `reset` draws them, on the goal's map."""
        return self.reset(rng, jnp.asarray(goal_index, jnp.int32))

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        limo: LimoState = state.pipeline_state
        if cfg.checked:
            checkify.check(~jnp.any(jnp.isnan(action)), "LimoEnv.step: action contains NaN")
        action = jnp.clip(jnp.nan_to_num(action, nan=0.0), -1.0, 1.0)
        duration, v_target, delta = self._decode(action)

        row = jnp.stack([limo.pose.x, limo.pose.y, limo.pose.v, limo.pose.theta, duration, v_target, delta])
        window = jnp.concatenate([limo.history[1:], row[None]], axis=0)
        valid = jnp.concatenate([limo.history_valid[1:], jnp.ones((1,), bool)])
        mu_k, power = self.dynamics(window, valid)
        pose = ackermann_step(limo.pose, duration, v_target, delta, mu_k, power)
        turn = pose.theta - limo.pose.theta
        pose = pose.replace(theta=_wrap_angle(pose.theta))

        p0 = jnp.stack([limo.pose.x, limo.pose.y])
        p1 = jnp.stack([pose.x, pose.y])
        out_of_map, crossed_line, in_region, arc_out, arc_line = self.judged_events(
            p0, p1, limo.pose.theta, pose.v * duration, turn, limo.goal_index
        )
        distance = self._distance(limo.goal_index, limo.goal, p1)
        reached = jnp.linalg.norm(p1 - limo.goal) <= self.reach_radius(limo.goal_index)
        delta_progress = limo.last_distance - distance
        progress = limo.start_distance - distance if cfg.progress == "paper" else delta_progress
        on_line = crossed_line | in_region
        reward, success, terminated = self.task_reward(out_of_map, on_line, reached, progress)
        steps = limo.steps + 1
        truncated = ~terminated & (steps >= cfg.max_steps)
        done = terminated | truncated

        # The fresh start's draw and the next key come from one threefry call; the moved state
        # takes that next key too (the draws of later steps come from its own subkeys).
        fresh = self._initial_state(limo.key)
        moved = limo.replace(
            pose=pose,
            last_distance=distance,
            last_duration=duration,
            last_command=jnp.stack([v_target, delta]),
            history=window,
            history_valid=valid,
            steps=steps,
            elapsed=limo.elapsed + duration,
            key=fresh.key,
        )
        final_obs = self.observe(moved)
        f32 = lambda x: x.astype(jnp.float32)
        metrics = {
            "duration": duration,
            "success": f32(success),
            "in_region": f32(in_region),
            "crossed_line": f32(crossed_line),
            "out_of_map": f32(out_of_map),
            "episode_time": moved.elapsed,
            "episode_steps": f32(steps),
            "goal_index": f32(limo.goal_index),
            "progress": delta_progress,
            "charge": self.charge(out_of_map, on_line),
            "arc_on_line": f32(arc_line),
            "arc_out_of_map": f32(arc_out),
        }
        if cfg.auto_reset:
            next_limo = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, moved)
            # Only the envs that reset cast the fresh start's rays (1.6x faster at 4,096 envs).
            obs = jnp.where(done, self.observe(fresh, lidar_where=done), final_obs)
        else:
            next_limo, obs = moved, final_obs
        info = dict(state.info, truncation=f32(truncated), terminated=f32(terminated), final_obs=final_obs)
        return state.replace(
            pipeline_state=next_limo,
            obs=obs,
            reward=reward.astype(jnp.float32),
            done=f32(done),
            metrics=metrics,
            info=info,
        )

    def move_events(self, p0, p1, goal_index=0):
        """(out_of_map, crossed_line, in_region) of a move p0 -> p1 on the map (with many maps: on
        goal_index's map): what R_t charges; crossed_line also when the move passes within
        line_clearance of a line. Public so that a loop driving another simulator
        (experiments.paper.fidelity) judges its moves by the env's own rules."""
        m = self._map_of(goal_index)
        out_of_map = (
            jnp.any(geometry.segment_crossings(p0, p1, m.outer))
            | ~geometry.inside_polygons(p1, m.outer, m.outer_onehot)[0]
        )
        if self.config.line_clearance > 0:
            crossed_line = jnp.any(geometry.segment_distances(p0, p1, m.inner) < self.config.line_clearance)
        else:
            crossed_line = jnp.any(geometry.segment_crossings(p0, p1, m.inner))
        in_region = jnp.any(geometry.inside_polygons(p1, m.inner, m.region_onehot))
        return out_of_map, crossed_line, in_region

    def judged_events(self, p0, p1, theta0, length, turn, goal_index=0):
        """(out_of_map, crossed_line, in_region, arc_out_of_map, arc_on_line) of a move from p0 heading
        theta0 to p1, driven along an arc of `length` m turning by `turn` rad, by the config's rules:
        with line_check="chord_and_arc" the arc's touches count as the move's (arc_on_line in
        crossed_line). The arc's own verdict is False unless the config judges arcs."""
        cfg = self.config
        out_of_map, crossed_line, in_region = self.move_events(p0, p1, goal_index)
        # zeros_like: under shard_map the flags must vary over the same axes as the move's
        arc_out, arc_line = jnp.zeros_like(out_of_map), jnp.zeros_like(out_of_map)
        if cfg.judge_arc or cfg.line_check == "chord_and_arc":
            arc_out, arc_line = self.path_events(arc_points(p0, theta0, length, turn, ARC_POINTS), goal_index)
        if cfg.line_check == "chord_and_arc":
            out_of_map, crossed_line = out_of_map | arc_out, crossed_line | arc_line
        return out_of_map, crossed_line, in_region, arc_out, arc_line

    def path_events(self, points, goal_index=0):
        """(out_of_map, on_line) of a path through `points` (K, 2), its first point the start: any of
        its pieces crosses the boundary or a line, or any point lies outside the map or in a region."""
        p0, p1 = points[:-1], points[1:]
        out, line, region = jax.vmap(self.move_events, in_axes=(0, 0, None))(p0, p1, goal_index)
        return jnp.any(out), jnp.any(line | region)

    def charge(self, out_of_map, on_line):
        """The goal-independent part of R_t: the boundary or line charge of a step, else 0."""
        cfg = self.config
        return jnp.where(out_of_map, cfg.reward_boundary, jnp.where(on_line, cfg.reward_line, 0.0)).astype(jnp.float32)

    def relabeled_task_reward(self, p0, p1, goal_index, out_of_map, on_line):
        """(R_t, terminated, progress in m) of the move p0 -> p1 had the goal been goal_index: the task
        reward is a function of positions and goal, so stored transitions can be relabeled with other
        goals. Not for progress="paper" (its d0 - d would also need the episode's start)."""
        if self.config.progress == "paper":
            raise ValueError("goal relabeling needs LimoConfig.progress='delta' or 'none' (got 'paper')")
        goal = self._goals[goal_index]
        progress = self._distance(goal_index, goal, p0) - self._distance(goal_index, goal, p1)
        reached = jnp.linalg.norm(p1 - goal) <= self.reach_radius(goal_index)
        reward, _, terminated = self.task_reward(out_of_map, on_line, reached, progress)
        return reward, terminated, progress

    def task_reward(self, out_of_map, on_line, reached, progress):
        """(R_t, success, terminated) in the paper's order: boundary, then lines (ending the episode
        only with line_crossing="terminate"), then goal, else progress."""
        cfg = self.config
        reward = jnp.where(
            out_of_map | on_line,
            self.charge(out_of_map, on_line),
            jnp.where(reached, cfg.reward_goal, 0.0 if cfg.progress == "none" else cfg.progress_scale * progress),
        )
        success = ~out_of_map & ~on_line & reached
        terminated = out_of_map | success | (on_line if cfg.line_crossing == "terminate" else False)
        return reward, success, terminated

    # pieces ---------------------------------------------------------------------------------------
    def _decode(self, action):
        """Clipped action in [-1, 1] -> (duration s, V_target m/s, steering rad)."""
        cfg = self.config
        if cfg.fixed_duration is not None:
            return jnp.asarray(cfg.fixed_duration, jnp.float32), action[0], action[1]
        duration = cfg.d_min + (action[0] + 1.0) * 0.5 * (cfg.d_max - cfg.d_min)
        return duration, action[1], action[2]

    def _map_of(self, goal_index):
        """The arrays of the map goal_index lies on (with one map, the map's constants)."""
        return self._map if self._goal_map is None else self._map.select(self._goal_map[goal_index])

    def reach_radius(self, goal_index):
        """The distance at which goal_index counts as reached."""
        return self.config.goal_radius if self._goal_radius is None else self._goal_radius[goal_index]

    def same_map_goal(self, goal_index, u):
        """A goal on goal_index's map, picked by u in [0, 1): for relabeling a transition with
        another goal it could have had (with one map, any goal)."""
        if self._goal_map is None:
            return _pick(u, self.num_goals)
        goal_map = self._goal_map[goal_index]
        first = jnp.searchsorted(self._goal_map, goal_map, side="left")
        count = jnp.searchsorted(self._goal_map, goal_map, side="right") - first
        return first + _pick(u, count)

    def _distance(self, goal_index, goal, point):
        if self._geodesic is not None:
            return geodesic_distance(self._geodesic, goal_index, point)
        return jnp.linalg.norm(point - goal)

    def _initial_state(self, rng, goal_index=None) -> LimoState:
        """A fresh start; its goal drawn from rng unless given (then the draws of the start are the
        same as they would have been)."""
        cfg = self.config
        # One draw of uniforms (start x, y, heading, goal, exploring start): auto-reset pays for it
        # on every step, so the new key and the draw come from one threefry call.
        key, u = _split_uniform(rng, 6)
        if goal_index is None:
            num_goals = self._goals.shape[0]
            goal_index = _pick((u[3] + 1.0) * 0.5, num_goals)
        m = self._map_of(goal_index)
        start = m.start + m.start_noise * u[:2]
        half_width = math.pi if cfg.start_heading == "uniform" else cfg.heading_noise
        heading = half_width * u[2]
        if cfg.random_start_fraction > 0:
            # exploring starts: anywhere in free space, any heading (training only; see LimoConfig)
            explore = (u[4] + 1.0) * 0.5 < cfg.random_start_fraction
            count = m.free_count
            pick = _pick((u[5] + 1.0) * 0.5, count)
            start = jnp.where(explore, m.free_starts[pick] + m.start_noise * u[:2], start)
            heading = jnp.where(explore, math.pi * u[2], heading)
        goal = self._goals[goal_index]
        d0 = self._distance(goal_index, goal, start)
        zero = jnp.zeros((), jnp.float32)
        return LimoState(
            pose=Pose(x=start[0], y=start[1], v=zero, theta=heading),
            goal=goal,
            goal_index=goal_index,
            start_distance=d0,
            last_distance=d0,
            last_duration=jnp.asarray(self.config.d_min, jnp.float32),
            last_command=jnp.zeros((2,), jnp.float32),
            history=jnp.zeros((HISTORY_LEN, NUM_INPUT_FEATURES), jnp.float32),
            history_valid=jnp.zeros((HISTORY_LEN,), bool),
            steps=jnp.zeros((), jnp.int32),
            elapsed=zero,
            key=key,
        )

    def observe(self, limo: LimoState, lidar_where=None) -> jnp.ndarray:
        """The observation; with `lidar_where` (a bool), its lidar part only where that is set
        (zeros elsewhere), which under vmap casts rays for those envs alone."""
        cfg = self.config
        position = jnp.stack([limo.pose.x, limo.pose.y])
        segments = self._map_of(limo.goal_index).lidar
        if lidar_where is None:
            lidar = geometry.lidar_points(position, limo.pose.theta, NUM_RAYS, segments, cfg.lidar_max_range)
        else:
            lidar = geometry.lidar_points_where(
                lidar_where, position, limo.pose.theta, NUM_RAYS, segments, cfg.lidar_max_range
            )
        return jnp.concatenate(
            [
                position / POSITION_SCALE,
                limo.goal / POSITION_SCALE,
                limo.pose.v[None],
                (_wrap_angle(limo.pose.theta) / math.pi)[None],
                ((limo.last_duration - cfg.d_min) / (cfg.d_max - cfg.d_min))[None],
                limo.last_command,
                lidar.reshape(-1) / POSITION_SCALE,
            ]
        ).astype(jnp.float32)


def arc_points(p0, theta0, length, turn, count):
    """(count + 1, 2): p0 and `count` points evenly spaced along the arc of constant curvature that
    starts at p0 heading theta0, has signed length `length` and turns by `turn`: the path of a
    robot holding its steering over the step, the last point the step's end (`arc_end`)."""
    s = jnp.linspace(0.0, 1.0, count + 1)
    x, y = arc_end(p0[0], p0[1], theta0, s * length, s * turn, xp=jnp)
    return jnp.stack([x, y], axis=-1)


def _split_uniform(key, n):
    """(a new key, n uniforms in [-1, 1)) from one threefry call: split's extra keys are random
    words, turned into floats as jax.random.uniform does (23 mantissa bits)."""
    words_per_key = jax.random.key_data(key).shape[-1]
    keys = jax.random.split(key, 1 + -(-n // words_per_key))
    words = jax.random.key_data(keys[1:]).reshape(-1)[:n]
    unit = jax.lax.bitcast_convert_type((words >> 9) | np.uint32(0x3F800000), jnp.float32) - 1.0
    return keys[0], 2.0 * unit - 1.0


def _pick(unit, count):
    """The index in [0, count) that unit in [0, 1) falls on (count - 1 at unit's rounding up to 1)."""
    return jnp.minimum(jnp.floor(unit * count), count - 1).astype(jnp.int32)


def _wrap_angle(theta):
    return jnp.mod(theta + math.pi, 2.0 * math.pi) - math.pi
