"""Clean success (goal reached, no line, region or boundary touched on a move's chord or arc), the
driven arc, the map-aware planner and its demonstrations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fixture_scope import module_except_in_mutation_stats

from envs.limo import LimoEnv, map_data
from envs.limo.env import arc_points
from vtsrl import demonstrations
from vtsrl.evaluation import summarize_evaluation, task_outcomes


def _integrated_arc(p0, theta0, length, turn, count, substeps=20_000):
    """Independent reference: Euler integration of a constant-curvature path in NumPy."""
    s = np.linspace(0.0, 1.0, substeps + 1)
    heading = theta0 + turn * s[:-1]
    ds = length / substeps
    xy = np.concatenate([[p0], p0 + np.cumsum(ds * np.stack([np.cos(heading), np.sin(heading)], 1), axis=0)])
    return xy[np.linspace(0, substeps, count + 1).astype(int)]


@pytest.mark.parametrize("length,turn", [(0.5, 1.2), (0.3, -2.5), (-0.2, 0.7), (0.4, 0.0), (0.4, 1e-6)])
def test_arc_points_follow_a_constant_curvature_path(length, turn):
    """Catches a wrong half-angle, a dropped sinc or a sign slip in the arc's closed form."""
    p0, theta0 = np.array([0.3, -0.4]), 0.9
    got = np.asarray(arc_points(jnp.asarray(p0), theta0, length, turn, 8))
    np.testing.assert_allclose(got, _integrated_arc(p0, theta0, length, turn, 8), atol=1e-4)


def _one_step(env, x, y, theta, action):
    state = env.reset(jax.random.PRNGKey(0))
    limo = state.pipeline_state
    limo = limo.replace(pose=limo.pose.replace(x=jnp.float32(x), y=jnp.float32(y), theta=jnp.float32(theta)))
    return env.step(state.replace(pipeline_state=limo), jnp.asarray(action, jnp.float32))


def _corner_clip():
    """A 0.5 s turning step near the enclosed region's corner at (0.5, 0): the arc swings into the
    region while the chord (along the final heading) stays outside. Found by search over a grid of
    starts (one vmapped step, not one eager step per point), checked below with the NumPy arc."""
    env = LimoEnv(dynamics="kinematic", judge_arc=True)
    xs, ys, steers = np.meshgrid(np.linspace(0.1, 0.45, 15), np.linspace(-0.35, -0.05, 13), [-1.0, 1.0], indexing="ij")
    xs, ys, steers = (a.ravel().astype(np.float32) for a in (xs, ys, steers))

    def step_from(x, y, steer):
        return _one_step(env, x, y, 0.0, jnp.stack([1.0, 1.0, steer]))

    metrics = jax.jit(jax.vmap(step_from))(xs, ys, steers).metrics
    found = np.flatnonzero(
        (np.asarray(metrics["arc_on_line"]) > 0)
        & (np.asarray(metrics["crossed_line"]) + np.asarray(metrics["in_region"]) == 0)
    )
    assert found.size, "no corner-clipping move found"
    i = found[0]  # the first in the same order as a loop over x, then y, then steer
    return float(xs[i]), float(ys[i]), float(steers[i])


def test_an_arc_that_clips_a_region_is_charged_only_when_arcs_are_judged():
    """Catches the arc verdict not reaching the charge, or being charged under line_check='chord'."""
    x, y, steer = _corner_clip()
    v, d = 1.0, 0.5
    turn = v / 0.204 * math.tan(steer) * d
    ref = _integrated_arc(np.array([x, y]), 0.0, v * d, turn, 64)
    inside = [any(_inside(p, poly) for poly in map_data.REGION_POLYGONS) for p in ref]
    assert any(inside), "the NumPy arc must enter a region too"
    chord_env = LimoEnv(dynamics="kinematic", line_crossing="terminate")
    arc_env = LimoEnv(dynamics="kinematic", line_crossing="terminate", line_check="chord_and_arc")
    chord = _one_step(chord_env, x, y, 0.0, [1.0, 1.0, steer])
    arc = _one_step(arc_env, x, y, 0.0, [1.0, 1.0, steer])
    assert float(chord.reward) != -30.0 and float(chord.done) == 0.0
    assert float(arc.reward) == -30.0 and float(arc.done) == 1.0


def _inside(p, polygon):
    """Even-odd rule in plain Python."""
    inside, n = False, len(polygon)
    for i in range(n):
        (ax, ay), (bx, by) = polygon[i], polygon[(i + 1) % n]
        if (ay > p[1]) != (by > p[1]) and p[0] < ax + (p[1] - ay) * (bx - ax) / (by - ay):
            inside = not inside
    return inside


def test_summary_leads_with_clean_success_and_keeps_plain_beside_it():
    """Hand-built tasks: a success through a line is plain but not clean; one clean on its chord
    but not its arc is chord-clean only; energy and time are over the clean successes."""
    per_task = {
        "success": np.array([1, 1, 1, 0, 1, 1, 1, 1], float),
        "line_steps": np.array([0, 2, 0, 0, 0, 0, 0, 0], float),
        "arc_line_steps": np.array([0, 2, 1, 0, 0, 0, 0, 0], float),
        "steps": np.array([4, 3, 5, 500, 6, 7, 8, 9], float),
        "time": np.array([2, 1, 2, 9, 3, 3, 4, 4], float),
        "return": np.zeros(8),
        "goal_index": np.arange(8),
    }
    s = summarize_evaluation(per_task)
    assert s["clean_success_rate"] == 5 / 8 and s["clean_min_goal_success"] == 0.0
    assert s["chord_clean_success_rate"] == 6 / 8 and s["plain_success_rate"] == 7 / 8
    np.testing.assert_allclose(s["energy_mean"], np.mean([4, 6, 7, 8, 9]))
    np.testing.assert_allclose(s["time_std"], np.std([2, 3, 3, 4, 4], ddof=1))
    np.testing.assert_allclose(s["plain_energy_mean"], np.mean([4, 3, 5, 6, 7, 8, 9]))
    goal_1 = s["per_goal"]["(1.2, -1.2)"]
    assert goal_1 == {"tasks": 1, "clean_success": 0.0, "chord_clean_success": 0.0, "plain_success": 1.0}
    np.testing.assert_array_equal(task_outcomes(per_task)["clean"], [1, 0, 0, 0, 1, 1, 1, 1])


def test_planner_drives_every_goal_cleanly():
    """The map-aware baseline on 16 evaluation tasks (2 per goal), kinematic model."""
    from vtsrl.planner import evaluate_planner

    s = evaluate_planner(LimoEnv(dynamics="kinematic"), eval_seed=7, num_tasks=16)
    assert s["clean_success_rate"] == 1.0
    assert 3.0 <= s["energy_mean"] <= 8.0  # a few long moves per task, as the study measured


@pytest.fixture(scope=module_except_in_mutation_stats)
def demo_rows():
    env = LimoEnv(dynamics="kinematic", progress="none", line_crossing="terminate", line_check="chord_and_arc")
    return env, demonstrations.generate(env, jax.random.PRNGKey(3), tasks_per_goal=2, explore_share=0.5)


def test_demonstrations_are_clean_drives_that_end_at_their_goals(demo_rows):
    """Every kept row is line-free; each drive ends on a terminal step at the goal its obs names,
    and the stored R_t is the goal's +500 there and 0 elsewhere (progress='none')."""
    env, rows = demo_rows
    r = jax.tree.map(np.asarray, rows)
    assert r.obs.shape[0] >= 16 and r.action.shape[1] == 3
    assert not r.on_line.any() and not r.out_of_map.any() and (r.charge == 0).all()
    ends = r.terminal > 0
    # a kept drive is a clean one, with one terminal row; from an exploring start (anywhere, any
    # heading) next to a line a one-step lookahead cannot always find a clean first move
    assert 12 <= ends.sum() <= 16
    at = r.next_obs[ends, 0:2] * 1.5
    goal = r.next_obs[ends, 2:4] * 1.5
    assert (np.linalg.norm(at - goal, axis=1) <= env.config.goal_radius + 1e-5).all()
    np.testing.assert_array_equal(r.task_reward, np.where(ends, 500.0, 0.0))
    assert ((r.duration >= 0.02 - 1e-6) & (r.duration <= 0.5 + 1e-6)).all()
    # consecutive rows of one drive chain: a row's next_obs is the following row's obs
    chained = ~ends[:-1]
    np.testing.assert_allclose(r.next_obs[:-1][chained], r.obs[1:][chained], atol=1e-6)


def test_a_demonstration_file_that_does_not_fit_is_refused_naming_the_field(demo_rows, tmp_path):
    env, rows = demo_rows
    path = tmp_path / "demos.npz"
    demonstrations.save(path, rows, env)
    back = demonstrations.load(path, env)
    np.testing.assert_array_equal(np.asarray(back.obs), np.asarray(rows.obs))
    with pytest.raises(ValueError, match="'action_size' = 3 .* allowed: 2"):
        demonstrations.load(path, LimoEnv(dynamics="kinematic", fixed_duration=0.05))
    with pytest.raises(ValueError, match="'goals'"):
        demonstrations.load(path, LimoEnv(dynamics="kinematic", goals=((0.0, -1.2),)))
