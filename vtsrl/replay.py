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
    reward: jnp.ndarray  # the algorithm's shaped reward, as received at collection time
    task_reward: jnp.ndarray  # the env's R_t, kept for relabeling and analysis
    duration: jnp.ndarray
    next_obs: jnp.ndarray  # the observation the step ended on (before any auto-reset)
    terminal: jnp.ndarray  # 1.0 for a true termination; time limits are not terminal
    out_of_map: jnp.ndarray  # goal-independent outcome flags, kept so a goal can be relabeled
    on_line: jnp.ndarray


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
        buffer.data, batch)
    return ReplayBuffer(data=data, insert_at=(buffer.insert_at + rows) % capacity,
                        size=jnp.minimum(buffer.size + rows, capacity))


def sample(buffer: ReplayBuffer, key, batch_size: int) -> Transition:
    """Uniform over the filled rows (with replacement)."""
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda x: x[index], buffer.data)
