"""Jitted evaluation of the deterministic policy on a fixed, seeded set of tasks.

The task set depends only on (eval_seed, eval_tasks): goals are a seeded shuffle of the 8 goals
repeated (12-13 tasks per goal for 100), start noise from per-task keys. Every algorithm meets the
same tasks, so paired comparisons are possible. An episode runs until success, leaving the map,
or the step limit; the loop stops as soon as every task has ended.
"""

import dataclasses
from typing import Callable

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


def make_evaluator(env: LimoEnv, actor: Actor, eval_seed: int, num_tasks: int) -> Callable:
    """-> evaluate(actor_params) -> dict of per-task arrays (success, steps, time, return, goal)."""
    eval_env = evaluation_env(env)
    keys, goals = task_set(eval_seed, num_tasks, env.num_goals)
    max_steps = env.config.max_steps

    def evaluate(actor_params):
        state = jax.vmap(eval_env.reset_to_goal)(keys, goals)
        zeros = jnp.zeros((num_tasks,))
        init = (state, jnp.zeros((num_tasks,), bool), zeros, zeros, zeros, zeros, zeros, jnp.zeros((), jnp.int32))

        def running(carry):
            return jnp.any(~carry[1]) & (carry[7] < max_steps)

        def body(carry):
            state, ended, steps, time, ret, success, line_steps, t = carry
            mean, _ = actor.apply(actor_params, state.obs)
            nxt = jax.vmap(eval_env.step)(state, deterministic_action(mean))
            live = ~ended
            steps = steps + live
            time = time + jnp.where(live, nxt.metrics["duration"], 0.0)
            ret = ret + jnp.where(live, nxt.reward, 0.0)
            success = jnp.where(live, nxt.metrics["success"], success)
            on_line = jnp.maximum(nxt.metrics["crossed_line"], nxt.metrics["in_region"])
            line_steps = line_steps + jnp.where(live, on_line, 0.0)
            # an ended episode's state is frozen, so a finished task never moves again
            state = jax.tree.map(lambda a, b: jnp.where(_expand(live, a), a, b), nxt, state)
            ended = ended | (nxt.done > 0)
            return state, ended, steps, time, ret, success, line_steps, t + 1

        _, _, steps, time, ret, success, line_steps, _ = jax.lax.while_loop(running, body, init)
        return {"success": success, "steps": steps, "time": time, "return": ret, "goal_index": goals,
                "line_steps": line_steps}

    return evaluate


def _expand(mask, like):
    return mask.reshape(mask.shape + (1,) * (jnp.ndim(like) - 1))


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
    solved = success if success.any() else np.ones_like(success)
    return {
        "tasks": int(success.size),
        "success_rate": float(success.mean()),
        "min_goal_success": float(np.nanmin([v["success"] for v in per_goal.values()])),
        "per_goal": per_goal,
        "return_mean": float(r["return"].mean()),
        # energy and time over the solved tasks, as in the paper (a failed task has no completion time)
        "energy_mean": float(r["steps"][solved].mean()),
        "energy_std": float(r["steps"][solved].std(ddof=1)) if solved.sum() > 1 else 0.0,
        "time_mean": float(r["time"][solved].mean()),
        "time_std": float(r["time"][solved].std(ddof=1)) if solved.sum() > 1 else 0.0,
        "steps_all_mean": float(r["steps"].mean()),
        # tasks with a step that crossed a line or ended inside a region (the paper's reward lets a
        # success include them: the line charge does not end the episode)
        **({"line_task_share": float((r["line_steps"] > 0).mean()),
            "solved_line_task_share": float((r["line_steps"][success] > 0).mean()) if success.any() else float("nan")}
           if "line_steps" in r else {}),
    }
