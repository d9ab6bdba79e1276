"""A map-aware baseline: a one-step lookahead that knows the map, the reference for the learners.

Each step it tries a grid of commands (duration, speed, steering), predicts each move with the
kinematic model (mu_k = P = 0), and picks the one that ends nearest the goal by geodesic distance
(the shortest path around the enclosed regions, kept `clearance` from the lines), charging any
move whose chord or driven arc touches a line, a region or the boundary. It reads the env's state
(pose, goal), not the 49-float observation: it is what a learner's energy and time are held
against, and the source of the learners' demonstrations.

`make_planner(env)(params, env_state) -> action` has the signature of a policy in
`vtsrl.evaluation.make_task_runner` (params is unused).
"""

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.limo import LimoEnv
from envs.limo.geodesic import geodesic_distance
from envs.limo.kinematics import WHEELBASE_M, arc_end
from vtsrl.evaluation import evaluation_env, make_task_runner, summarize_evaluation

VIOLATION_COST = 100.0  # m of distance-to-go: larger than any path on the map
PLANNER_CLEARANCE = 0.12  # m kept from the lines by the geodesic paths the planner follows


def candidate_commands(env: LimoEnv, durations: int = 5, speeds: int = 4, steerings: int = 11) -> np.ndarray:
    """(C, 3) rows of (duration s, V_target m/s, steering rad); one duration for fixed-rate envs."""
    cfg = env.config
    if cfg.fixed_duration is not None:
        d = np.asarray([cfg.fixed_duration])
    else:
        d = np.linspace(cfg.d_max / durations, cfg.d_max, durations)
    v = np.linspace(1.0 / speeds, 1.0, speeds)
    s = np.linspace(-1.0, 1.0, steerings)
    grid = np.stack(np.meshgrid(d, v, s, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid.astype(np.float32)


def encode_action(env: LimoEnv, command) -> jnp.ndarray:
    """(duration, V, steering) -> the env's action in [-1, 1] (2 numbers for fixed-rate envs)."""
    cfg = env.config
    if cfg.fixed_duration is not None:
        return command[..., 1:]
    a0 = 2.0 * (command[..., 0] - cfg.d_min) / (cfg.d_max - cfg.d_min) - 1.0
    return jnp.concatenate([a0[..., None], command[..., 1:]], axis=-1)


def make_planner(env: LimoEnv, clearance: float = PLANNER_CLEARANCE, **grid) -> Callable:
    field = env.geodesic_field_with(clearance)
    commands = jnp.asarray(candidate_commands(env, **grid))
    judge = evaluation_env(env)  # the evaluation's rules: chord and arc, whatever the training env judges

    def score(limo, command):
        duration, v, steer = command[0], command[1], command[2]
        turn = (v / WHEELBASE_M) * jnp.tan(steer) * duration
        p0 = jnp.stack([limo.pose.x, limo.pose.y])
        p1 = jnp.stack(arc_end(limo.pose.x, limo.pose.y, limo.pose.theta, v * duration, turn, xp=jnp))
        out, crossed, inside, arc_out, arc_line = judge.judged_events(
            p0, p1, limo.pose.theta, v * duration, turn, limo.goal_index
        )
        bad = out | crossed | inside | arc_out | arc_line
        reached = jnp.linalg.norm(p1 - limo.goal) <= env.reach_radius(limo.goal_index)
        # among moves that reach the goal, the shortest; otherwise the nearest to it
        to_go = jnp.where(reached, duration - 1.0, geodesic_distance(field, limo.goal_index, p1))
        return to_go + VIOLATION_COST * bad

    def plan_one(limo):
        best = jnp.argmin(jax.vmap(lambda c: score(limo, c))(commands))
        return encode_action(env, commands[best])

    def policy(params, env_state):
        del params
        return jax.vmap(plan_one)(env_state.pipeline_state)

    return policy


def planner_tasks(env: LimoEnv, eval_seed: int, num_tasks: int) -> dict:
    """The planner's per-task arrays (make_task_runner's) on the evaluation tasks of eval_seed."""
    run = jax.jit(lambda: make_task_runner(env, eval_seed, num_tasks)(make_planner(env), None))
    return {k: np.asarray(v) for k, v in run().items()}


def evaluate_planner(env: LimoEnv, eval_seed: int, num_tasks: int) -> dict:
    """The planner on the evaluation tasks: summarize_evaluation's report, same tasks and measures
    as a learner's."""
    return summarize_evaluation(planner_tasks(env, eval_seed, num_tasks), env.goals)
