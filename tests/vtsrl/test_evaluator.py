"""The evaluator on its own: `advance_tasks` against a scripted env whose episodes end at known
steps (so every per-task figure is a hand computation), and `make_evaluator` on the real env with
a policy pinned to one action (time = steps x the decoded duration)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs.limo import LimoEnv
from vtsrl.evaluation import advance_tasks, make_evaluator, start_tasks, task_results
from vtsrl.networks import Actor

END = np.array([2, 5, 3, 1])  # the step at which each scripted task's episode ends
DT = np.array([0.1, 0.2, 0.3, 0.4])  # step k of task i lasts DT[i] * k seconds
REWARD = np.array([1.0, -2.0, 3.0, 0.5])  # per step
GOAL_REACHED = np.array([True, False, True, False])  # how each episode ends (else: out of the map)


class ScriptedEnv:
    """Task i's step k (from 1) lasts DT[i] k s, pays REWARD[i], touches a line at k = 2, and its
    episode ends at k = END[i]; it keeps stepping afterwards (with success 0 and fresh durations),
    so only the evaluator's freezing keeps the figures of an ended task as they were."""

    def reset_to_goal(self, key, goal_index):
        del key
        zero = jnp.zeros(())
        i = goal_index.astype(jnp.int32)
        metrics = {
            name: zero
            for name in (
                "duration",
                "success",
                "crossed_line",
                "in_region",
                "arc_on_line",
                "arc_out_of_map",
                "out_of_map",
            )
        }
        return State(
            pipeline_state={"k": zero, "i": i}, obs=jnp.zeros((2,)), reward=zero, done=zero, metrics=metrics, info={}
        )

    def step(self, state, action):
        del action
        i, k = state.pipeline_state["i"], state.pipeline_state["k"] + 1.0
        end = jnp.asarray(END, jnp.float32)[i]
        at_end = k == end
        success = at_end & jnp.asarray(GOAL_REACHED)[i]
        metrics = dict(
            state.metrics,
            duration=jnp.asarray(DT, jnp.float32)[i] * k,
            success=success.astype(jnp.float32),
            crossed_line=(k == 2).astype(jnp.float32),
            out_of_map=(at_end & ~success).astype(jnp.float32),
        )
        return state.replace(
            pipeline_state={"k": k, "i": i},
            reward=jnp.asarray(REWARD, jnp.float32)[i],
            done=(k >= end).astype(jnp.float32),
            metrics=metrics,
        )


def test_an_ended_task_keeps_its_steps_time_return_success_and_state():
    """After its episode ends a task's steps, time, return, success, line steps and env state
    stay as they were while the others run on: steps = END, time = DT (1 + ... + END), return =
    REWARD END, success as the episode ended, all computed by hand. Catches a figure that keeps
    accumulating after the end, success overwritten by a later step, the ended flag lost, and the
    state moving on."""
    env = ScriptedEnv()
    goals = jnp.arange(4)
    tasks = start_tasks(env, jax.random.split(jax.random.PRNGKey(0), 4), goals)
    advance = jax.jit(lambda t: advance_tasks(env, t, jnp.zeros((4, 3))))
    for _ in range(END.max() + 3):
        tasks = advance(tasks)
    r = {k: np.asarray(v) for k, v in task_results(tasks, goals).items()}
    np.testing.assert_array_equal(r["steps"], END)
    np.testing.assert_allclose(r["time"], DT * END * (END + 1) / 2, rtol=1e-6)
    np.testing.assert_allclose(r["return"], REWARD * END, rtol=1e-6)
    np.testing.assert_array_equal(r["success"], GOAL_REACHED.astype(np.float32))
    np.testing.assert_array_equal(r["line_steps"], (END >= 2).astype(np.float32))  # the line at k = 2, if reached
    np.testing.assert_array_equal(np.asarray(tasks.state.pipeline_state["k"]), END)
    assert np.all(np.asarray(tasks.ended))


def _pinned_actor(action, hidden=(8,)):
    """Actor parameters whose deterministic action is `action` whatever the observation."""
    actor = Actor(hidden, len(action))
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 49)))
    mlp = params["params"]["MLP_0"]
    last = max((k for k in mlp if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    mean = np.arctanh(np.asarray(action, np.float64))
    mlp[last] = {
        "kernel": jnp.zeros_like(mlp[last]["kernel"]),
        "bias": jnp.asarray(np.concatenate([mean, np.zeros(len(action))]), jnp.float32),
    }
    return actor, params


def test_the_evaluator_stops_at_the_step_limit_with_time_steps_times_the_duration():
    """A policy that asks for V_target = 0 never reaches a goal: every task runs to max_steps and
    no further, its time is max_steps x (d_min + (a0 + 1) / 2 (d_max - d_min)) and its success 0.
    Catches the loop running past the limit or stopping early, the time summed wrong, and tasks
    marked solved that are not."""
    max_steps, a0 = 7, 0.5
    env = LimoEnv(dynamics="kinematic", max_steps=max_steps, d_min=0.02, d_max=0.5)
    actor, params = _pinned_actor([a0, 0.0, 0.0])
    r = {k: np.asarray(v) for k, v in jax.jit(make_evaluator(env, actor, 0, 6))(params).items()}
    duration = 0.02 + (a0 + 1) / 2 * (0.5 - 0.02)
    np.testing.assert_array_equal(r["steps"], max_steps)
    np.testing.assert_allclose(r["time"], max_steps * duration, rtol=1e-5)
    np.testing.assert_array_equal(r["success"], 0.0)
    assert r["goal_index"].shape == (6,)


def test_the_summary_reports_each_goals_own_success_and_task_count():
    """Per goal: its tasks' success share and count, keyed "(x, y)" by that goal's coordinates; the
    energy's SD over exactly two solved tasks (scipy's ddof-1 SD); a success flag of exactly 0.5 is
    not a success. Catches the goal mask inverted, the key built from the wrong coordinate, the
    task count's key renamed, the SD left NaN for two values, and the 0.5 threshold made inclusive."""
    from scipy import stats

    from vtsrl.evaluation import summarize_evaluation

    goals = ((1.0, -2.0), (3.0, 4.0), (-0.5, 0.25))
    per_task = {
        "success": np.array([1, 0, 1, 1, 0.5, 0, 1, 0], np.float32),
        "goal_index": np.array([0, 0, 0, 1, 1, 1, 1, 1]),
        "steps": np.array([10, 500, 30, 7, 500, 500, 9, 500]),
        "time": np.linspace(1, 8, 8),
        "return": np.zeros(8),
        "line_steps": np.zeros(8),
    }
    s = summarize_evaluation(per_task, goals=goals)
    assert list(s["per_goal"]) == ["(1, -2)", "(3, 4)", "(-0.5, 0.25)"]
    first, second, third = s["per_goal"].values()
    assert first["tasks"] == 3 and second["tasks"] == 5 and third["tasks"] == 0
    shares = [v for k, v in first.items() if "success" in k]
    assert shares and all(v == pytest.approx(2 / 3) for v in shares)
    assert all(v == pytest.approx(2 / 5) for k, v in second.items() if "success" in k)  # the 0.5 row fails
    assert all(np.isnan(v) for k, v in third.items() if "success" in k)
    rates = [v for k, v in s.items() if k.endswith("success_rate")]
    assert rates and all(v == pytest.approx(4 / 8) for v in rates)
    two = summarize_evaluation({**per_task, "success": np.array([1, 0, 0, 0, 0, 0, 1, 0], np.float32)}, goals=goals)
    assert two["energy_std"] == pytest.approx(stats.tstd([10, 9]))
