"""n-step returns (Config.n_step): the summing rule against a plain Python loop, the rows' own test
of episode continuity against the episodes the envs ended, and a drawn batch rebuilt in NumPy
from the replay rows it came from."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fixture_scope import module_except_in_mutation_stats
from tiny_config import TINY

from vtsrl.config import Config, HParams
from vtsrl.learner import make_learner
from vtsrl.n_step import continues, following_rows, n_step_return
from vtsrl.replay import Transition

GAMMA = 0.85


def _random_steps(rng, n, batch):
    f = lambda *shape: rng.normal(size=shape).astype(np.float32)
    return Transition(
        obs=f(n, batch, 3),
        action=f(n, batch, 2),
        reward=f(n, batch),
        task_reward=f(n, batch),
        duration=rng.uniform(0.02, 0.5, (n, batch)).astype(np.float32),
        next_obs=f(n, batch, 3),
        terminal=(rng.uniform(size=(n, batch)) < 0.2).astype(np.float32),
        out_of_map=np.zeros((n, batch), np.float32),
        on_line=np.zeros((n, batch), np.float32),
        progress=f(n, batch),
        charge=f(n, batch),
    )


def _loop_reference(steps, joined, gamma):
    """The n-step row of each column, one step at a time."""
    n, batch = steps.reward.shape
    out = {k: [] for k in ("reward", "next_obs", "terminal", "duration")}
    for b in range(batch):
        total, elapsed, last = 0.0, 0.0, 0
        for k in range(n):
            if k > 0 and (not joined[k, b] or steps.terminal[k - 1, b] > 0):
                break
            total += gamma**elapsed * float(steps.reward[k, b])
            elapsed += float(steps.duration[k, b])
            last = k
        out["reward"].append(total)
        out["next_obs"].append(steps.next_obs[last, b])
        out["terminal"].append(steps.terminal[last, b])
        out["duration"].append(elapsed)
    return {k: np.asarray(v) for k, v in out.items()}


def test_n_step_return_matches_a_step_by_step_loop():
    """Catches a window that runs past a terminal or a reset, a discount counted in steps instead
    of seconds or off by one step, and the wrong step's next_obs bootstrapped from."""
    rng = np.random.default_rng(0)
    steps = _random_steps(rng, 4, 200)
    joined = rng.uniform(size=(4, 200)) < 0.8
    joined[0] = True
    got = jax.tree.map(np.asarray, n_step_return(jax.tree.map(jnp.asarray, steps), jnp.asarray(joined), GAMMA))
    want = _loop_reference(steps, joined, GAMMA)
    np.testing.assert_allclose(got.reward, want["reward"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got.duration, want["duration"], rtol=1e-5)
    np.testing.assert_array_equal(got.next_obs, want["next_obs"])
    np.testing.assert_array_equal(got.terminal, want["terminal"])
    np.testing.assert_array_equal(got.obs, steps.obs[0])
    np.testing.assert_array_equal(got.action, steps.action[0])
    # every length from 1 to 4 occurs, so the test saw windows cut at each place
    lengths = {round(float(d / s), 3) for d, s in zip(want["duration"], steps.duration[0])}
    assert len(lengths) > 4


def test_following_rows_step_by_stride_and_wrap():
    rows = Transition(**{name: np.arange(10.0) for name in Transition.__dataclass_fields__})
    got = np.asarray(following_rows(jax.tree.map(jnp.asarray, rows), jnp.asarray([1, 7]), 3, 3).obs)
    np.testing.assert_array_equal(got, [[1, 7], [4, 0], [7, 3]])


SAC_N_STEP = dict(
    TINY,
    algo="sac",
    discount="per_second",
    gamma=GAMMA,
    n_step=3,
    demo_fraction=0.5,
    demo_tasks_per_goal=2,
    relabel_fraction=0.0,
    batch_size=64,
    random_steps=400,
    max_episode_steps=20,
    distance="euclidean",
    geodesic_clearance=0.0,
    line_clearance=0.0,  # the planner keeps no clearance here; most of its drives stay demonstrations
)


@pytest.fixture(scope=module_except_in_mutation_stats)
def warm_sac():
    config = Config(**SAC_N_STEP)
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    warmup = partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations)
    state, metrics = jax.jit(warmup)(state, hp)
    return learner, hp, state, jax.tree.map(np.asarray, metrics)


def test_rows_continue_exactly_where_no_episode_ended(warm_sac):
    """Each env's consecutive replay rows join by obs == next_obs except where its episode ended:
    as many breaks as episodes ended (less those of the last iteration, which has no successor),
    and never after a terminal row. Catches a continuity test that joins across resets (the
    n-step sum would run into the next episode) or breaks inside episodes."""
    learner, _, state, metrics = warm_sac
    data = jax.tree.map(np.asarray, state.replay.data)
    size, envs = int(state.replay.size), learner.config.num_envs
    assert size == learner.warmup_iterations * envs  # nothing overwritten yet
    pairs = jax.tree.map(lambda x: np.stack([x[: size - envs], x[envs:size]]), data)
    joined = np.asarray(continues(jax.tree.map(jnp.asarray, pairs)))[1]
    breaks = int((~joined).sum())
    ended = int(metrics["episodes"])
    assert ended > envs  # 20-step episodes over 50 iterations: more than one end per env
    assert ended - envs <= breaks <= ended
    assert not joined[data.terminal[: size - envs] > 0].any()


def _row_index(rows, table):
    key = lambda t: np.concatenate([t.obs, t.action], axis=1)
    where = {r.tobytes(): i for i, r in enumerate(key(table))}
    return np.array([where[r.tobytes()] for r in key(rows)])


def test_drawn_batch_is_the_n_step_sum_of_the_rows_that_follow(warm_sac):
    """The online half of a drawn batch rebuilt from the replay (each row's successors num_envs
    rows on), the demonstration half from the next rows of its drive; SAC's reward is R_t plus
    the progress shaping. Catches the wrong stride, demonstrations summed across drives, and
    rewards summed before they are computed."""
    learner, hp, state, _ = warm_sac
    batch = jax.tree.map(np.asarray, jax.jit(learner.draw_batch)(state, jax.random.PRNGKey(3), hp))
    half, envs = learner.config.batch_size // 2, learner.config.num_envs
    size = int(state.replay.size)
    replay = jax.tree.map(lambda x: np.asarray(x)[:size], state.replay.data)
    demos = jax.tree.map(np.asarray, state.demos)
    shaping = float(hp.progress_shaping)
    for table, part, stride in ((replay, slice(0, half), envs), (demos, slice(half, None), 1)):
        rows = jax.tree.map(lambda x: x[part], batch)
        first = _row_index(rows, table)
        at = np.stack([(first + k * stride) % len(table.obs) for k in range(3)])
        steps = jax.tree.map(lambda x: x[at], table)
        steps = steps.replace(reward=steps.task_reward + shaping * steps.progress)
        joined = np.concatenate([np.ones((1, len(first)), bool), np.all(steps.obs[1:] == steps.next_obs[:-1], axis=-1)])
        want = _loop_reference(steps, joined, GAMMA)
        np.testing.assert_allclose(rows.reward, want["reward"], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(rows.duration, want["duration"], rtol=1e-5)
        np.testing.assert_array_equal(rows.next_obs, want["next_obs"])
        assert (want["duration"] > steps.duration[0] * 2.5).mean() > 0.5  # most rows summed all 3 steps


def test_n_step_needs_the_discount_per_second():
    with pytest.raises(ValueError, match="'n_step'.*per_second"):
        Config(algo="sac", n_step=3)
    with pytest.raises(ValueError, match="'n_step'"):
        Config(n_step=0, discount="per_second")
