"""LimoEnv against its contract (docs/reference.md) and the independent NumPy reference
(numpy_reference.py beside this file)."""

import functools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from jax.experimental import checkify

from envs.limo import LimoEnv
from envs.limo.kinematics import Pose

EXAMPLES = settings(max_examples=60, deadline=None)
TOL = 1e-4
KEY = jax.random.PRNGKey(0)


@functools.lru_cache(maxsize=None)
def tools(**config):
    """An env and its jitted reset, step and `place` (a reset with a chosen goal, then the pose and
    distances overwritten), compiled once per config for the whole module."""
    env = LimoEnv(**{"dynamics": "kinematic", **config})  # the NumPy reference is kinematic

    def place(key, goal_index, pose, d0, d_prev):
        state = env.reset_to_goal(key, goal_index)
        limo = state.pipeline_state
        limo = limo.replace(
            pose=Pose(x=pose[0], y=pose[1], v=pose[2], theta=pose[3]),
            start_distance=jnp.where(d0 < 0, limo.start_distance, d0),
            last_distance=jnp.where(d_prev < 0, limo.last_distance, d_prev),
        )
        return state.replace(pipeline_state=limo)

    return SimpleNamespace(
        env=env,
        reset=jax.jit(env.reset),
        step=jax.jit(env.step),
        place=jax.jit(place),
        vplace=jax.jit(jax.vmap(place)),
        vstep=jax.jit(jax.vmap(env.step)),
    )


def tools_for(progress):
    return tools(progress="delta") if progress == "delta" else tools()  # "paper" is the default


def placed(t, goal_index, x, y, theta=0.0, v=0.0, d0=-1.0, d_prev=-1.0, key=KEY):
    return t.place(
        key, np.int32(goal_index), np.asarray([x, y, v, theta], np.float32), np.float32(d0), np.float32(d_prev)
    )


def action(duration, v_target, delta):
    """Inverse of the duration map D = 0.02 + (a0 + 1) / 2 * 0.48."""
    return np.asarray([2 * (duration - ref.D_MIN) / (ref.D_MAX - ref.D_MIN) - 1, v_target, delta], np.float32)


def as_np(state):
    return jax.tree.map(np.asarray, state)


# --- against the NumPy reference ------------------------------------------------------------------
@EXAMPLES
@given(
    x=st.floats(-1.4, 1.4),
    y=st.floats(-1.4, 1.4),
    v=st.floats(-1, 1),
    theta=st.floats(-math.pi, math.pi),
    goal_index=st.integers(0, 7),
    d0=st.floats(0, 3),
    d_prev=st.floats(0, 3),
    act=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
    progress=st.sampled_from(["paper", "delta"]),
)
def test_step_matches_reference(x, y, v, theta, goal_index, d0, d_prev, act, progress):
    """Kinematics, task reward, termination flags and the whole next observation of one step."""
    assume(ref.inside_map((x, y)) and ref.distance_to_segments((x, y)) > 1e-3)
    goal = ref.GOALS[goal_index]
    expected = ref.env_step(x, y, v, theta, goal, d0, d_prev, act, progress)
    p0, p1 = np.array([x, y]), expected["p1"]
    # Verdicts that float32 rounding could flip are not disagreements.
    assume(ref.distance_to_segments(p1) > 1e-3)
    assume(not any(ref.crossing_is_ambiguous(p0, p1, s, TOL) for s in ref.ALL_SEGMENTS))
    assume(abs(np.linalg.norm(p1 - goal) - ref.GOAL_RADIUS) > TOL)

    t = tools_for(progress)
    state = t.step(placed(t, goal_index, x, y, theta, v, d0, d_prev), np.asarray(act, np.float32))
    got = as_np(state)
    assert float(got.reward) == pytest.approx(expected["reward"], abs=TOL)
    assert bool(got.info["terminated"]) == expected["terminated"]
    assert bool(got.done) == expected["terminated"]  # one step in: no truncation
    assert not got.info["truncation"]
    for flag in ("out_of_map", "crossed_line", "in_region", "success"):
        assert bool(got.metrics[flag]) == expected[flag], flag
    assert float(got.metrics["duration"]) == pytest.approx(expected["duration"], abs=1e-6)

    obs, want = got.info["final_obs"], expected["obs"]
    np.testing.assert_allclose(obs[:5], want[:5], atol=TOL)
    # theta / pi wraps at +-1: compare on the circle.
    assert abs(math.remainder(math.pi * (obs[5] - want[5]), 2 * math.pi)) < 10 * TOL
    np.testing.assert_allclose(obs[6:9], want[6:9], atol=TOL)
    for k in range(ref.NUM_RAYS):
        angle = expected["obs"][5] * math.pi + 2 * math.pi * k / ref.NUM_RAYS
        reach = np.linalg.norm(want[9 + 2 * k : 11 + 2 * k] * ref.SCALE - p1)
        if not ref.ray_is_degenerate(p1, angle, reach, TOL):
            np.testing.assert_allclose(obs[9 + 2 * k : 11 + 2 * k], want[9 + 2 * k : 11 + 2 * k], atol=TOL)
    if not expected["terminated"]:
        np.testing.assert_array_equal(got.obs, obs)  # no auto-reset on a step that goes on


def test_observation_layout():
    """49 floats: [0:2] pos/1.5, [2:4] goal/1.5, [4] V, [5] theta/pi, [6] (D-0.02)/0.48, [7:9] the
    clipped command, [9:49] lidar hits (x, y) / 1.5, ray by ray, interleaved, ray 0 along the heading."""
    t = tools()
    assert t.env.observation_size == 49 and t.env.action_size == 3
    first = as_np(t.reset(KEY))
    assert first.obs.shape == (49,) and first.obs.dtype == np.float32
    limo = first.pipeline_state
    np.testing.assert_allclose(first.obs[0:2], np.array([limo.pose.x, limo.pose.y]) / 1.5, atol=1e-6)
    np.testing.assert_allclose(first.obs[2:4], limo.goal / 1.5, atol=1e-6)
    np.testing.assert_array_equal(first.obs[4:5], 0.0)
    np.testing.assert_array_equal(first.obs[6:9], 0.0)  # nothing executed yet: D_min, (0, 0)
    _, lidar = ref.lidar((limo.pose.x, limo.pose.y), float(limo.pose.theta))
    np.testing.assert_allclose(first.obs[9:], lidar.reshape(-1) / 1.5, atol=TOL)

    # Placed in the pocket's mouth facing +x (goal 7), one step of 0.26 s at 0.5 m/s, no steering.
    state = as_np(t.step(placed(t, 7, -0.4, -0.55, theta=0.0), action(0.26, 0.5, 0.0)))
    obs = state.obs
    np.testing.assert_allclose(obs[0:2], np.array([-0.27, -0.55]) / 1.5, atol=1e-6)
    np.testing.assert_allclose(obs[2:4], np.array([0.0, -1.2]) / 1.5, atol=1e-6)
    assert obs[4] == pytest.approx(0.5) and obs[5] == pytest.approx(0.0, abs=1e-7)
    assert obs[6] == pytest.approx(0.5, abs=1e-6)  # (0.26 - 0.02) / 0.48
    np.testing.assert_allclose(obs[7:9], [0.5, 0.0], atol=1e-7)
    np.testing.assert_allclose(obs[9:11], np.array([0.5, -0.55]) / 1.5, atol=TOL)  # ray 0: right-down's wall
    np.testing.assert_allclose(obs[19:21], np.array([-0.27, -0.3]) / 1.5, atol=TOL)  # ray 5 (+90 deg): pocket top
    np.testing.assert_allclose(obs[29:31], np.array([-0.57, -0.55]) / 1.5, atol=TOL)  # ray 10 (180 deg): back wall

    # Turning: theta is tracked, wrapped and divided by pi.
    state = as_np(t.step(placed(t, 7, -0.3, -0.5, theta=3.1), action(0.5, 0.4, 0.3)))
    expected_theta = ref.wrap_angle(3.1 + 0.4 / ref.WHEELBASE * math.tan(0.3) * 0.5)
    assert state.obs[5] == pytest.approx(expected_theta / math.pi, abs=1e-5)
    assert -1 <= state.obs[5] <= 1


def test_metrics_carry_duration_flags_and_time():
    t = tools()
    s1 = t.step(placed(t, 7, -0.4, -0.55), action(0.1, 0.2, 0.0))
    s2 = as_np(t.step(s1, action(0.3, 0.2, 0.0)))
    assert float(s2.metrics["duration"]) == pytest.approx(0.3)
    assert float(s2.metrics["episode_time"]) == pytest.approx(0.4)
    for flag in ("success", "in_region", "out_of_map", "crossed_line"):
        assert float(s2.metrics[flag]) == 0.0


# --- reward order, termination, truncation ----------------------------------------------------
def test_boundary_terminates_with_minus_100():
    t = tools()
    state = as_np(t.step(placed(t, 4, 1.3, 0.3, theta=0.0), action(0.5, 1.0, 0.0)))
    assert state.reward == -100 and state.done == 1 and state.info["terminated"] == 1
    assert state.info["truncation"] == 0 and state.metrics["out_of_map"] == 1


def test_boundary_is_checked_before_the_goal():
    """Goal (1.2, 1.2)'s success circle reaches past the cut corner x + y = 2.6: ending at
    (1.32, 1.32), 0.17 m from the goal but outside the map, is -100, not success."""
    t = tools()
    state = as_np(t.step(placed(t, 0, 1.25, 1.25, theta=math.pi / 4), action(0.1, 0.99, 0.0)))
    assert np.linalg.norm(np.asarray(state.info["final_obs"][0:2]) * 1.5 - (1.2, 1.2)) < 0.2
    assert state.reward == -100 and state.done == 1 and state.metrics["success"] == 0


def test_crossing_inner_lines_costs_30_and_goes_on():
    """Straight up through the C's top arm, from the pocket to the free gap above it."""
    t = tools()
    state = as_np(t.step(placed(t, 5, -0.3, -0.4, theta=math.pi / 2), action(0.45, 1.0, 0.0)))
    assert state.info["final_obs"][1] * 1.5 == pytest.approx(0.05, abs=1e-5)
    assert state.reward == -30 and state.done == 0 and state.info["terminated"] == 0
    assert state.metrics["crossed_line"] == 1 and state.metrics["in_region"] == 0


def test_line_crossing_terminate_ends_the_episode_on_a_line_only():
    t = tools(line_crossing="terminate")
    crossed = as_np(t.step(placed(t, 5, -0.3, -0.4, theta=math.pi / 2), action(0.45, 1.0, 0.0)))
    assert crossed.reward == -30 and crossed.done == 1 and crossed.info["terminated"] == 1
    assert crossed.metrics["success"] == 0
    free = as_np(t.step(placed(t, 5, -0.3, -0.5, theta=0.0), action(0.1, 0.5, 0.0)))  # along the pocket
    assert free.done == 0 and free.metrics["crossed_line"] == 0
    with pytest.raises(ValueError, match="line_crossing"):
        LimoEnv(dynamics="kinematic", line_crossing="stop")


def test_a_move_within_the_line_clearance_counts_as_touching_the_line_but_not_in_evaluations():
    """Along the pocket 3 cm below its top wall (y = -0.3): clear of the line itself, inside a
    5 cm clearance (charged, ended), outside a 2 cm one; the evaluation env judges the line itself."""
    from vtsrl.evaluation import evaluation_env

    move = lambda t: as_np(t.step(placed(t, 5, -0.4, -0.33, theta=0.0), action(0.2, 0.5, 0.0)))
    plain, near, narrow = (tools(line_crossing="terminate", line_clearance=c) for c in (0.0, 0.05, 0.02))
    assert move(plain).metrics["crossed_line"] == 0 and move(narrow).metrics["crossed_line"] == 0
    touched = move(near)
    assert touched.metrics["crossed_line"] == 1 and touched.reward == -30 and touched.done == 1
    judge = evaluation_env(near.env)
    assert judge.config.line_clearance == 0.0
    state = jax.jit(judge.step)(placed(near, 5, -0.4, -0.33, theta=0.0), action(0.2, 0.5, 0.0))
    assert state.metrics["crossed_line"] == 0
    with pytest.raises(ValueError, match=r"line_clearance=0.2 is out of range; allowed: \[0, 0.15\] m"):
        LimoEnv(dynamics="kinematic", line_clearance=0.2)


def test_every_step_inside_a_region_costs_30():
    t = tools()
    state = placed(t, 2, -0.8, -0.5)  # the back of the C
    for _ in range(5):
        state = t.step(state, action(0.2, 0.05, 0.0))
        assert float(state.reward) == -30 and float(state.done) == 0 and float(state.metrics["in_region"]) == 1


def test_line_is_checked_before_the_goal():
    """Leaving the left-up region across its top edge to 0.11 m from goal (0, 1.2): -30, no success."""
    t = tools()
    state = as_np(t.step(placed(t, 5, -0.05, 0.95, theta=math.pi / 2), action(0.15, 1.0, 0.0)))
    assert np.linalg.norm(state.info["final_obs"][0:2] * 1.5 - (0, 1.2)) < 0.2
    assert state.reward == -30 and state.done == 0 and state.metrics["success"] == 0


def test_goal_within_radius_pays_500_and_terminates():
    t = tools()
    state = as_np(t.step(placed(t, 4, 1.2, 0.3, theta=-math.pi / 2), action(0.15, 1.0, 0.0)))
    assert state.reward == 500 and state.done == 1 and state.info["terminated"] == 1
    assert state.metrics["success"] == 1 and state.info["truncation"] == 0
    # 0.21 m away is not yet there.
    state = as_np(t.step(placed(t, 4, 1.2, 0.3, theta=-math.pi / 2), action(0.09, 1.0, 0.0)))
    assert state.done == 0 and state.reward != 500


@pytest.mark.parametrize("progress", ["paper", "delta"])
def test_progress_terms(progress):
    """paper: d0 - d, paid on every step; delta: d_prev - d."""
    t = tools_for(progress)
    goal = ref.GOALS[7]
    state = placed(t, 7, -0.4, -0.55, theta=0.0, d0=1.5, d_prev=1.2)
    for step in range(3):
        state = t.step(state, action(0.2, 0.5, 0.0))
        d = np.linalg.norm(np.array([-0.4 + 0.1 * (step + 1), -0.55]) - goal)
        d_before = np.linalg.norm(np.array([-0.4 + 0.1 * step, -0.55]) - goal) if step else 1.2
        want = 1.5 - d if progress == "paper" else d_before - d
        assert float(state.reward) == pytest.approx(want, abs=1e-5)


def _stand_still(t, state, steps):
    """lax.scan of a zero-velocity action: (final state, per-step done, truncation, terminated, reward)."""
    still = jnp.asarray(action(0.1, 0.0, 0.0))

    @jax.jit
    def run(state):
        def body(s, _):
            s = t.env.step(s, still)
            return s, (s.done, s.info["truncation"], s.info["terminated"], s.reward)

        return jax.lax.scan(body, state, None, length=steps)

    return run(state)


D0_FROM_START = float(np.linalg.norm(ref.START - ref.GOALS[7]))


def test_truncation_at_500_steps_with_auto_reset():
    t = tools()
    state, (done, truncation, terminated, reward) = _stand_still(t, placed(t, 7, -0.2, -0.5, d0=D0_FROM_START), 501)
    done, truncation = np.asarray(done), np.asarray(truncation)
    assert np.flatnonzero(done).tolist() == [499]
    assert np.flatnonzero(truncation).tolist() == [499]
    assert not np.asarray(terminated).any()
    np.testing.assert_allclose(np.asarray(reward), 0.0, atol=1e-6)  # standing still: d = d0
    assert int(state.pipeline_state.steps) == 1  # reset after step 500, then one more step


def test_truncation_without_auto_reset_keeps_the_final_state():
    t = tools(auto_reset=False)
    state, (done, truncation, _, _) = _stand_still(t, placed(t, 7, -0.2, -0.5, d0=D0_FROM_START), 500)
    assert np.asarray(done)[-1] == 1 and np.asarray(truncation)[-1] == 1 and not np.asarray(done)[:-1].any()
    assert int(state.pipeline_state.steps) == 500
    np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(state.info["final_obs"]))
    assert float(state.pipeline_state.pose.x) == pytest.approx(-0.2)


def test_auto_reset_after_termination():
    """The episode ends at the goal; the returned state is a fresh start, the goal-side observation
    kept in info["final_obs"]."""
    t = tools()
    state = as_np(t.step(placed(t, 4, 1.2, 0.3, theta=-math.pi / 2), action(0.15, 1.0, 0.0)))
    assert state.done == 1
    np.testing.assert_allclose(state.info["final_obs"][0:2] * 1.5, (1.2, 0.15), atol=1e-5)
    np.testing.assert_allclose(state.info["final_obs"][2:4] * 1.5, (1.2, 0.0), atol=1e-6)
    limo = state.pipeline_state
    assert limo.steps == 0 and limo.elapsed == 0 and limo.pose.v == 0
    assert np.all(np.abs(np.array([limo.pose.x, limo.pose.y]) - ref.START) <= ref.START_NOISE + 1e-6)
    np.testing.assert_allclose(state.obs[0:2] * 1.5, (limo.pose.x, limo.pose.y), atol=1e-5)
    np.testing.assert_allclose(state.obs[2:4] * 1.5, limo.goal, atol=1e-6)
    np.testing.assert_array_equal(state.obs[4], 0.0)
    np.testing.assert_array_equal(state.obs[6:9], 0.0)
    assert limo.start_distance == pytest.approx(
        np.linalg.norm(np.array([limo.pose.x, limo.pose.y]) - limo.goal), abs=1e-5
    )


def test_auto_reset_draws_from_the_key_in_the_state():
    """Not brax's trap (every reset a copy of the first): with episodes of one step, 400 auto-resets
    in a row give 400 different starts and every goal; the draw depends on the state's key only."""
    t = tools(max_steps=1)
    still = jnp.asarray(action(0.1, 0.0, 0.0))

    @jax.jit
    def run(state):
        def body(s, _):
            s = t.env.step(s, still)
            return s, (s.pipeline_state.pose.x, s.pipeline_state.pose.y, s.pipeline_state.goal_index, s.done)

        return jax.lax.scan(body, state, None, length=400)

    _, (xs, ys, goals, done) = run(t.reset(KEY))
    xs, ys, goals = np.asarray(xs), np.asarray(ys), np.asarray(goals)
    assert np.asarray(done).all()
    assert len(np.unique(np.stack([xs, ys], 1), axis=0)) == 400
    assert set(goals.tolist()) == set(range(8))
    assert np.all(np.abs(xs - ref.START[0]) <= ref.START_NOISE + 1e-6)
    assert np.all(np.abs(ys - ref.START[1]) <= ref.START_NOISE + 1e-6)

    state = placed(t, 4, 1.2, 0.3)
    same = as_np(t.step(state, still))
    again = as_np(t.step(state, still))
    other_key = state.replace(pipeline_state=state.pipeline_state.replace(key=jax.random.PRNGKey(123)))
    other = as_np(t.step(other_key, still))
    np.testing.assert_array_equal(same.obs, again.obs)
    assert not np.array_equal(same.obs[0:2], other.obs[0:2])


def test_no_auto_reset_keeps_the_terminal_state():
    t = tools(auto_reset=False)
    state = as_np(t.step(placed(t, 4, 1.2, 0.3, theta=-math.pi / 2), action(0.15, 1.0, 0.0)))
    assert state.done == 1 and state.reward == 500
    assert state.pipeline_state.steps == 1
    assert state.pipeline_state.pose.y == pytest.approx(0.15, abs=1e-5)
    np.testing.assert_array_equal(state.obs, state.info["final_obs"])


# --- resets -----------------------------------------------------------------------------------
def test_resets_cover_all_goals_and_the_start_square():
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    states = as_np(jax.jit(jax.vmap(tools().env.reset))(keys))
    limo = states.pipeline_state
    counts = np.bincount(limo.goal_index, minlength=8)
    assert len(counts) == 8 and counts.min() > 170 and counts.max() < 330  # 250 expected, ~15 std
    np.testing.assert_allclose(limo.goal, ref.GOALS[limo.goal_index])
    for axis, values in enumerate((limo.pose.x, limo.pose.y)):
        offset = values - ref.START[axis]
        assert np.abs(offset).max() <= ref.START_NOISE + 1e-6
        assert offset.min() < -0.045 and offset.max() > 0.045  # the whole square, not a point
    # Default heading: facing the pocket's opening (+x) +- 0.1 rad; "uniform" spans the circle.
    assert np.abs(limo.pose.theta).max() <= 0.1 + 1e-6 and np.ptp(limo.pose.theta) > 0.18
    uniform = as_np(jax.jit(jax.vmap(tools(start_heading="uniform").env.reset))(keys)).pipeline_state
    assert uniform.pose.theta.min() < -3.0 and uniform.pose.theta.max() > 3.0
    np.testing.assert_allclose(
        limo.start_distance, np.linalg.norm(np.stack([limo.pose.x, limo.pose.y], 1) - limo.goal, axis=1), atol=1e-5
    )
    assert np.isfinite(states.obs).all()


# --- geodesic distance --------------------------------------------------------------------------
def test_geodesic_distance_is_finite_at_least_euclidean_and_exact_when_in_sight():
    """Read through the env: standing still with progress="delta" and d_prev = 0 pays -d(p)."""
    t = tools(distance="geodesic", progress="delta")
    rng = np.random.default_rng(2)
    points = rng.uniform(-1.4, 1.4, (3000, 2))
    points = np.array(
        [p for p in points if ref.inside_map(p) and not ref.in_any_region(p) and ref.distance_to_segments(p) > 1e-3]
    )
    n = len(points)
    goal_index = np.arange(n) % 8
    poses = np.concatenate([points, np.zeros((n, 2))], 1).astype(np.float32)
    states = t.vplace(
        jax.random.split(KEY, n),
        goal_index.astype(np.int32),
        poses,
        np.full(n, -1, np.float32),
        np.zeros(n, np.float32),
    )
    out = as_np(t.vstep(states, np.tile(action(0.1, 0.0, 0.0), (n, 1))))
    goals = ref.GOALS[goal_index]
    euclid = np.linalg.norm(points - goals, axis=1)
    far = euclid > ref.GOAL_RADIUS + 1e-3
    geodesic = -out.reward[far]
    euclid, points, goals = euclid[far], points[far], goals[far]
    assert np.isfinite(geodesic).all()
    assert np.all(geodesic >= euclid - 1e-4)
    in_sight = np.array([ref.line_of_sight(p, g) for p, g in zip(points, goals)])
    assert 0.2 < in_sight.mean() < 0.8
    # Exact up to interpolation away from the walls; within a grid cell (0.02 m) of one, the cells
    # across it hold the filled values of non-free space.
    clear = np.array([ref.distance_to_segments(p) > 0.03 for p in points])
    assert (in_sight & clear).sum() > 200
    np.testing.assert_allclose(geodesic[in_sight & clear], euclid[in_sight & clear], atol=2e-3)
    np.testing.assert_allclose(geodesic[in_sight], euclid[in_sight], atol=0.02)
    # Around the C from the start to (-1.2, 0): the detour through the mouth is far longer.
    start = as_np(
        tools(distance="geodesic").place(
            KEY, np.int32(6), np.asarray([-0.2, -0.5, 0, 0], np.float32), np.float32(-1), np.float32(-1)
        )
    )
    assert start.pipeline_state.start_distance > np.linalg.norm(ref.START - ref.GOALS[6]) + 0.3
    assert np.isfinite(start.pipeline_state.start_distance)


def test_geodesic_clearance_keeps_paths_off_the_lines():
    """With clearance c, a goal seen along a lane at least c + 0.03 m from every inner line is at
    its straight-line distance; one whose sight line passes within c - 0.03 m of a line (but not
    through a region) is farther; no value falls below the clearance-free geodesic."""
    c = 0.12
    plain, cleared = (
        tools(distance="geodesic", progress="delta"),
        tools(distance="geodesic", progress="delta", geodesic_clearance=c),
    )
    rng = np.random.default_rng(3)
    points = rng.uniform(-1.4, 1.4, (4000, 2))
    # away from the grown regions and, by more than a grid cell, from the boundary (cells outside
    # it hold filled values; see the plain geodesic test above)
    points = np.array(
        [
            p
            for p in points
            if ref.inside_map(p)
            and not ref.in_any_region(p)
            and ref.distance_to_segments(p, ref.INNER_SEGMENTS) > c + 0.03
            and ref.distance_to_segments(p) > 0.03
        ]
    )
    n = len(points)
    goal_index = np.arange(n) % 8
    goals = ref.GOALS[goal_index]

    def field(t):
        poses = np.concatenate([points, np.zeros((n, 2))], 1).astype(np.float32)
        states = t.vplace(
            jax.random.split(KEY, n),
            goal_index.astype(np.int32),
            poses,
            np.full(n, -1, np.float32),
            np.zeros(n, np.float32),
        )
        return -as_np(t.vstep(states, np.tile(action(0.1, 0.0, 0.0), (n, 1)))).reward

    d_plain, d_clear = field(plain), field(cleared)
    euclid = np.linalg.norm(points - goals, axis=1)
    far = euclid > ref.GOAL_RADIUS + 1e-3
    lane = np.array(
        [min(ref.segment_segment_distance(p, g, s) for s in ref.INNER_SEGMENTS) for p, g in zip(points, goals)]
    )
    sight = np.array([ref.line_of_sight(p, g) for p, g in zip(points, goals)])
    wide = far & (lane > c + 0.03)
    narrow = far & sight & (lane < c - 0.03)
    assert wide.sum() > 100 and narrow.sum() > 20
    np.testing.assert_allclose(d_clear[wide], euclid[wide], atol=2e-3)
    assert np.all(d_clear[narrow] > euclid[narrow] + 1e-3)
    assert np.all(d_clear[far] >= d_plain[far] - 2e-3)
    with pytest.raises(ValueError, match="geodesic_clearance"):
        LimoEnv(dynamics="kinematic", geodesic_clearance=0.3)


# --- actions --------------------------------------------------------------------------------
def test_fixed_rate_variant_takes_two_action_dims():
    t = tools(fixed_duration=1 / 20)
    assert t.env.action_size == 2
    state = as_np(t.step(placed(t, 7, -0.4, -0.55, theta=0.0), np.asarray([0.8, 0.2], np.float32)))
    expected = ref.env_step(-0.4, -0.55, 0.0, 0.0, ref.GOALS[7], 1.0, 1.0, [0.8, 0.2], fixed_duration=1 / 20)
    assert float(state.metrics["duration"]) == pytest.approx(0.05)
    np.testing.assert_allclose(state.obs[:9], expected["obs"][:9], atol=1e-5)
    assert state.obs[6] == pytest.approx((0.05 - 0.02) / 0.48)


def test_out_of_range_actions_are_clipped():
    t = tools()
    start = placed(t, 5, -0.3, -0.5, theta=0.3)
    wild = as_np(t.step(start, np.asarray([5.0, -7.0, 3.0], np.float32)))
    edge = as_np(t.step(start, np.asarray([1.0, -1.0, 1.0], np.float32)))
    np.testing.assert_array_equal(wild.obs, edge.obs)
    assert wild.reward == edge.reward
    np.testing.assert_allclose(wild.obs[6:9], [1.0, -1.0, 1.0])
    assert float(wild.metrics["duration"]) == pytest.approx(0.5)


def test_nan_actions_raise_when_checked_and_read_as_zero_otherwise():
    checked = tools(checked=True)
    checked_step = jax.jit(checkify.checkify(checked.env.step))
    state = placed(checked, 5, -0.3, -0.5)
    error, _ = checked_step(state, np.asarray([0.0, np.nan, 0.2], np.float32))
    with pytest.raises(Exception, match="NaN"):
        error.throw()
    error, _ = checked_step(state, np.asarray([0.0, 0.3, 0.2], np.float32))
    error.throw()  # a finite action passes

    t = tools()
    state = placed(t, 5, -0.3, -0.5)
    with_nan = as_np(t.step(state, np.asarray([np.nan, 0.3, np.nan], np.float32)))
    zeros = as_np(t.step(state, np.asarray([0.0, 0.3, 0.0], np.float32)))
    np.testing.assert_array_equal(with_nan.obs, zeros.obs)
    assert np.isfinite(with_nan.obs).all() and with_nan.reward == zeros.reward


# --- batching and wrappers ------------------------------------------------------------------
def test_works_under_brax_training_wrap():
    from brax import envs as brax_envs

    env = brax_envs.training.wrap(LimoEnv(dynamics="kinematic", auto_reset=False), episode_length=500)
    state = jax.jit(env.reset)(jax.random.split(KEY, 4))
    step = jax.jit(env.step)
    actions = jnp.tile(jnp.asarray(action(0.1, 0.3, 0.1)), (4, 1))
    for _ in range(3):
        state = step(state, actions)
    assert state.obs.shape == (4, 49) and state.reward.shape == (4,) and state.done.shape == (4,)
    assert np.isfinite(np.asarray(state.obs)).all()
    np.testing.assert_array_equal(np.asarray(state.info["steps"]), 3)
    np.testing.assert_array_equal(np.asarray(state.pipeline_state.steps), 3)


def test_jit_vmap_step_for_16384_envs():
    t = tools()
    n = 16_384
    states = jax.jit(jax.vmap(t.env.reset))(jax.random.split(KEY, n))
    actions = jax.random.uniform(jax.random.PRNGKey(3), (n, 3), minval=-1, maxval=1)
    out = t.vstep(states, actions)
    assert out.obs.shape == (n, 49) and out.reward.shape == (n,) and out.done.shape == (n,)
    assert out.pipeline_state.pose.x.shape == (n,) and out.info["final_obs"].shape == (n, 49)
    assert np.isfinite(np.asarray(out.obs)).all()


def test_random_actions_keep_observations_finite():
    """10,000 steps of random actions (some out of range) over 1,024 envs, with auto-reset."""
    env = tools().env
    n, steps = 1024, 10_000

    @jax.jit
    def run(states, key):
        def body(carry, t):
            s, finite, episodes = carry
            a = jax.random.uniform(jax.random.fold_in(key, t), (n, 3), minval=-1.2, maxval=1.2)
            s = jax.vmap(env.step)(s, a)
            finite &= jnp.isfinite(s.obs).all() & jnp.isfinite(s.info["final_obs"]).all() & jnp.isfinite(s.reward).all()
            return (s, finite, episodes + s.done.sum()), None

        (s, finite, episodes), _ = jax.lax.scan(body, (states, jnp.bool_(True), jnp.float32(0)), jnp.arange(steps))
        return finite, episodes

    finite, episodes = run(jax.jit(jax.vmap(env.reset))(jax.random.split(KEY, n)), jax.random.PRNGKey(4))
    assert bool(finite)
    assert float(episodes) > n  # the run went through many episodes and auto-resets


# --- configuration ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field, value",
    [
        ("progress", "sometimes"),
        ("distance", "manhattan"),
        ("start_heading", "north"),
        ("d_min", 0.0),
        ("d_max", 0.01),
        ("fixed_duration", -0.05),
        ("max_steps", 0),
        ("max_steps", 2.5),
        ("goal_radius", 0.0),
        ("heading_noise", -0.1),
        ("lidar_max_range", 0.0),
    ],
)
def test_bad_config_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LimoEnv(**{field: value})


def test_unknown_field_and_unknown_dynamics_raise():
    with pytest.raises(ValueError, match="wheelbase"):
        LimoEnv(wheelbase=0.3)
    with pytest.raises(ValueError, match="kinematic"):
        LimoEnv(dynamics="nonsense")


# --- picture ----------------------------------------------------------------------------------
def _png_size(path):
    with open(path, "rb") as f:
        header = f.read(24)
    assert header[:8] == b"\x89PNG\r\n\x1a\n" and header[12:16] == b"IHDR", "not a PNG"
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")


def test_render_writes_a_png_of_the_requested_size(tmp_path):
    import matplotlib.image

    from envs.limo.render import render_rollout

    trajectory = np.stack([np.linspace(-0.2, 1.1, 30), np.linspace(-0.5, -0.05, 30)], 1)
    _, rays = ref.lidar(trajectory[-1], 0.0)
    drawn = render_rollout(
        tmp_path / "sub" / "rollout.png",
        trajectory,
        ref.GOALS[4],
        lidar_origin=trajectory[-1],
        lidar_points=rays,
        title="test",
        size_px=320,
        dpi=80,
    )
    empty = render_rollout(tmp_path / "empty.png", np.zeros((0, 2)), ref.GOALS[4], size_px=320, dpi=80)
    assert drawn == str(tmp_path / "sub" / "rollout.png")
    assert _png_size(drawn) == (320, 320)
    pixels = matplotlib.image.imread(drawn)
    assert pixels.shape[:2] == (320, 320) and pixels[..., :3].std() > 0.05  # not a blank canvas
    assert np.abs(pixels - matplotlib.image.imread(empty)).sum() > 100  # the rollout and rays are drawn


def test_demo_draws_the_planner_driving_cleanly_to_every_goal(tmp_path):
    """`make demo`: the map-aware planner from the paper's start to all 8 goals, each drive clean,
    ending at its goal, drawn to a PNG that is not blank."""
    import matplotlib.image

    from train.demo import run_demo

    path, paths = run_demo(str(tmp_path / "demo.png"))
    assert len(paths) == 8 and all(p["clean"] for p in paths)
    for p in paths:
        assert np.linalg.norm(p["xy"][-1] - p["goal"]) <= 0.2 + 1e-5
        assert len(p["durations"]) == len(p["xy"]) - 1 >= 1
    pixels = matplotlib.image.imread(path)
    assert pixels[..., :3].std() > 0.05
