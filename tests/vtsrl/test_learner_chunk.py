"""One learner chunk end to end, on a tiny kinematic config, checked against NumPy sums over the
rows the chunk itself wrote to the replay (one row per env per iteration, in order): the chunk's
logged sums, the per-env episode trackers, the counters; and in a learning chunk the actions taken
from the actor (pinned to a known action) and the update count. Catches the chunk metrics and
trackers read from the wrong field, not reset at an episode's end, or summed over the wrong steps,
the learning chunk acting at random or from the wrong actor output, the iteration and update
counters (their values, and their integer type), and the collected reward of a success without
MOSEAC's unscaled goal reward."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fixture_scope import module_except_in_mutation_stats
from tiny_config import TINY

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.learner import make_learner

N, T, MAX_STEPS = 8, 12, 5
G = 2  # updates per iteration
# small and plain (no LayerNorm, Euclidean distance): the two chunks' compiles are most of the time
CONFIG = Config(
    **{
        **TINY,
        "algo": "moseac",
        "relabel_fraction": 0.0,
        "num_envs": N,
        "batch_size": 16,
        "random_steps": 16,
        "hidden_sizes": (8,),
        "critic_layer_norm": False,
        "updates_per_iteration": G,
        "max_episode_steps": MAX_STEPS,
        "chunk_iterations": 2,
    },
    progress="delta",
    distance="euclidean",
    geodesic_clearance=0.0,
    random_start_fraction=1.0,
    buffer_capacity=204,
)
PINNED = np.array([0.5, -0.3, 0.8])  # the pinned actor's deterministic action


def _episodes(rows):
    """Per env, replayed in NumPy from the stored rows: which steps ended an episode (terminal, or
    the MAX_STEPS-th step of one), and each step's running task return, step count, line steps and
    time since the episode began."""
    done = np.zeros((T, N), bool)
    running = {k: np.zeros((T, N)) for k in ("ret", "steps", "lines", "time")}
    acc = dict(ret=np.zeros(N), steps=np.zeros(N), lines=np.zeros(N), time=np.zeros(N))
    for t in range(T):
        acc["ret"] = acc["ret"] + rows.task_reward[t]
        acc["steps"] = acc["steps"] + 1
        acc["lines"] = acc["lines"] + rows.on_line[t]
        acc["time"] = acc["time"] + rows.duration[t]
        done[t] = (rows.terminal[t] > 0) | (acc["steps"] >= MAX_STEPS)
        for k in running:
            running[k][t] = acc[k]
        for k in acc:
            acc[k] = np.where(done[t], 0.0, acc[k])
    return done, running, acc


@pytest.fixture(scope=module_except_in_mutation_stats)
def chunk():
    env = LimoEnv(env_config(CONFIG, goals=((0.25, 0.0), (0.6, -0.2))))  # near goals: some episodes succeed
    learner = make_learner(CONFIG, env)
    hp = HParams.from_config(CONFIG)
    state = jax.jit(learner.init)(jax.random.PRNGKey(1), hp)
    state, metrics = jax.jit(partial(learner.run_chunk, learn=False, iterations=T))(state, hp)
    return learner, hp, state, jax.tree.map(np.asarray, metrics)


def test_the_chunks_sums_and_the_episode_trackers_match_the_rows_it_wrote(chunk):
    learner, hp, state, m = chunk
    rows = jax.tree.map(lambda x: np.asarray(x)[: T * N].reshape((T, N) + x.shape[1:]), state.replay.data)
    done, running, left = _episodes(rows)
    success = (rows.terminal > 0) & (rows.charge == 0)
    assert done.sum() >= N and success.any() and (rows.on_line > 0).any()  # the checks below have teeth
    expected = {
        "episodes": done.sum(),
        "successes": success.sum(),
        "clean_successes": (success & (running["lines"] == 0)).sum(),
        "episode_task_return": running["ret"][done].sum(),
        "episode_steps": running["steps"][done].sum(),
        "episode_time": running["time"][done].sum(),
        "out_of_map": rows.out_of_map.sum(),
        "line_steps": rows.on_line.sum(),
        "task_reward": rows.task_reward.sum(),
        "shaped_reward": rows.reward.sum(),
        "duration": rows.duration.sum(),
        "iterations": T,
    }
    for key, value in expected.items():
        assert float(m[key]) == pytest.approx(float(value), rel=1e-5, abs=1e-3), key
    for key in ("critic_loss", "actor_loss", "alpha_loss", "q_mean", "entropy", "alpha"):
        assert float(m[key]) == 0.0, key  # no update in a warmup chunk
    np.testing.assert_allclose(np.asarray(state.episodes.task_return), left["ret"], rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(state.episodes.steps), left["steps"])
    np.testing.assert_array_equal(np.asarray(state.episodes.line_steps), left["lines"])
    assert (int(state.iteration), int(state.updates), int(state.replay.size)) == (T, 0, T * N)
    # counted in integers: a float32 counter stops counting at 2**24 iterations
    assert state.iteration.dtype == state.updates.dtype == np.int32
    assert state.replay.data.obs.shape[0] == 200  # buffer_capacity 204 rounded down to a multiple of 8
    # warmup acts uniformly in [-1, 1]^3
    assert rows.action.min() >= -1 and rows.action.max() <= 1 and rows.action.min() < -0.9 < 0.9 < rows.action.max()
    assert abs(rows.action.mean()) < 0.15
    assert int(state.scheduler.episodes) == done.sum()  # MOSEAC's scheduler saw every finished episode
    # the collected reward (what the scheduler averages) of a success holds MOSEAC's unscaled goal
    # reward, alpha_m * 500 whatever the last step's length (alpha_m only grows from its start); the
    # rest of that step is -alpha_eps (at most 0.1) and the progress shaping
    rest = rows.reward[success] - CONFIG.progress_shaping * rows.progress[success]
    assert (rest >= 500.0 * float(hp.init_alpha_m) - 0.11).all(), rest


def test_a_learning_chunk_acts_from_the_actor_and_counts_its_updates(chunk):
    learner, hp, state, _ = chunk
    params = jax.tree.map(lambda x: x, state.sac.actor_params)
    mlp = params["params"]["MLP_0"]
    last = max((k for k in mlp if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    # mean = arctanh(PINNED), raw log_std -3 (std ~ 0.007): the sampled action is PINNED within ~0.02
    mlp[last] = {
        "kernel": jnp.zeros_like(mlp[last]["kernel"]),
        "bias": jnp.asarray(np.r_[np.arctanh(PINNED), [-3.0] * 3], jnp.float32),
    }
    before = state.replace(sac=state.sac.replace(actor_params=params))
    after, m = jax.jit(learner.run_chunk)(before, hp)  # learning is run_chunk's default
    actions = np.asarray(after.replay.data.action[T * N : (T + 2) * N])
    np.testing.assert_allclose(actions, np.broadcast_to(PINNED, actions.shape), atol=0.05)
    assert (int(after.iteration), int(after.updates)) == (T + 2, 2 * G)
    assert all(np.isfinite(float(m[k])) and float(m[k]) != 0.0 for k in ("critic_loss", "q_mean", "alpha"))
    moved = [
        float(jnp.abs(a - b).max())
        for a, b in zip(jax.tree.leaves(after.sac.critic_params), jax.tree.leaves(before.sac.critic_params))
    ]
    assert max(moved) > 0


def test_the_donated_chunk_training_runs_computes_the_same_bits_as_one_that_is_not(chunk):
    """Donating the carry (`jit_chunk`) lets XLA write the replay and the networks in place; it
    must not change a single bit of what is computed, or every result since donation would differ
    from the same run before it. Two learning chunks from the same state, every leaf compared."""
    from vtsrl.learner import jit_chunk

    learner, hp, state, _ = chunk
    undonated = jax.jit(partial(learner.run_chunk, learn=True, iterations=3))
    donated = jit_chunk(learner, iterations=3)
    want, got = state, jax.tree.map(jnp.copy, state)  # the fixture's state stays whole for the other tests
    passed_in = got
    for _ in range(2):
        want = undonated(want, hp)[0]
        got = donated(got, hp)[0]
    # donated indeed: the carry passed in is gone (an undonated call would keep it whole)
    assert passed_in.replay.data.obs.is_deleted() and passed_in.sac.actor_params is not None
    assert not want.replay.data.obs.is_deleted()
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(want)[0], jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path))
    assert not np.array_equal(np.asarray(want.updates), np.asarray(state.updates))  # the chunks learned


def test_a_warmup_chunk_compiled_for_training_steps_the_envs_and_leaves_the_networks_alone(chunk):
    """`jit_chunk(learner, learn=False)` (the trainer's warmup): the envs step, the replay fills,
    and no update runs, so every network and the update counter are as they were. Catches the
    warmup compiled as a learning chunk."""
    from vtsrl.learner import jit_chunk

    learner, hp, state, _ = chunk
    after = jit_chunk(learner, learn=False, iterations=2)(jax.tree.map(jnp.copy, state), hp)[0]
    assert int(after.iteration) == int(state.iteration) + 2 and int(after.replay.size) == int(state.replay.size) + 2 * N
    assert int(after.updates) == int(state.updates)
    for a, b in zip(jax.tree.leaves(after.sac), jax.tree.leaves(state.sac), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
