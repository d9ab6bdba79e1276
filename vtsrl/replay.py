"""A fixed-capacity replay ring buffer held in the training carry.

Each iteration writes one row per env with a single dynamic_update_slice at the write pointer
(O(num_envs) work, no roll of the whole buffer). The capacity is rounded down to a multiple of
num_envs so a write never straddles the end.
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    obs: jnp.ndarray
    action: jnp.ndarray
    # The learner's reward. Stored as received at collection time (for logs); the learner recomputes
    # it from the fields below whenever a batch is drawn, with the scheduler of that moment.
    reward: jnp.ndarray
    task_reward: jnp.ndarray  # the env's R_t
    duration: jnp.ndarray
    next_obs: jnp.ndarray  # the observation the step ended on (before any auto-reset)
    terminal: jnp.ndarray  # 1.0 for a true termination; time limits are not terminal
    out_of_map: jnp.ndarray  # goal-independent outcome flags, kept so a goal can be relabeled
    on_line: jnp.ndarray
    progress: jnp.ndarray  # d_prev - d in m toward the row's goal (the env's metrics["progress"])
    charge: jnp.ndarray  # the line or boundary part of R_t (metrics["charge"])


@struct.dataclass
class ReplayBuffer:
    data: Transition  # each leaf (capacity, ...)
    insert_at: jnp.ndarray  # int32 row of the next write
    size: jnp.ndarray  # int32 rows filled


def buffer_capacity(requested: int, num_envs: int) -> int:
    return max(num_envs, (requested // num_envs) * num_envs)


def init_replay(example: Transition, capacity: int) -> ReplayBuffer:
    """example holds one row per leaf (no batch axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    zero = jnp.zeros((), jnp.int32)
    return ReplayBuffer(data=data, insert_at=zero, size=zero)


def add_batch(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write batch (num_envs rows per leaf) at insert_at; the capacity is a multiple of num_envs."""
    rows = jax.tree.leaves(batch)[0].shape[0]
    capacity = jax.tree.leaves(buffer.data)[0].shape[0]
    data = jax.tree.map(
        lambda store, new: jax.lax.dynamic_update_slice_in_dim(store, new.astype(store.dtype), buffer.insert_at, 0),
        buffer.data,
        batch,
    )
    return ReplayBuffer(
        data=data, insert_at=(buffer.insert_at + rows) % capacity, size=jnp.minimum(buffer.size + rows, capacity)
    )


def sample(buffer: ReplayBuffer, key, batch_size: int) -> Transition:
    """Uniform over the filled rows (with replacement)."""
    return sample_rows(buffer.data, key, batch_size, buffer.size)


def sample_rows(rows: Transition, key, batch_size: int, size=None) -> Transition:
    """Uniform over the first `size` rows (all when None), with replacement."""
    count = jax.tree.leaves(rows)[0].shape[0] if size is None else size
    index = sample_index(key, batch_size, count)
    return jax.tree.map(lambda x: x[index], rows)


def sample_index(key, batch_size: int, count) -> jnp.ndarray:
    """batch_size row numbers uniform in [0, count), with replacement."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(count, 1))
