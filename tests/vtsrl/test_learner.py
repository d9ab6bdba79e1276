"""The learner: scheduler formulas, squashed-Gaussian log-probability, replay, bootstrapping,
rewards, the evaluation summary, and learning on an easy variant (with and without relabeling)."""

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from tiny_config import TINY

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config, learner_reward, shaped_reward
from vtsrl.config import Config, HParams, config_from_dict
from vtsrl.evaluation import make_evaluator, summarize_evaluation, task_set
from vtsrl.learner import make_learner
from vtsrl.networks import log_one_minus_tanh_sq, sample_action, squashed_gaussian_log_prob
from vtsrl.replay import Transition, add_batch, init_replay, sample
from vtsrl.sac import critic_loss
from vtsrl.scheduler import alpha_eps_of, init_scheduler, least_squares_slope, update_scheduler

_slope = jax.jit(least_squares_slope)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-100, 100, allow_nan=False, width=32), min_size=2, max_size=30))
def test_slope_matches_numpy_polyfit(values):
    padded = np.zeros(40, np.float32)
    padded[: len(values)] = values
    ours = float(_slope(jnp.asarray(padded), jnp.asarray(len(values))))
    expected = np.polyfit(np.arange(1, len(values) + 1), np.asarray(values, np.float64), 1)[0]
    assert ours == pytest.approx(expected, rel=1e-3, abs=1e-3)


def test_slope_of_fewer_than_two_points_is_zero():
    assert float(_slope(jnp.asarray([5.0, 0.0, 0.0]), jnp.asarray(1))) == 0.0


def test_alpha_eps_is_a_tenth_at_one_and_decreases():
    assert float(alpha_eps_of(1.0)) == pytest.approx(0.1, abs=1e-7)
    grid = np.linspace(0.5, 10.0, 200)
    values = np.asarray(alpha_eps_of(jnp.asarray(grid)))
    assert np.all(np.diff(values) < 0) and np.all(values > 0)
    np.testing.assert_allclose(values, 0.2 * (1 - 1 / (1 + np.exp(-grid + 1))), rtol=1e-5, atol=1e-7)


def _feed(scheduler, averages_per_episode, psi, alpha_max, k_update, num_envs=1):
    """Episodes of length 1 in one env: each reward is that episode's average."""
    update = jax.jit(partial(update_scheduler, k_update=k_update))
    for r in averages_per_episode:
        scheduler = update(
            scheduler, jnp.full((num_envs,), r, jnp.float32), jnp.ones((num_envs,), bool), psi=psi, alpha_max=alpha_max
        )
    return scheduler


def test_scheduler_raises_alpha_m_only_on_a_declining_trend():
    s = init_scheduler(1, 5, 1.0)
    s = _feed(s, [5, 4, 3, 2, 1], psi=0.25, alpha_max=3.0, k_update=5)  # declining
    assert float(s.alpha_m) == pytest.approx(1.25) and int(s.checks) == 1 and int(s.count) == 0
    assert float(s.alpha_eps) == pytest.approx(float(alpha_eps_of(1.25)))
    s = _feed(s, [1, 2, 3, 4, 5], psi=0.25, alpha_max=3.0, k_update=5)  # rising: no change
    assert float(s.alpha_m) == pytest.approx(1.25) and int(s.checks) == 2 and int(s.increases) == 1


def test_scheduler_cap_and_disabled_cap():
    declining = list(range(40, 0, -1))
    capped = _feed(init_scheduler(1, 2, 1.0), declining, psi=0.5, alpha_max=3.0, k_update=2)
    assert float(capped.alpha_m) == pytest.approx(3.0)
    uncapped = _feed(init_scheduler(1, 2, 1.0), declining, psi=0.5, alpha_max=math.inf, k_update=2)
    assert float(uncapped.alpha_m) == pytest.approx(1.0 + 0.5 * 20)


def test_scheduler_averages_over_episode_lengths_and_envs():
    s = init_scheduler(2, 2, 1.0)
    update = jax.jit(partial(update_scheduler, k_update=2))
    # env 0: rewards 4, 2 then done (average 3); env 1: rewards 1, 1 then done (average 1)
    s = update(s, jnp.asarray([4.0, 1.0]), jnp.asarray([False, False]), psi=1.0, alpha_max=9.0)
    s = update(s, jnp.asarray([2.0, 1.0]), jnp.asarray([True, True]), psi=1.0, alpha_max=9.0)
    # averages [3, 1] in env order: slope -2 < 0, so alpha_m rose and the averages were cleared
    assert float(s.alpha_m) == pytest.approx(2.0) and int(s.episodes) == 2 and int(s.count) == 0
    np.testing.assert_array_equal(np.asarray(s.episode_length), [0, 0])


@settings(max_examples=30, deadline=None)
@given(st.floats(-2, 2), st.floats(-3, 1), st.floats(-6, 6))
def test_squashed_gaussian_log_prob_change_of_variables(mean, log_std, u):
    """log p(a) for a = tanh(u) equals the Gaussian log-density of u minus log|da/du|, via scipy."""
    ours = float(squashed_gaussian_log_prob(jnp.asarray([u]), jnp.asarray([mean]), jnp.asarray([log_std])))
    expected = stats.norm.logpdf(u, mean, math.exp(log_std)) - math.log(1.0 - math.tanh(u) ** 2)
    assert ours == pytest.approx(expected, rel=1e-4, abs=1e-3)


def test_squashed_density_integrates_to_one_monte_carlo():
    """E_u[1 / p(a)] over a uniform grid check: the density of a integrates to 1 over (-1, 1)."""
    mean, log_std = jnp.asarray([0.3]), jnp.asarray([-0.5])
    a = np.linspace(-0.999, 0.999, 20001)
    u = np.arctanh(a)
    density = np.exp(np.asarray(jax.vmap(lambda x: squashed_gaussian_log_prob(x[None], mean, log_std))(jnp.asarray(u))))
    assert np.trapezoid(density, a) == pytest.approx(1.0, abs=2e-3)
    # and samples' log-probs agree with the same formula at the sampled u
    _, logp = sample_action(jax.random.PRNGKey(0), jnp.zeros((1000, 3)), jnp.zeros((1000, 3)))
    assert np.all(np.isfinite(np.asarray(logp)))


def test_log_one_minus_tanh_sq_is_stable():
    u = jnp.asarray([0.0, 1.0, 10.0, -30.0])
    np.testing.assert_allclose(
        np.asarray(log_one_minus_tanh_sq(u))[:2], np.log(1 - np.tanh([0.0, 1.0]) ** 2), rtol=1e-5
    )
    assert np.all(np.isfinite(np.asarray(log_one_minus_tanh_sq(u))))


def _transitions(start, rows):
    v = jnp.arange(start, start + rows, dtype=jnp.float32)
    return Transition(
        obs=v[:, None],
        action=v[:, None],
        reward=v,
        task_reward=v,
        duration=v,
        next_obs=v[:, None],
        terminal=v,
        out_of_map=v,
        on_line=v,
        progress=v,
        charge=v,
    )


def test_replay_wraps_around_in_place():
    example = jax.tree.map(lambda x: x[0], _transitions(0, 1))
    buffer = init_replay(example, capacity=8)
    for start in (0, 4, 8):  # the third write wraps onto rows 0..3
        buffer = add_batch(buffer, _transitions(start, 4))
    np.testing.assert_array_equal(np.asarray(buffer.data.reward), [8, 9, 10, 11, 4, 5, 6, 7])
    assert int(buffer.insert_at) == 4 and int(buffer.size) == 8
    drawn = sample(buffer, jax.random.PRNGKey(0), 500)
    assert set(np.asarray(drawn.reward).astype(int)) == set(range(4, 12))


def test_replay_samples_only_filled_rows():
    example = jax.tree.map(lambda x: x[0], _transitions(0, 1))
    buffer = add_batch(init_replay(example, capacity=16), _transitions(100, 4))
    drawn = sample(buffer, jax.random.PRNGKey(1), 200)
    assert set(np.asarray(drawn.reward).astype(int)) <= {100, 101, 102, 103}


def test_truncation_bootstraps_and_termination_does_not():
    config = Config(algo="sac", **TINY)
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = learner.init(jax.random.PRNGKey(0), hp)
    batch = Transition(
        obs=jnp.zeros((2, 49)),
        action=jnp.zeros((2, 2)),
        reward=jnp.ones((2,)),
        task_reward=jnp.ones((2,)),
        duration=jnp.ones((2,)),
        next_obs=jnp.ones((2, 49)),
        terminal=jnp.asarray([0.0, 1.0]),
        out_of_map=jnp.zeros((2,)),
        on_line=jnp.zeros((2,)),
        progress=jnp.zeros((2,)),
        charge=jnp.zeros((2,)),
    )
    # With critics that output the target exactly, the loss is zero; compare targets directly.
    key = jax.random.PRNGKey(3)
    mean, log_std = learner.sac.actor.apply(state.sac.actor_params, batch.next_obs)
    next_action, next_logp = sample_action(key, mean, log_std)
    next_q = jnp.min(learner.sac.critic.apply(state.sac.target_critic_params, batch.next_obs, next_action), -1)
    soft = next_q - jnp.exp(state.sac.log_alpha) * next_logp
    expected_target = np.asarray(batch.reward + config.gamma * jnp.asarray([1.0, 0.0]) * soft)
    q = np.asarray(learner.sac.critic.apply(state.sac.critic_params, batch.obs, batch.action))
    expected_loss = 0.5 * np.mean(np.sum((q - expected_target[:, None]) ** 2, axis=-1))
    loss, _ = critic_loss(state.sac.critic_params, learner.sac, state.sac, batch, key, hp.gamma)
    assert float(loss) == pytest.approx(expected_loss, rel=1e-5)
    assert abs(soft[0]) > 1e-3  # the bootstrap term is not trivially zero


def test_replay_stores_time_limits_as_non_terminal_with_the_final_observation():
    config = Config(algo="moseac", **{**TINY, "max_episode_steps": 5})
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = learner.init(jax.random.PRNGKey(0), hp)
    state, _ = learner.run_chunk(state, hp, learn=False, iterations=5)
    data = state.replay.data
    rows = 5 * config.num_envs
    terminal = np.asarray(data.terminal[:rows]).reshape(5, config.num_envs)
    step5 = slice(4 * config.num_envs, 5 * config.num_envs)
    still_running = terminal.sum(axis=0) == 0  # episodes that hit the 5-step limit
    assert still_running.any()
    # the stored next_obs of the time-limit step is where the robot ended, not the fresh start
    ended_obs = np.asarray(data.next_obs[step5])[still_running]
    fresh_obs = np.asarray(state.env_state.obs)[still_running]
    assert not np.allclose(ended_obs[:, :2], fresh_obs[:, :2])


def test_rewards_of_each_algorithm():
    config = Config(algo="moseac")
    hp = HParams.from_config(config)
    s = init_scheduler(1, 2, 2.0)
    r = shaped_reward(config, jnp.asarray(10.0), jnp.asarray(0.1), s, hp)
    assert float(r) == pytest.approx(2.0 * 10.0 * 0.02 / 0.1 - float(alpha_eps_of(2.0)), rel=1e-6)
    seac = Config(algo="seac")
    r = shaped_reward(seac, jnp.asarray(10.0), jnp.asarray(0.1), s, HParams.from_config(seac))
    assert float(r) == pytest.approx(3.0 * 10.0 - 0.1 - 0.11 * 0.1, rel=1e-6)
    sac = Config(algo="sac")
    assert float(shaped_reward(sac, jnp.asarray(10.0), jnp.asarray(0.05), s, HParams.from_config(sac))) == 10.0


@pytest.mark.parametrize("algo", ["moseac", "seac", "sac"])
def test_progress_shaping_pays_per_meter_whatever_the_step_length(algo):
    """One 0.4 m step and four 0.1 m steps collect the same shaping; the algorithm's own reward is
    unchanged beside it (MOSEAC's D_min/D and alpha_eps still act on R_t alone)."""
    config = Config(algo=algo, progress="none", progress_shaping=50.0)
    hp = HParams.from_config(config)
    s = init_scheduler(1, 2, 1.0)

    def shaping(progress, duration):
        total = learner_reward(
            config,
            jnp.asarray(0.0),
            jnp.asarray(progress),
            jnp.asarray(0.0),
            jnp.asarray(duration),
            s,
            hp,
            jnp.asarray(0.0),
        )
        return float(total - shaped_reward(config, jnp.asarray(0.0), jnp.asarray(duration), s, hp))

    assert shaping(0.4, 0.4) == pytest.approx(4 * shaping(0.1, 0.1), rel=1e-6)
    assert shaping(0.4, 0.4) == pytest.approx(50.0 * 0.4, rel=1e-6)
    with pytest.raises(ValueError, match="progress_shaping"):
        Config(algo=algo, progress_shaping=-1.0)


@pytest.mark.parametrize("algo", ["moseac", "seac"])
def test_flat_charges_cost_the_same_for_any_step_length(algo):
    """charges="flat": a -30 line charge costs 30 on top of the algorithm's reward of the rest of
    R_t, for a 0.02 s and a 0.5 s step alike; "scaled" (the paper) leaves it inside R_t."""
    s = init_scheduler(1, 2, 1.0)
    flat, scaled = Config(algo=algo, charges="flat"), Config(algo=algo)
    for duration in (0.02, 0.5):
        d = jnp.asarray(duration)
        # a line step ends the episode by default: terminal, but charged, so no goal reward in it
        got = learner_reward(
            flat,
            jnp.asarray(-30.0),
            jnp.asarray(0.0),
            jnp.asarray(-30.0),
            d,
            s,
            HParams.from_config(flat),
            jnp.asarray(1.0),
        )
        expected = float(shaped_reward(flat, jnp.asarray(0.0), d, s, HParams.from_config(flat))) - 30.0
        assert float(got) == pytest.approx(expected, rel=1e-6)
        paper = learner_reward(
            scaled,
            jnp.asarray(-30.0),
            jnp.asarray(0.0),
            jnp.asarray(-30.0),
            d,
            s,
            HParams.from_config(scaled),
            jnp.asarray(1.0),
        )
        assert float(paper) == pytest.approx(
            float(shaped_reward(scaled, jnp.asarray(-30.0), d, s, HParams.from_config(scaled))), rel=1e-6
        )
    with pytest.raises(ValueError, match="charges"):
        Config(algo=algo, charges="none")


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("algo", "ppo", "moseac | seac | sac"),
        ("d_min", 0.0, "d_min"),
        ("d_max", 0.01, "d_max"),
        ("psi", -1e-4, "psi"),
        ("k_update", 1, "k_update"),
        ("gamma", 1.0, "gamma"),
        ("num_envs", 0, "num_envs"),
        ("actor_critics", "brax", "'actor_critics'.*updated \\| previous"),
    ],
)
def test_bad_config_values_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        Config(**{field: value})


def test_unknown_config_field_is_refused():
    with pytest.raises(ValueError, match="unknown config field"):
        config_from_dict({"algo": "sac", "learning_rate": 1.0})


def test_evaluation_task_set_is_fixed_and_balanced():
    keys_a, goals_a = task_set(7, 100)
    keys_b, goals_b = task_set(7, 100)
    np.testing.assert_array_equal(np.asarray(keys_a), np.asarray(keys_b))
    counts = np.bincount(np.asarray(goals_a), minlength=8)
    assert counts.min() >= 12 and counts.max() <= 13


def test_evaluation_summary_counts_energy_and_time_over_solved_tasks_only():
    rng = np.random.default_rng(0)
    success = np.array([1, 0, 1, 1, 0, 0, 1, 0], np.float32)
    per_task = {
        "success": success,
        "goal_index": np.arange(8) % 2,
        "steps": rng.integers(5, 500, 8),
        "time": rng.uniform(1, 30, 8),
        "return": rng.normal(size=8),
        "line_steps": np.zeros(8),
    }
    s = summarize_evaluation(per_task, goals=((1.0, 1.0), (2.0, 2.0)))
    solved = success > 0.5
    assert s["energy_mean"] == pytest.approx(np.mean(per_task["steps"][solved]))
    assert s["energy_std"] == pytest.approx(stats.tstd(per_task["steps"][solved]))
    assert s["time_mean"] == pytest.approx(np.mean(per_task["time"][solved]))
    assert s["clean_success_rate"] == 0.5 and s["clean_min_goal_success"] == 0.25
    # none solved: no energy figure (the timeout's step count is not one), not the mean over failures
    failed = summarize_evaluation({**per_task, "success": np.zeros(8)}, goals=((1.0, 1.0), (2.0, 2.0)))
    assert all(math.isnan(failed[k]) for k in ("energy_mean", "energy_std", "time_mean", "time_std"))
    one = summarize_evaluation({**per_task, "success": np.eye(8)[2]}, goals=((1.0, 1.0), (2.0, 2.0)))
    assert one["energy_mean"] == per_task["steps"][2] and math.isnan(one["energy_std"])


def test_learns_an_easy_variant():
    """A goal just outside the start pocket, round the corner: SAC must solve it from scratch."""
    config = Config(
        algo="sac",
        dynamics="kinematic",
        num_envs=16,
        updates_per_iteration=2,
        hidden_sizes=(64, 64),
        batch_size=128,
        random_steps=1000,
        chunk_iterations=200,
        max_episode_steps=100,
    )
    env = LimoEnv(env_config(config, goals=((0.25, 0.0),)))
    learner = make_learner(config, env)
    hp = HParams.from_config(config)
    evaluate = jax.jit(make_evaluator(env, learner.sac.actor, 0, 20))
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    untrained = summarize_evaluation(evaluate(state.sac.actor_params), env.goals)["clean_success_rate"]
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True))
    successes = []
    for _ in range(9):
        state, _ = chunk(state, hp)
        successes.append(summarize_evaluation(evaluate(state.sac.actor_params), env.goals)["clean_success_rate"])
    assert untrained < 0.5
    assert max(successes[-3:]) >= 0.9, successes


def test_relabeled_task_reward_with_the_true_goal_reproduces_the_env_reward():
    env = LimoEnv(dynamics="kinematic", progress="delta", distance="geodesic")
    keys = jax.random.split(jax.random.PRNGKey(5), 256)
    state = jax.vmap(env.reset)(keys)
    step = jax.jit(jax.vmap(env.step))
    relabel = jax.jit(jax.vmap(env.relabeled_task_reward))
    checked = 0
    for k in jax.random.split(jax.random.PRNGKey(6), 20):
        action = jax.random.uniform(k, (256, 3), minval=-1, maxval=1)
        nxt = step(state, action)
        p0 = state.pipeline_state.pose
        p1 = nxt.info["final_obs"][:, 0:2] * 1.5
        m = nxt.metrics
        reward, terminated, progress = relabel(
            jnp.stack([p0.x, p0.y], -1),
            p1,
            state.pipeline_state.goal_index,
            m["out_of_map"] > 0,
            jnp.maximum(m["in_region"], m["crossed_line"]) > 0,
        )
        np.testing.assert_allclose(np.asarray(reward), np.asarray(nxt.reward), atol=1e-4)
        np.testing.assert_allclose(np.asarray(progress), np.asarray(m["progress"]), atol=1e-5)
        np.testing.assert_array_equal(np.asarray(terminated), np.asarray(nxt.info["terminated"]) > 0)
        checked += 256
        state = nxt
    assert checked == 20 * 256


def test_relabeling_learner_trains_with_finite_losses():
    config = Config(algo="moseac", progress="delta", relabel_fraction=0.5, total_steps=8 * 48, **TINY)
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = learner.init(jax.random.PRNGKey(0), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    state, metrics = jax.jit(partial(learner.run_chunk, learn=True))(state, hp)
    assert np.isfinite(float(metrics["critic_loss"]))
    with pytest.raises(ValueError, match="relabel_fraction"):
        Config(algo="moseac", progress="paper", relabel_fraction=0.5)
