"""Jitted evaluation of the deterministic policy on a fixed, seeded set of tasks.

The measure is **clean success**: the goal reached within the step limit, the robot never off the
map, and no move across an inner line or ending inside an enclosed region (the paper counts a task
done only when it avoids the yellow lines). It is judged twice: along each move's chord (the
straight move of the env's kinematics) and, for the headline, also along the arc the robot drives
holding its steering for the step (`envs.limo.env.arc_points`), which a long step can swing wider
than its chord. Plain success (the goal reached, lines or not) is reported beside them.

The task set depends only on (eval_seed, eval_tasks): goals are a seeded shuffle of the 8 goals
repeated (12-13 tasks per goal for 100), start noise from per-task keys. Every algorithm meets the
same tasks, so paired comparisons are possible. An episode runs until success, leaving the map,
or the step limit; the loop stops as soon as every task has ended.
"""

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.limo import LimoEnv, map_data
from envs.limo.arc import WHEELBASE_M, arc_end
from vtsrl.networks import Actor, deterministic_action

NUM_GOALS = len(map_data.GOALS)


def task_set(eval_seed: int, num_tasks: int, num_goals: int = NUM_GOALS):
    """(keys (num_tasks, 2), goal_index (num_tasks,)) of the evaluation tasks."""
    k_goals, k_tasks = jax.random.split(jax.random.PRNGKey(eval_seed))
    repeats = -(-num_tasks // num_goals)
    goals = jax.random.permutation(k_goals, jnp.tile(jnp.arange(num_goals), repeats))[:num_tasks]
    return jax.random.split(k_tasks, num_tasks), goals.astype(jnp.int32)


def evaluation_env(env: LimoEnv) -> LimoEnv:
    """The env of the evaluation tasks: no auto-reset, every task starts where the paper starts
    whatever curriculum (exploring starts) training used, every move's arc is judged too, and the
    lines themselves, not a clearance training kept from them. Shared with the ONNX closed-loop
    runner and the planner baseline."""
    return LimoEnv(
        dataclasses.replace(env.config, auto_reset=False, random_start_fraction=0.0, judge_arc=True, line_clearance=0.0)
    )


class Tasks(NamedTuple):
    """The evaluation tasks in progress: env states (batched) and per-task running figures."""

    state: object
    ended: jnp.ndarray  # bool
    steps: jnp.ndarray
    time: jnp.ndarray
    ret: jnp.ndarray
    success: jnp.ndarray
    line_steps: jnp.ndarray  # steps whose chord crossed a line or ended inside a region
    arc_line_steps: jnp.ndarray  # steps whose arc touched a line or a region, or left the map


def start_tasks(eval_env: LimoEnv, keys, goals) -> Tasks:
    zeros = jnp.zeros((goals.shape[0],))
    return Tasks(
        jax.vmap(eval_env.reset_to_goal)(keys, goals),
        jnp.zeros(goals.shape, bool),
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
    )


def advance_tasks(eval_env: LimoEnv, tasks: Tasks, action) -> Tasks:
    """One step of every task; an ended task's state is frozen, so it never moves again. The loop
    body of the evaluator, and of the ONNX closed-loop runner (whose actions come from outside)."""
    return step_tasks(eval_env, tasks, action)[0]


def step_tasks(eval_env: LimoEnv, tasks: Tasks, action):
    """(advance_tasks's result, the env's step of every task before freezing): for a loop that
    also records the transitions (the planner's demonstrations)."""
    nxt = jax.vmap(eval_env.step)(tasks.state, action)
    live = ~tasks.ended
    on_line = jnp.maximum(nxt.metrics["crossed_line"], nxt.metrics["in_region"])
    arc_bad = jnp.maximum(nxt.metrics["arc_on_line"], nxt.metrics["arc_out_of_map"])
    return Tasks(
        state=jax.tree.map(lambda a, b: jnp.where(_expand(live, a), a, b), nxt, tasks.state),
        ended=tasks.ended | (nxt.done > 0),
        steps=tasks.steps + live,
        time=tasks.time + jnp.where(live, nxt.metrics["duration"], 0.0),
        ret=tasks.ret + jnp.where(live, nxt.reward, 0.0),
        success=jnp.where(live, nxt.metrics["success"], tasks.success),
        line_steps=tasks.line_steps + jnp.where(live, on_line, 0.0),
        arc_line_steps=tasks.arc_line_steps + jnp.where(live, arc_bad, 0.0),
    ), nxt


def task_results(tasks: Tasks, goals) -> dict:
    """Per-task arrays (success, steps, time, return, goal_index, line_steps, arc_line_steps), as
    summarize_evaluation reads them."""
    return {
        "success": tasks.success,
        "steps": tasks.steps,
        "time": tasks.time,
        "return": tasks.ret,
        "goal_index": goals,
        "line_steps": tasks.line_steps,
        "arc_line_steps": tasks.arc_line_steps,
    }


def make_task_runner(env: LimoEnv, eval_seed: int, num_tasks: int) -> Callable:
    """-> run(policy, params) -> per-task arrays, for any `policy(params, env_state) -> action`
    (the actor reads `env_state.obs`; the planner baseline reads the map state too)."""
    eval_env = evaluation_env(env)
    keys, goals = task_set(eval_seed, num_tasks, env.num_goals)
    max_steps = env.config.max_steps

    def run(policy, params):
        def running(carry):
            tasks, t = carry
            return jnp.any(~tasks.ended) & (t < max_steps)

        def body(carry):
            tasks, t = carry
            return advance_tasks(eval_env, tasks, policy(params, tasks.state)), t + 1

        # Behind the barrier the task set is not a compile-time constant: XLA would otherwise fold each
        # task's start (a gather of its goal's geodesic field) into the program at compile time.
        task_keys, task_goals = jax.lax.optimization_barrier((keys, goals))
        tasks, _ = jax.lax.while_loop(
            running, body, (start_tasks(eval_env, task_keys, task_goals), jnp.zeros((), jnp.int32))
        )
        return task_results(tasks, task_goals)

    return run


def make_evaluator(env: LimoEnv, actor: Actor, eval_seed: int, num_tasks: int) -> Callable:
    """-> evaluate(actor_params) -> dict of per-task arrays (task_results)."""
    run = make_task_runner(env, eval_seed, num_tasks)

    def act(actor_params, state):
        mean, _ = actor.apply(actor_params, state.obs)
        return deterministic_action(mean)

    return lambda actor_params: run(act, actor_params)


def _expand(mask, like):
    return mask.reshape(mask.shape + (1,) * (jnp.ndim(like) - 1))


def _solved_stats(name: str, values) -> dict:
    """{name_mean, name_std (ddof 1)} of the solved tasks' values; NaN where too few to define them."""
    values = np.asarray(values, np.float64)
    return {
        f"{name}_mean": float(values.mean()) if values.size else float("nan"),
        f"{name}_std": float(values.std(ddof=1)) if values.size > 1 else float("nan"),
    }


def task_outcomes(per_task: dict) -> dict:
    """Per-task bool arrays: "clean" (the headline: goal reached with no line, region or boundary
    touched on any move's chord or arc), "chord_clean" (judged on the chords only) and "plain"
    (goal reached, lines or not)."""
    plain = np.asarray(per_task["success"]) > 0.5
    chord_clean = plain & (np.asarray(per_task["line_steps"]) == 0)
    arc_steps = np.asarray(per_task.get("arc_line_steps", np.zeros_like(plain, float)))
    return {"clean": chord_clean & (arc_steps == 0), "chord_clean": chord_clean, "plain": plain}


def _rates(mask, goal_index, goals):
    per_goal = {}
    for g in range(len(goals)):
        where = goal_index == g
        per_goal[f"({float(goals[g][0]):g}, {float(goals[g][1]):g})"] = (
            float(mask[where].mean()) if where.any() else float("nan")
        )
    return float(mask.mean()), float(np.nanmin(list(per_goal.values()))), per_goal


def summarize_evaluation(per_task: dict, goals=map_data.GOALS) -> dict:
    """Host-side report. First clean success, overall and per goal, with energy (actions per task)
    and time per task over the clean successes; then chord-only clean success and plain success,
    each overall and per goal, and the share of tasks that touched a line."""
    r = {k: np.asarray(v) for k, v in per_task.items()}
    outcome = task_outcomes(r)
    clean, plain = outcome["clean"], outcome["plain"]
    clean_rate, clean_min, clean_goal = _rates(clean, r["goal_index"], goals)
    chord_rate, chord_min, chord_goal = _rates(outcome["chord_clean"], r["goal_index"], goals)
    plain_rate, plain_min, plain_goal = _rates(plain, r["goal_index"], goals)
    per_goal = {
        name: {
            "tasks": int((r["goal_index"] == g).sum()),
            "clean_success": clean_goal[name],
            "chord_clean_success": chord_goal[name],
            "plain_success": plain_goal[name],
        }
        for g, name in enumerate(clean_goal)
    }
    return {
        "tasks": int(clean.size),
        "clean_success_rate": clean_rate,
        "clean_min_goal_success": clean_min,
        "per_goal": per_goal,
        # energy and time over the clean successes, as the paper counts a task done (a failed task
        # has no completion time); NaN when none is, since the timeout's step count is no energy figure
        **_solved_stats("energy", r["steps"][clean]),
        **_solved_stats("time", r["time"][clean]),
        "chord_clean_success_rate": chord_rate,
        "chord_clean_min_goal_success": chord_min,
        "plain_success_rate": plain_rate,
        "plain_min_goal_success": plain_min,
        **_solved_stats("plain_energy", r["steps"][plain]),
        **_solved_stats("plain_time", r["time"][plain]),
        "return_mean": float(r["return"].mean()),
        "steps_all_mean": float(r["steps"].mean()),
        # tasks with a step whose chord crossed a line or ended inside a region
        "line_task_share": float((r["line_steps"] > 0).mean()),
        "solved_line_task_share": float((r["line_steps"][plain] > 0).mean()) if plain.any() else float("nan"),
    }


def _arcs(xy, heading: float, lengths, steering, points: int = 8) -> np.ndarray:
    """(T, points + 1, 2): each step's driven arc from its start (the env's step: arc_end)."""
    arcs = []
    for (x0, y0), length, delta in zip(xy[:-1], lengths, steering):
        turn = float(length) * math.tan(float(delta)) / WHEELBASE_M
        s = np.linspace(0.0, 1.0, points + 1)
        arcs.append(np.stack(arc_end(x0, y0, heading, s * length, s * turn), axis=1))
        heading += turn
    return np.asarray(arcs).reshape(-1, points + 1, 2)


def goal_paths(env: LimoEnv, policy: Callable, params, seed: int = 0) -> list:
    """`policy(params, env_state) -> action` driven from the paper's start to each goal once, on the
    evaluation env: per goal a dict of xy (T+1, 2), each step's driven arc (T, 9, 2), durations (T,),
    clean and plain success, and the steps that touched a line on the chord or the arc. For
    drawings (`make demo`)."""
    eval_env = evaluation_env(env)
    goals = jnp.arange(env.num_goals, dtype=jnp.int32)
    keys = jnp.stack([jax.random.PRNGKey(seed + g) for g in range(env.num_goals)])

    @jax.jit
    def drive():
        def body(tasks, _):
            action = policy(params, tasks.state)
            tasks = advance_tasks(eval_env, tasks, action)
            pose = tasks.state.pipeline_state.pose
            return tasks, (pose.x, pose.y, pose.v, tasks.time, jnp.clip(action[..., -1], -1.0, 1.0))

        start = start_tasks(eval_env, keys, goals)
        tasks, xyt = jax.lax.scan(body, start, None, length=env.config.max_steps)
        return start.state.pipeline_state.pose, tasks, xyt

    start, tasks, (x, y, v, time, steering) = jax.tree.map(np.asarray, drive())
    outcome = task_outcomes(task_results(tasks, np.asarray(goals)))
    paths = []
    for g in range(env.num_goals):
        n = int(tasks.steps[g])  # a task's figures stop changing once it has ended
        xy = np.stack([np.r_[start.x[g], x[:n, g]], np.r_[start.y[g], y[:n, g]]], 1)
        durations = np.diff(np.r_[0.0, time[:n, g]])
        paths.append(
            {
                "goal": env.goals[g],
                "xy": xy,
                "arcs": _arcs(xy, float(start.theta[g]), v[:n, g] * durations, steering[:n, g]),
                "durations": durations,
                "clean": bool(outcome["clean"][g]),
                "success": bool(outcome["plain"][g]),
                "line_steps": int(tasks.line_steps[g]),
                "arc_line_steps": int(tasks.arc_line_steps[g]),
            }
        )
    return paths
