"""LimoEnv's step with a dynamics model: the window it passes (row layout, shift, reset), the use
of the model's (mu_k, P), the bundled learned model (the default) in the loop; exploring starts;
progress_scale inside R_t. Expected values are computed here from the poses and actions."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import io_callback
from matplotlib.path import Path as PolygonPath
from numpy_reference import arc_displacement
from scipy import stats

from envs.limo import LimoEnv, map_data
from envs.limo.kinematics import GRAVITY, MASS_KG

D_MIN, D_MAX = 0.02, 0.5


class Recording:
    """A DynamicsModel that hands every window and mask it is called with to the host (an ordered
    io_callback, so a jitted step records them too) and answers a fixed (mu_k, P)."""

    name = "recording"

    def __init__(self, mu_k=0.0, power=0.0):
        self.mu_k, self.power, self.calls = mu_k, power, []

    def _keep(self, window, valid):
        self.calls.append((np.asarray(window), np.asarray(valid)))
        return np.zeros((), np.float32)

    def __call__(self, window, valid):
        token = io_callback(self._keep, jax.ShapeDtypeStruct((), jnp.float32), window, valid, ordered=True)
        return token + jnp.asarray(self.mu_k, jnp.float32), token + jnp.asarray(self.power, jnp.float32)


def _row(state, action):
    """(X, Y, V, theta, dt, V_target, delta) of the step about to be taken, from the pose and the
    action's documented decoding (dt = d_min + (a0 + 1) / 2 (d_max - d_min))."""
    pose = state.pipeline_state.pose
    dt = D_MIN + (action[0] + 1.0) * 0.5 * (D_MAX - D_MIN)
    return np.array([float(pose.x), float(pose.y), float(pose.v), float(pose.theta), dt, action[1], action[2]])


def test_the_window_holds_this_episodes_rows_in_order_and_restarts_at_a_reset():
    """Each call's last row is (X, Y, V, theta, dt, V_target, delta) of the step being taken, the rows
    before it the episode's earlier steps, oldest first; rows from before the episode are zero and
    masked off; after an auto-reset only the new row is real. Catches two features of the row
    swapped (V and theta, dt and V_target), the shift going the wrong way, a missing or stale mask,
    and a history that survives a reset."""
    model = Recording()
    env = LimoEnv(dynamics=model, max_steps=3, d_min=D_MIN, d_max=D_MAX)
    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.9, 0.9, (5, 3))
    actions[:, 1] = np.abs(actions[:, 1]) * 0.5 + 0.2  # forward, so V and theta move apart from 0
    rows = []
    for k, a in enumerate(actions):
        rows.append(_row(state, a))
        state = step(state, jnp.asarray(a, jnp.float32))
        if k == 2:
            assert float(state.done) == 1.0  # the time limit: the next step starts a new episode
    assert len(model.calls) == 5
    for k, (window, valid) in enumerate(model.calls):
        episode = rows[: k + 1] if k < 3 else rows[3 : k + 1]  # steps 0-2, then 3-4 after the reset
        n = len(episode)
        np.testing.assert_allclose(window[-n:], np.stack(episode), rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(window[:-n], 0.0)
        np.testing.assert_array_equal(valid, np.arange(len(valid)) >= len(valid) - n)
    # the rows really differ where a swap would show
    r = rows[1]
    assert abs(r[2] - r[3]) > 1e-2 and abs(r[4] - r[5]) > 1e-2


def test_the_step_applies_the_models_friction_and_power():
    """V_new = V + (P / M + (V_target - V) / dt - mu_k g) dt with the model's (mu_k, P), and the
    position moves along the arc of length V_new dt (NumPy, the circle's centre form). Catches mu_k
    and P swapped, either dropped, or the model's output ignored."""
    mu_k, power = 0.05, 2.0
    env = LimoEnv(dynamics=Recording(mu_k, power), d_min=D_MIN, d_max=D_MAX)
    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(1))
    for a in ([0.2, 0.6, 0.1], [-0.4, 0.3, -0.2]):
        x, y, v, theta, dt, vt, delta = _row(state, a)
        state = step(state, jnp.asarray(a, jnp.float32))
        v_new = v + (power / MASS_KG + (vt - v) / dt - mu_k * GRAVITY) * dt
        dx, dy = arc_displacement(theta, v_new * dt, math.tan(delta) / 0.204)
        pose = state.pipeline_state.pose
        assert float(pose.v) == pytest.approx(v_new, rel=1e-5)
        assert float(pose.x) == pytest.approx(x + dx, abs=1e-5)
        assert float(pose.y) == pytest.approx(y + dy, abs=1e-5)


def test_the_default_learned_model_drives_the_step_with_the_window_it_is_given():
    """The default env (the bundled Transformer): each step's V follows the Ackermann step with the
    model's own answer for the window built here from the recorded poses and actions. Catches the
    env passing another window to the learned model than the one its rows and shift define."""
    env = LimoEnv(d_min=D_MIN, d_max=D_MAX)
    assert env.dynamics.name != "kinematic"
    step, model = jax.jit(env.step), jax.jit(lambda w, v: env.dynamics(w, v))
    state = env.reset(jax.random.PRNGKey(2))
    window, valid = np.zeros((10, 7), np.float32), np.zeros(10, bool)
    for a in ([0.0, 0.8, 0.0], [0.5, 0.8, 0.3], [-0.5, 0.4, -0.3]):
        row = _row(state, a)
        window, valid = np.concatenate([window[1:], row[None]]), np.concatenate([valid[1:], [True]])
        mu_k, power = (float(x) for x in model(jnp.asarray(window, jnp.float32), jnp.asarray(valid)))
        v, dt, vt = row[2], row[4], row[5]
        state = step(state, jnp.asarray(a, jnp.float32))
        expected = v + (power / MASS_KG + (vt - v) / dt - mu_k * GRAVITY) * dt
        assert float(state.pipeline_state.pose.v) == pytest.approx(expected, rel=1e-4, abs=1e-5)
        assert abs(expected - vt) > 1e-4  # the learned model moves V off the nominal V_target


def _inside(polygon, points):
    return PolygonPath(np.asarray(polygon, np.float64)).contains_points(points)


def test_exploring_starts_share_place_and_heading():
    """random_start_fraction = 0.3: about 30 % of resets (binomial 99.9 % bounds) start away from
    the paper's start, each inside the map and outside every enclosed region (matplotlib's point
    in polygon), with headings uniform on (-pi, pi) (Kolmogorov-Smirnov); the rest start at the
    paper's start facing +x within 0.1 rad. Catches the share inverted or ignored, starts drawn in
    the regions, and headings left at the paper's."""
    n = 4000
    env = LimoEnv(dynamics="kinematic", random_start_fraction=0.3)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), n))
    pose = states.pipeline_state.pose
    xy = np.stack([np.asarray(pose.x), np.asarray(pose.y)], 1).astype(np.float64)
    theta = np.asarray(pose.theta, np.float64)
    # the paper's start: its noise box and heading band (an exploring start lands there too, rarely)
    at_start = np.all(np.abs(xy - map_data.START) <= map_data.START_NOISE + 1e-6, axis=1) & (
        np.abs(theta) <= 0.1 + 1e-6
    )
    explored = ~at_start
    lo, hi = stats.binom.ppf([0.0005, 0.9995], n, 0.3)
    assert lo <= explored.sum() <= hi
    assert np.all(_inside(map_data.OUTER_POLYGON, xy[explored]))
    for region in map_data.REGION_POLYGONS:
        assert not np.any(_inside(region, xy[explored]))
    assert stats.kstest(theta[explored], stats.uniform(-math.pi, 2 * math.pi).cdf).pvalue > 1e-3
    # spread over the map, not a few points: every quadrant gets exploring starts
    quadrants = {(bool(px > 0), bool(py > 0)) for px, py in xy[explored]}
    assert len(quadrants) == 4
    plain = LimoEnv(dynamics="kinematic")
    pose0 = jax.jit(jax.vmap(plain.reset))(jax.random.split(jax.random.PRNGKey(3), 500)).pipeline_state.pose
    xy0 = np.stack([np.asarray(pose0.x), np.asarray(pose0.y)], 1)
    assert np.all(np.abs(xy0 - map_data.START) <= map_data.START_NOISE + 1e-6)
    assert np.abs(np.asarray(pose0.theta)).max() <= 0.1 + 1e-6


@pytest.mark.parametrize("progress", ["delta", "paper"])
def test_progress_scale_multiplies_the_progress_term_of_r_t(progress):
    """Euclidean distance, no line or goal on the way: R_t = progress_scale * (d_prev - d) with
    "delta" and progress_scale * (d0 - d) with "paper", the distances computed here from the
    poses. Catches progress_scale ignored or applied twice, and the two progress forms mixed up."""
    scale = 2.5
    env = LimoEnv(dynamics="kinematic", progress=progress, progress_scale=scale, distance="euclidean")
    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(4))
    goal = np.asarray(state.pipeline_state.goal, np.float64)
    dist = lambda s: float(np.hypot(float(s.pipeline_state.pose.x) - goal[0], float(s.pipeline_state.pose.y) - goal[1]))
    d0 = dist(state)
    for a in ([-0.8, 0.5, 0.0], [-0.8, 0.4, 0.1], [-0.8, -0.3, 0.0]):  # short moves inside the start pocket
        d_prev = dist(state)
        state = step(state, jnp.asarray(a, jnp.float32))
        assert float(state.metrics["crossed_line"]) == 0 and float(state.metrics["in_region"]) == 0
        assert float(state.done) == 0
        d = dist(state)
        expected = scale * ((d_prev if progress == "delta" else d0) - d)
        assert abs(expected) > 1e-3
        assert float(state.reward) == pytest.approx(expected, rel=1e-4, abs=1e-5)
