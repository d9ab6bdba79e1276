"""vtsrl/evaluation.py piece by piece, against a scripted env whose every figure is known in advance
(so each expected value is a hand computation): the loop body's chord and arc line counts and the
pre-freeze step it also returns, the task runner's step limit and goal order, goal_paths' drawings,
the evaluation env's settings, the task set, task_outcomes and the summary's every entry.

The scripted env stands in for LimoEnv where the evaluator only needs its interface; the runner and
goal_paths build their env with `evaluation_env`, which is replaced by the identity for them (and
checked on its own with a real LimoEnv). Each test takes about a second."""

import dataclasses
import math
import warnings
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State
from flax import struct

from vtsrl import evaluation
from vtsrl.evaluation import (
    advance_tasks,
    goal_paths,
    make_task_runner,
    start_tasks,
    step_tasks,
    summarize_evaluation,
    task_outcomes,
    task_set,
)

END = np.array([2, 5, 3, 1])  # the step at which task i's episode ends
DT = np.array([0.1, 0.2, 0.3, 0.4])  # step k of task i lasts DT[i] * k s
SPEED = 0.5
REWARD = np.array([1.0, -2.0, 3.0, 0.5])
GOAL_REACHED = np.array([True, False, True, True])
# metrics by step k (from 1), for every task but CLEAN_TASK: chord crosses a line at k = 2, ends in
# a region at k = 3; the arc touches a line at k = 1 and leaves the map at k = 4 (a task counts
# those up to its END). CLEAN_TASK reaches its goal touching nothing: the one clean success.
CLEAN_TASK = 2
FAULTY = np.arange(4) != CLEAN_TASK
LINE_STEPS = FAULTY * np.array([sum(k in (2, 3) for k in range(1, e + 1)) for e in END])  # [1, 2, 0, 0]
ARC_STEPS = FAULTY * np.array([sum(k in (1, 4) for k in range(1, e + 1)) for e in END])  # [1, 2, 0, 1]


@struct.dataclass
class Pose:
    x: jnp.ndarray
    y: jnp.ndarray
    v: jnp.ndarray  # the hold's mean speed: SPEED on every step
    theta: jnp.ndarray  # heading 0 throughout


@struct.dataclass
class Robot:
    """The scripted pipeline state: step count, task (goal) index, pose, start x."""

    k: jnp.ndarray
    i: jnp.ndarray
    pose: Pose
    x0: jnp.ndarray


class Scripted:
    """Task i (its goal index) starts at (i + u, 0) with u drawn from its key, and its step k moves it
    to (i + u + k / 10, -k), lasts DT[i] k, pays REWARD[i]; its episode ends at k = END[i], but it
    keeps stepping afterwards (success 0, fresh durations, more line touches), so only the
    evaluator's freezing keeps an ended task's figures. obs is (k, i), a 2-wide leaf. Its line and
    arc touches are those listed above (none for CLEAN_TASK)."""

    num_goals = 4
    goals = ((1.0, 2.0), (3.0, 4.0), (5.0, 6.0), (7.0, 8.0))

    def __init__(self, max_steps=8):
        self.config = SimpleNamespace(max_steps=max_steps)

    def reset_to_goal(self, key, goal_index):
        zero = jnp.zeros(())
        i = goal_index.astype(jnp.int32)
        pose = Pose(x=i + jax.random.uniform(key, ()), y=zero, v=zero, theta=zero)
        metrics = {
            n: zero
            for n in ("duration", "success", "crossed_line", "in_region", "arc_on_line", "arc_out_of_map", "out_of_map")
        }
        return State(
            pipeline_state=Robot(k=zero, i=i, pose=pose, x0=pose.x),
            obs=jnp.stack([zero, 1.0 * i]),
            reward=zero,
            done=zero,
            metrics=metrics,
            info={},
        )

    def step(self, state, action):
        del action
        p = state.pipeline_state
        i, k = p.i, p.k + 1.0
        at_end = k == jnp.asarray(END, jnp.float32)[i]
        success = at_end & jnp.asarray(GOAL_REACHED)[i]
        faulty = jnp.asarray(FAULTY)[i]
        f = lambda b: b.astype(jnp.float32)
        metrics = dict(
            state.metrics,
            duration=jnp.asarray(DT, jnp.float32)[i] * k,
            success=f(success),
            crossed_line=f((k == 2) & faulty),
            in_region=f((k == 3) & faulty),
            arc_on_line=f((k == 1) & faulty),
            arc_out_of_map=f((k == 4) & faulty),
            out_of_map=f(at_end & ~success),
        )
        pose = Pose(x=p.x0 + k / 10, y=-k, v=jnp.full_like(k, SPEED), theta=jnp.zeros_like(k))
        return state.replace(
            pipeline_state=p.replace(k=k, pose=pose),
            obs=jnp.stack([k, 1.0 * i]),
            reward=jnp.asarray(REWARD, jnp.float32)[i],
            done=f(k >= jnp.asarray(END, jnp.float32)[i]),
            metrics=metrics,
        )


def _started(env, n=4):
    return start_tasks(env, jax.random.split(jax.random.PRNGKey(0), n), jnp.arange(n))


def test_start_tasks_begins_every_figure_at_zero_and_no_task_ended():
    """Catches a figure started as something else than zeros of one per task, `ended` not a bool
    array, and the states not reset to each task's own goal."""
    tasks = _started(Scripted())
    assert tasks.ended.dtype == jnp.bool_ and tasks.ended.shape == (4,) and not np.asarray(tasks.ended).any()
    for name in ("steps", "time", "ret", "success", "line_steps", "arc_line_steps"):
        value = np.asarray(getattr(tasks, name))
        assert value.shape == (4,) and not value.any(), name
    np.testing.assert_array_equal(np.asarray(tasks.state.pipeline_state.i), [0, 1, 2, 3])


def test_the_loop_body_counts_chord_and_arc_line_steps_until_each_task_ends():
    """line_steps counts steps whose chord crossed a line or ended in a region, arc_line_steps those
    whose arc touched a line or left the map, both only while the task runs (hand counts above);
    every state leaf (the 2-wide obs too) stays frozen. Catches either term of either maximum lost,
    a frozen task still counting (or counting 1s), the counts subtracted, the freeze mask reshaped
    wrongly for a wider leaf."""
    env = Scripted()
    tasks = _started(env)
    advance = jax.jit(lambda t: advance_tasks(env, t, jnp.zeros((4, 3))))
    for _ in range(END.max() + 3):
        tasks = advance(tasks)
    np.testing.assert_array_equal(np.asarray(tasks.line_steps), LINE_STEPS)
    np.testing.assert_array_equal(np.asarray(tasks.arc_line_steps), ARC_STEPS)
    np.testing.assert_array_equal(np.asarray(tasks.steps), END)
    np.testing.assert_allclose(np.asarray(tasks.time), DT * END * (END + 1) / 2, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tasks.ret), REWARD * END, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(tasks.success), GOAL_REACHED)
    np.testing.assert_array_equal(np.asarray(tasks.state.obs), np.stack([END, np.arange(4)], 1))
    np.testing.assert_allclose(np.asarray(tasks.state.pipeline_state.pose.y), -END)


def test_step_tasks_also_returns_the_env_step_before_the_freeze():
    """The second result is the env's own step of every task from its state before this step, ended
    or not (what the planner's demonstrations record): at the 4th step task 3 (ended at k = 1) steps
    to k = 2 there but stays at 1 in the tasks. Catches the step taken from the wrong state, and the
    pair's order."""
    env = Scripted()
    tasks = _started(env)
    step = jax.jit(lambda t: step_tasks(env, t, jnp.zeros((4, 3))))
    for _ in range(3):
        tasks, nxt = step(tasks)
    tasks, nxt = step(tasks)
    np.testing.assert_array_equal(np.asarray(nxt.pipeline_state.k), [3, 4, 4, 2])
    np.testing.assert_array_equal(np.asarray(tasks.state.pipeline_state.k), [2, 4, 3, 1])
    np.testing.assert_array_equal(np.asarray(nxt.done), [1, 0, 1, 1])


def test_the_task_runner_stops_at_the_step_limit_and_reports_goals_in_task_order(monkeypatch):
    """max_steps 4 with task 1's episode 5 steps long: the loop stops after 4 steps with task 1
    unfinished (steps min(END, 4) per task, by its goal index), and the goal index of each task is
    the task set's. Catches the loop's condition with `|`, `<=` or `any(ended)`, its counter
    stepping by 2 or down, the policy called without its params or state, and the goal order lost."""
    monkeypatch.setattr(evaluation, "evaluation_env", lambda env: env)
    env = Scripted(max_steps=4)
    policy = lambda params, state: jnp.broadcast_to(params, (state.obs.shape[0], 3))

    r = {
        k: np.asarray(v) for k, v in jax.jit(lambda p: make_task_runner(env, 3, 8)(policy, p))(jnp.float32(0.5)).items()
    }
    _, goals = task_set(3, 8, 4)
    np.testing.assert_array_equal(r["goal_index"], np.asarray(goals))
    assert sorted(r["goal_index"].tolist()) == [0, 0, 1, 1, 2, 2, 3, 3]
    np.testing.assert_array_equal(r["steps"], np.minimum(END, 4)[r["goal_index"]])
    np.testing.assert_array_equal(r["success"], (GOAL_REACHED & (END <= 4))[r["goal_index"]])
    np.testing.assert_array_equal(r["arc_line_steps"], np.array([1, 2, 0, 1])[r["goal_index"]])
    assert set(r) == {"success", "steps", "time", "return", "goal_index", "line_steps", "arc_line_steps"}


def test_goal_paths_draws_each_goals_drive_until_it_ends(monkeypatch):
    """Per goal g (task g, key PRNGKey(seed + g)): xy is the start then one point per step taken,
    durations DT[g] k for k = 1..END[g], its outcome and line counts. Catches the keys' seed rule
    (and its default seed 0), the steps cut at the wrong count, a wrong entry name, durations not
    differenced from 0, and clean and plain outcomes swapped or the clean flag lost. Each step's arc
    (steering 0, heading 0) is the straight segment from its start along x of length SPEED * its
    duration."""
    monkeypatch.setattr(evaluation, "evaluation_env", lambda env: env)
    env = Scripted(max_steps=6)
    policy = lambda params, state: jnp.zeros((state.obs.shape[0], 3))
    for seed, paths in ((0, goal_paths(env, policy, None)), (5, goal_paths(env, policy, None, seed=5))):
        assert len(paths) == 4
        for g, path in enumerate(paths):
            assert set(path) == {"goal", "xy", "arcs", "durations", "clean", "success", "line_steps", "arc_line_steps"}
            x0 = g + float(jax.random.uniform(jax.random.PRNGKey(seed + g), ()))
            k = np.arange(1, END[g] + 1)
            expected = np.stack([np.r_[x0, x0 + k / 10], np.r_[0.0, -k]], 1)
            np.testing.assert_allclose(path["xy"], expected, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(path["durations"], DT[g] * k, rtol=1e-5)
            s = np.linspace(0.0, 1.0, 9)[None, :, None]
            straight = expected[:-1, None, :] + s * np.stack([SPEED * DT[g] * k, 0 * k], 1)[:, None, :]
            np.testing.assert_allclose(path["arcs"], straight, rtol=1e-5, atol=1e-6)
            assert path["goal"] == env.goals[g]
            assert path["success"] == bool(GOAL_REACHED[g])
            assert path["clean"] == bool(GOAL_REACHED[g] and LINE_STEPS[g] == 0 and ARC_STEPS[g] == 0)
            assert (path["line_steps"], path["arc_line_steps"]) == (LINE_STEPS[g], ARC_STEPS[g])
    # task 2 is the clean success; task 3 reaches its goal in one step with an arc fault: plain only
    assert paths[2]["clean"] and paths[2]["success"]
    assert paths[3]["success"] and not paths[3]["clean"]


def test_the_evaluation_env_keeps_the_env_but_never_resets_starts_at_the_papers_start_and_judges_arcs():
    """Catches any of the three settings left out or flipped, and the env's other settings lost."""
    from envs.limo import LimoEnv

    env = LimoEnv(dynamics="kinematic", max_steps=33, random_start_fraction=0.5, d_min=0.03)
    assert env.config.auto_reset and not env.config.judge_arc
    c = evaluation.evaluation_env(env).config
    assert (c.auto_reset, c.random_start_fraction, c.judge_arc) == (False, 0.0, True)
    assert dataclasses.replace(c, auto_reset=True, random_start_fraction=0.5, judge_arc=False) == env.config


def test_the_task_set_spreads_tasks_evenly_over_the_goals_with_distinct_keys():
    """10 tasks over 8 goals: no goal more than twice (a shuffle of two rounds, cut), int32 goal
    indices, 10 distinct keys; another seed shuffles differently. Catches the round count's rounding
    (or sign) wrong, the goals made float, the keys drawn for the wrong count."""
    keys, goals = task_set(4, 10, 8)
    goals = np.asarray(goals)
    assert goals.dtype == np.int32 and goals.shape == (10,)
    counts = np.bincount(goals, minlength=8)
    assert counts.max() <= 2 and counts.sum() == 10  # at most two rounds of the goals
    assert np.asarray(keys).shape == (10, 2) and len({tuple(k) for k in np.asarray(keys).tolist()}) == 10
    others = [np.asarray(task_set(s, 10, 8)[1]) for s in (5, 6)]
    assert any(not np.array_equal(goals, o) for o in others)
    np.testing.assert_array_equal(np.sort(np.asarray(task_set(4, 16, 8)[1])), np.repeat(np.arange(8), 2))


def test_task_outcomes_judges_plain_chord_and_arc_and_reads_no_arc_as_clean():
    """success > 0.5 is plain success; chord-clean needs no line step; clean needs no arc fault too;
    without arc counts (older results) chord-clean is clean. Catches each mask's operator or
    threshold changed and the arc count's default lost."""
    per_task = {
        "success": np.array([1.0, 1.0, 1.0, 0.0, 0.5, 0.6]),
        "line_steps": np.array([0, 1, 0, 0, 0, 0.0]),
        "arc_line_steps": np.array([0, 0, 2, 0, 0, 1.0]),
    }
    out = task_outcomes(per_task)
    assert set(out) == {"clean", "chord_clean", "plain"}
    np.testing.assert_array_equal(out["plain"], [1, 1, 1, 0, 0, 1])
    np.testing.assert_array_equal(out["chord_clean"], [1, 0, 1, 0, 0, 1])
    np.testing.assert_array_equal(out["clean"], [1, 0, 0, 0, 0, 0])
    without_arc = task_outcomes({k: v for k, v in per_task.items() if k != "arc_line_steps"})
    np.testing.assert_array_equal(without_arc["clean"], [1, 0, 1, 0, 0, 1])


def test_the_summary_reports_every_figure_by_its_name():
    """Six hand-built tasks over two goals; the whole summary (every key, every value) written out by
    hand. Catches any entry renamed, any figure taken over the wrong tasks (clean, plain, all), a
    line-share threshold moved, a per-goal figure from the other goal, the SD's ddof."""
    per_task = {
        "success": np.array([1, 1, 0, 1, 1, 0.4]),
        "line_steps": np.array([0, 1, 3, 0, 0, 0]),
        "arc_line_steps": np.array([0, 0, 0, 3, 0, 0]),
        "steps": np.array([4, 6, 50, 8, 10, 50]),
        "time": np.array([1.0, 2.0, 9.0, 3.0, 5.0, 9.0]),
        "return": np.array([10, 20, -5, 30, 40, -1.0]),
        "goal_index": np.array([0, 0, 1, 1, 1, 1]),
    }
    # plain [1 1 0 1 1 0], chord-clean [1 0 0 1 1 0], clean [1 0 0 0 1 0]
    expected = {
        "tasks": 6,
        "clean_success_rate": 2 / 6,
        "clean_min_goal_success": 1 / 4,
        "per_goal": {
            "(1, 2)": {"tasks": 2, "clean_success": 1 / 2, "chord_clean_success": 1 / 2, "plain_success": 1.0},
            "(3, 4)": {"tasks": 4, "clean_success": 1 / 4, "chord_clean_success": 1 / 2, "plain_success": 1 / 2},
        },
        "energy_mean": 7.0,
        "energy_std": math.sqrt(18),
        "time_mean": 3.0,
        "time_std": math.sqrt(8),
        "chord_clean_success_rate": 3 / 6,
        "chord_clean_min_goal_success": 1 / 2,
        "plain_success_rate": 4 / 6,
        "plain_min_goal_success": 1 / 2,
        "plain_energy_mean": 7.0,
        "plain_energy_std": math.sqrt(20 / 3),
        "plain_time_mean": 2.75,
        "plain_time_std": math.sqrt(8.75 / 3),
        "return_mean": 94 / 6,
        "steps_all_mean": 128 / 6,
        "line_task_share": 2 / 6,
        "solved_line_task_share": 1 / 4,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy warning (a mean of no values, an SD of one)
        got = summarize_evaluation(per_task, goals=((1.0, 2.0), (3.0, 4.0)))
    assert list(got) == list(expected)
    for key, value in expected.items():
        if key == "per_goal":
            assert got[key] == {g: pytest.approx(v) for g, v in value.items()}
        else:
            assert got[key] == pytest.approx(value), key
    # nothing solved, and a goal without tasks: the solved-only figures and that goal's are NaN, the
    # rest still defined, all without a NumPy warning; one solved task has a mean but no SD
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        none = summarize_evaluation({**per_task, "success": np.zeros(6)}, goals=((1.0, 2.0), (3.0, 4.0), (5.0, 6.0)))
        one = summarize_evaluation({**per_task, "success": np.eye(6)[4]}, goals=((1.0, 2.0), (3.0, 4.0)))
    assert all(
        math.isnan(none[k])
        for k in ("energy_mean", "energy_std", "plain_time_mean", "plain_time_std", "solved_line_task_share")
    )
    assert all(math.isnan(v) for k, v in none["per_goal"]["(5, 6)"].items() if k != "tasks")
    assert none["per_goal"]["(5, 6)"]["tasks"] == 0 and none["clean_min_goal_success"] == 0.0
    assert none["line_task_share"] == pytest.approx(2 / 6) and none["return_mean"] == pytest.approx(94 / 6)
    assert one["energy_mean"] == 10.0 and one["time_mean"] == 5.0 and math.isnan(one["energy_std"])


def test_the_summarys_means_and_sds_are_taken_in_float64():
    """The evaluator's per-task times are float32; the summary's mean and SD over 1,000 tasks are
    those of the float64 values (NumPy in float64), not float32 sums' (which differ here by more
    than 1e-9 relative). Catches the float64 conversion dropped."""
    rng = np.random.default_rng(3)
    time = rng.uniform(0.5, 30.0, 1000).astype(np.float32)
    per_task = {
        "success": np.ones(1000, np.float32),
        "line_steps": np.zeros(1000, np.float32),
        "arc_line_steps": np.zeros(1000, np.float32),
        "steps": np.full(1000, 5.0, np.float32),
        "time": time,
        "return": np.zeros(1000, np.float32),
        "goal_index": np.arange(1000) % 2,
    }
    s = summarize_evaluation(per_task, goals=((1.0, 2.0), (3.0, 4.0)))
    exact = time.astype(np.float64)
    assert abs(float(time.mean()) - exact.mean()) > 1e-9 * exact.mean()  # float32 would show
    assert s["time_mean"] == pytest.approx(exact.mean(), rel=1e-12)
    assert s["time_std"] == pytest.approx(exact.std(ddof=1), rel=1e-12)
