"""Jitted evaluation of the deterministic policy on a fixed, seeded set of tasks.

The task set depends only on (eval_seed, eval_tasks): goals are a seeded shuffle of the 8 goals
repeated (12-13 tasks per goal for 100), start noise from per-task keys. Every algorithm meets the
same tasks, so paired comparisons are possible. An episode runs until success, leaving the map,
or the step limit; the loop stops as soon as every task has ended.
"""

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.limo import LimoEnv, map_data
from vtsrl.networks import Actor, deterministic_action

NUM_GOALS = len(map_data.GOALS)


def task_set(eval_seed: int, num_tasks: int, num_goals: int = NUM_GOALS):
    """(keys (num_tasks, 2), goal_index (num_tasks,)) of the evaluation tasks."""
    k_goals, k_tasks = jax.random.split(jax.random.PRNGKey(eval_seed))
    repeats = -(-num_tasks // num_goals)
    goals = jax.random.permutation(k_goals, jnp.tile(jnp.arange(num_goals), repeats))[:num_tasks]
    return jax.random.split(k_tasks, num_tasks), goals.astype(jnp.int32)


def evaluation_env(env: LimoEnv) -> LimoEnv:
    """The env of the evaluation tasks: no auto-reset, and every task starts where the paper starts,
    whatever curriculum (exploring starts) training used. Shared with the ONNX closed-loop runner."""
    return LimoEnv(dataclasses.replace(env.config, auto_reset=False, random_start_fraction=0.0))


class Tasks(NamedTuple):
    """The evaluation tasks in progress: env states (batched) and per-task running figures."""

    state: object
    ended: jnp.ndarray  # bool
    steps: jnp.ndarray
    time: jnp.ndarray
    ret: jnp.ndarray
    success: jnp.ndarray
    line_steps: jnp.ndarray  # steps that crossed a line or ended inside a region


def start_tasks(eval_env: LimoEnv, keys, goals) -> Tasks:
    zeros = jnp.zeros((goals.shape[0],))
    return Tasks(jax.vmap(eval_env.reset_to_goal)(keys, goals), jnp.zeros(goals.shape, bool), zeros, zeros,
                 zeros, zeros, zeros)


def advance_tasks(eval_env: LimoEnv, tasks: Tasks, action) -> Tasks:
    """One step of every task; an ended task's state is frozen, so it never moves again. The loop
    body of the evaluator, and of the ONNX closed-loop runner (whose actions come from outside)."""
    nxt = jax.vmap(eval_env.step)(tasks.state, action)
    live = ~tasks.ended
    on_line = jnp.maximum(nxt.metrics["crossed_line"], nxt.metrics["in_region"])
    return Tasks(
        state=jax.tree.map(lambda a, b: jnp.where(_expand(live, a), a, b), nxt, tasks.state),
        ended=tasks.ended | (nxt.done > 0), steps=tasks.steps + live,
        time=tasks.time + jnp.where(live, nxt.metrics["duration"], 0.0),
        ret=tasks.ret + jnp.where(live, nxt.reward, 0.0),
        success=jnp.where(live, nxt.metrics["success"], tasks.success),
        line_steps=tasks.line_steps + jnp.where(live, on_line, 0.0))


def task_results(tasks: Tasks, goals) -> dict:
    """Per-task arrays (success, steps, time, return, goal_index, line_steps), as summarize_evaluation reads them."""
    return {"success": tasks.success, "steps": tasks.steps, "time": tasks.time, "return": tasks.ret,
            "goal_index": goals, "line_steps": tasks.line_steps}


def make_evaluator(env: LimoEnv, actor: Actor, eval_seed: int, num_tasks: int) -> Callable:
    """-> evaluate(actor_params) -> dict of per-task arrays (task_results)."""
    eval_env = evaluation_env(env)
    keys, goals = task_set(eval_seed, num_tasks, env.num_goals)
    max_steps = env.config.max_steps

    def evaluate(actor_params):
        def running(carry):
            tasks, t = carry
            return jnp.any(~tasks.ended) & (t < max_steps)

        def body(carry):
            tasks, t = carry
            mean, _ = actor.apply(actor_params, tasks.state.obs)
            return advance_tasks(eval_env, tasks, deterministic_action(mean)), t + 1

        tasks, _ = jax.lax.while_loop(running, body, (start_tasks(eval_env, keys, goals), jnp.zeros((), jnp.int32)))
        return task_results(tasks, goals)

    return evaluate


def _expand(mask, like):
    return mask.reshape(mask.shape + (1,) * (jnp.ndim(like) - 1))


def _solved_stats(name: str, values) -> dict:
    """{name_mean, name_std (ddof 1)} of the solved tasks' values; NaN where too few to define them."""
    values = np.asarray(values, np.float64)
    return {f"{name}_mean": float(values.mean()) if values.size else float("nan"),
            f"{name}_std": float(values.std(ddof=1)) if values.size > 1 else float("nan")}


def summarize_evaluation(per_task: dict, goals=map_data.GOALS) -> dict:
    """Host-side report: overall and per-goal success, energy (actions per task), time per task, and
    the share of tasks that touched a line."""
    r = {k: np.asarray(v) for k, v in per_task.items()}
    success = r["success"] > 0.5
    per_goal = {}
    for g in range(len(goals)):
        mask = r["goal_index"] == g
        per_goal[f"({float(goals[g][0]):g}, {float(goals[g][1]):g})"] = {
            "tasks": int(mask.sum()), "success": float(success[mask].mean()) if mask.any() else float("nan")}
    return {
        "tasks": int(success.size),
        "success_rate": float(success.mean()),
        "min_goal_success": float(np.nanmin([v["success"] for v in per_goal.values()])),
        "per_goal": per_goal,
        "return_mean": float(r["return"].mean()),
        # energy and time over the solved tasks, as in the paper (a failed task has no completion
        # time); NaN when none is solved, since the timeout's step count is no energy figure
        **_solved_stats("energy", r["steps"][success]), **_solved_stats("time", r["time"][success]),
        "steps_all_mean": float(r["steps"].mean()),
        # tasks with a step that crossed a line or ended inside a region (the paper's reward lets a
        # success include them: the line charge does not end the episode)
        "line_task_share": float((r["line_steps"] > 0).mean()),
        "solved_line_task_share": float((r["line_steps"][success] > 0).mean()) if success.any() else float("nan"),
    }
