"""MOSEAC's scheduler through `vtsrl.scheduler.update_scheduler`: the trend is over episode
averages (not sums), a flat trend leaves alpha_m alone, the decision agrees with numpy.polyfit's
slope, and every episode finished in a check's iteration counts."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vtsrl.scheduler import init_scheduler, update_scheduler

PSI = 0.25


@partial(jax.jit, static_argnames="k_update")
def _step(state, reward, done, k_update):
    return update_scheduler(state, reward, done, k_update=k_update, psi=PSI, alpha_max=10.0)


def _episodes(lists_of_rewards, k_update):
    """One env living the given episodes in order (each list one episode's rewards)."""
    s = init_scheduler(1, k_update, 1.0)
    for rewards in lists_of_rewards:
        for i, r in enumerate(rewards):
            s = _step(s, jnp.asarray([r], jnp.float32), jnp.asarray([i == len(rewards) - 1]), k_update)
    return s


def test_the_trend_is_over_episode_averages_not_sums():
    """Averages 10 then 6 (declining) while the sums go 10 then 18 (rising): alpha_m must rise;
    averages 1 then 3 (rising) while the sums go 4 then 3: it must not. Catches the average
    replaced by the episode's sum, or the length counted wrong (e.g. not reset after an episode)."""
    falling = _episodes([[10.0], [6.0, 6.0, 6.0]], k_update=2)
    assert int(falling.checks) == 1 and float(falling.alpha_m) == pytest.approx(1.0 + PSI)
    rising = _episodes([[1.0, 1.0, 1.0, 1.0], [3.0]], k_update=2)
    assert int(rising.checks) == 1 and float(rising.alpha_m) == 1.0 and int(rising.increases) == 0


def test_a_flat_trend_leaves_alpha_m_unchanged():
    """Four episodes of the same average: slope exactly 0 (small integers are exact in float32),
    which is not a decline. Catches `slope < 0` turned into `slope <= 0`."""
    s = _episodes([[2.0], [2.0, 2.0], [2.0], [2.0, 2.0, 2.0]], k_update=4)
    assert int(s.checks) == 1 and int(s.increases) == 0 and float(s.alpha_m) == 1.0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-50, 50, allow_nan=False, width=32), min_size=5, max_size=5))
def test_the_decision_follows_numpy_polyfit(averages):
    """k_update = 5 one-step episodes: alpha_m rises by psi exactly when numpy.polyfit's slope of
    the five averages against 1..5 is negative."""
    slope = np.polyfit(np.arange(1, 6), np.asarray(averages, np.float64), 1)[0]
    if abs(slope) < 1e-2:  # float32 rounding may take either side of 0 there
        return
    s = _episodes([[a] for a in averages], k_update=5)
    assert int(s.checks) == 1
    assert float(s.alpha_m) == pytest.approx(1.0 + PSI * (slope < 0))


def test_every_episode_of_the_checking_iteration_counts():
    """Three envs finish together with k_update = 2: the slope is over all three averages [1, 2, 0]
    (polyfit: -0.5, a decline), not the first two (+1). Catches the count capped at k_update, or
    the finished episodes put in the wrong slots."""
    s = init_scheduler(3, 2, 1.0)
    s = _step(s, jnp.asarray([1.0, 2.0, 0.0]), jnp.asarray([True, True, True]), 2)
    assert np.polyfit([1, 2, 3], [1.0, 2.0, 0.0], 1)[0] < 0
    assert int(s.episodes) == 3 and int(s.checks) == 1 and float(s.alpha_m) == pytest.approx(1.0 + PSI)
    # the slots follow env order: averages [0, 2, 1] in env order rise (a reordering could fall)
    order = init_scheduler(3, 3, 1.0)
    order = _step(order, jnp.asarray([0.0, 2.0, 1.0]), jnp.asarray([True, True, True]), 3)
    assert np.polyfit([1, 2, 3], [0.0, 2.0, 1.0], 1)[0] > 0 and float(order.alpha_m) == 1.0


def test_an_unfinished_episode_keeps_its_running_sum_across_a_check():
    """Env 1 is mid-episode when env 0's episodes trigger a check: its sum and length carry on, so
    its episode's average is over all its steps. Catches the running sums reset at every check
    (or for every env when one finishes)."""
    s = init_scheduler(2, 2, 1.0)
    not_done = jnp.asarray([False, False])
    s = _step(s, jnp.asarray([5.0, 9.0]), jnp.asarray([True, False]), 2)
    s = _step(s, jnp.asarray([4.0, 9.0]), jnp.asarray([True, False]), 2)  # check: averages 5, 4
    assert int(s.checks) == 1 and float(s.alpha_m) == pytest.approx(1.0 + PSI)
    s = _step(s, jnp.asarray([0.0, 3.0]), not_done, 2)
    np.testing.assert_allclose(np.asarray(s.episode_reward_sum), [0.0, 21.0])
    np.testing.assert_allclose(np.asarray(s.episode_length), [1.0, 3.0])
