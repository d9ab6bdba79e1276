"""MOSEAC's reward-weight scheduler (paper, Definitions def:r_e, def:linregress, def:monotonic).

Lives in the training carry. Per-env running sums give each finished episode's average reward;
those averages collect until k_update episodes (over all envs) have finished, then the
least-squares slope of the averages decides whether alpha_m grows by psi (capped at alpha_max),
and alpha_eps follows alpha_m. The original checks on every env step against a buffer cleared
every step, so its slope is taken over one point: a fault we do not copy.
"""

import jax.numpy as jnp
from flax import struct


def alpha_eps_of(alpha_m):
    """alpha_eps = 0.2 (1 - 1 / (1 + exp(1 - alpha_m))): 0.1 at alpha_m = 1, falling toward 0."""
    return 0.2 * (1.0 - 1.0 / (1.0 + jnp.exp(1.0 - alpha_m)))


def least_squares_slope(values, count):
    """Slope of values[0:count] against i = 1..count (Definition def:linregress); 0 for count < 2.

    values has a fixed length; entries at index >= count are ignored.
    """
    i = jnp.arange(1, values.shape[0] + 1, dtype=jnp.float32)
    mask = (i <= count).astype(jnp.float32)
    n = count.astype(jnp.float32)
    sum_i, sum_r = jnp.sum(i * mask), jnp.sum(values * mask)
    sum_ir, sum_ii = jnp.sum(i * values * mask), jnp.sum(i * i * mask)
    denominator = n * sum_ii - sum_i**2
    return jnp.where(count >= 2, (n * sum_ir - sum_i * sum_r) / jnp.where(count >= 2, denominator, 1.0), 0.0)


@struct.dataclass
class SchedulerState:
    alpha_m: jnp.ndarray
    alpha_eps: jnp.ndarray
    episode_reward_sum: jnp.ndarray  # (num_envs,)
    episode_length: jnp.ndarray  # (num_envs,)
    averages: jnp.ndarray  # (k_update + num_envs,) per-episode average rewards since the last check
    count: jnp.ndarray  # int32, valid entries in averages
    episodes: jnp.ndarray  # int32, finished episodes in all
    checks: jnp.ndarray  # int32, trend checks made
    increases: jnp.ndarray  # int32, checks that raised alpha_m


def init_scheduler(num_envs: int, k_update: int, init_alpha_m) -> SchedulerState:
    alpha_m = jnp.asarray(init_alpha_m, jnp.float32)
    zero_i = jnp.zeros((), jnp.int32)
    return SchedulerState(
        alpha_m=alpha_m,
        alpha_eps=alpha_eps_of(alpha_m),
        episode_reward_sum=jnp.zeros((num_envs,), jnp.float32),
        episode_length=jnp.zeros((num_envs,), jnp.float32),
        # room for one iteration's worth of episodes beyond k_update: several envs can finish at once
        averages=jnp.zeros((k_update + num_envs,), jnp.float32),
        count=zero_i,
        episodes=zero_i,
        checks=zero_i,
        increases=zero_i,
    )


def update_scheduler(state: SchedulerState, reward, done, k_update: int, psi, alpha_max) -> SchedulerState:
    """One iteration: reward (num_envs,) is the shaped reward just received, done (num_envs,) bool."""
    reward_sum = state.episode_reward_sum + reward
    length = state.episode_length + 1.0
    average = reward_sum / length
    # Finished episodes take the next free slots, in env order.
    slot = state.count + jnp.cumsum(done.astype(jnp.int32)) - 1
    slot = jnp.where(done, slot, state.averages.shape[0])  # out of range: dropped by the scatter
    averages = state.averages.at[slot].set(average, mode="drop")
    count = state.count + jnp.sum(done.astype(jnp.int32))

    check = count >= k_update
    declining = check & (least_squares_slope(averages, count) < 0.0)
    alpha_m = jnp.where(declining, jnp.minimum(state.alpha_m + psi, alpha_max), state.alpha_m)
    return SchedulerState(
        alpha_m=alpha_m,
        alpha_eps=alpha_eps_of(alpha_m),
        episode_reward_sum=jnp.where(done, 0.0, reward_sum),
        episode_length=jnp.where(done, 0.0, length),
        averages=jnp.where(check, 0.0, averages),
        count=jnp.where(check, 0, count),
        episodes=state.episodes + jnp.sum(done.astype(jnp.int32)),
        checks=state.checks + check.astype(jnp.int32),
        increases=state.increases + declining.astype(jnp.int32),
    )
