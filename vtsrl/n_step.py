"""n-step returns: a row's critic target sums the rewards of the steps that follow it in its
episode, then bootstraps once, discounted by gamma ** the summed duration (Config.n_step).

A replay row's successor in its env is `stride` rows on (the ring writes one row per env per
iteration); a demonstration's is the next row (each drive's rows are stored in order). Whether a
row continues the one before it is read from the rows themselves: its observation is the other's
next observation bit for bit, which fails across an auto-reset, across the ring's write pointer
and across rows not written yet, so no episode id is stored.
"""

import jax
import jax.numpy as jnp

from vtsrl.replay import Transition


def following_rows(rows: Transition, index, stride: int, steps: int) -> Transition:
    """rows[(index + k * stride) % len(rows)] for k < steps: each leaf (steps, len(index), ...)."""
    capacity = jax.tree.leaves(rows)[0].shape[0]
    at = (index[None, :] + stride * jnp.arange(steps)[:, None]) % capacity
    return jax.tree.map(lambda x: x[at], rows)


def continues(steps: Transition) -> jnp.ndarray:
    """(steps, batch) bool: step k is the next step of step k - 1's episode (step 0: True)."""
    joined = jnp.all(steps.obs[1:] == steps.next_obs[:-1], axis=-1)
    return jnp.concatenate([jnp.ones_like(joined[:1]), joined])


def n_step_return(steps: Transition, joined, gamma) -> Transition:
    """One row per column of `steps` (leaves (n, batch, ...), rewards already the learner's): obs and
    action of step 0, reward sum_k gamma ** (D_0 + ... + D_(k-1)) * r_k over the steps up to the
    first that ends its episode (terminal, or the next not joined) or the n-th, and that step's
    next_obs and terminal; duration the steps' summed duration, so the bootstrap's discount is
    gamma ** duration. Other fields are step 0's."""
    ended_before = jnp.cumsum(jnp.concatenate([jnp.zeros_like(steps.terminal[:1]), steps.terminal[:-1]]), axis=0) > 0
    inside = (jnp.cumprod(joined.astype(jnp.int32), axis=0) > 0) & ~ended_before
    weight = inside.astype(steps.duration.dtype)
    elapsed = jnp.cumsum(weight * steps.duration, axis=0) - weight * steps.duration  # before step k
    reward = jnp.sum(weight * gamma**elapsed * steps.reward, axis=0)
    last = jnp.sum(inside, axis=0) - 1
    pick = lambda x: jnp.take_along_axis(x, last.reshape((1, -1) + (1,) * (x.ndim - 2)), axis=0)[0]
    first = jax.tree.map(lambda x: x[0], steps)
    return first.replace(
        reward=reward,
        next_obs=pick(steps.next_obs),
        terminal=pick(steps.terminal),
        duration=jnp.sum(weight * steps.duration, axis=0),
    )
