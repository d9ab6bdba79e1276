"""`compute_where(fn)`: a per-env function evaluated only for the envs that need it.

Auto-reset needs the fresh start's lidar only for the envs whose episode just ended (1-3 % of
them per step under random actions), yet `jnp.where(done, fresh, ...)` under `jax.vmap` computes
it for all. `compute_where(fn)(mask, *args)` equals `where(mask, fn(*args), 0)`, but its vmap
rule gathers the masked rows into a smaller batch, runs `fn` on those only and puts the results
back in place: what the plain version gives, up to float32 rounding (the smaller batch compiles to
kernels of its own, which may fuse a multiply-add differently: 1 ulp). The compact batch has a
fixed size (a tier: 1/16 or 1/4 of the batch); when more rows are masked, `lax.switch` takes the
next tier or the whole batch, so the result never depends on the count.

Nested vmaps (a sweep over seeds around the env batch) merge their axes into one batch, so the
saving holds there too. Under `jax.jit` with a sharded batch, the gather crosses devices: shard
with `shard_map` (per-device batches), as `benchmarks/bench_env.py` does.
"""

import functools
import math

import jax
import jax.numpy as jnp
from jax import custom_batching

TIERS = (1 / 16, 1 / 4)  # compact batch sizes, as fractions of the batch


def compute_where(fn, tiers=TIERS):
    """g(mask, *args) == jax.tree.map(lambda y: where(mask, y, 0), fn(*args)), computing fn only
    where mask is set. mask is a bool scalar per call; args are pytrees."""

    @custom_batching.custom_vmap
    def g(mask, *args):
        # Unbatched (one env), fn runs either way: a lax.cond would save it, but its branches'
        # types must agree under shard_map, and one env is not where the time goes.
        return jax.tree.map(lambda y: jnp.where(mask, y, jnp.zeros_like(y)), fn(*args))

    @g.def_vmap
    def g_vmap(axis_size, in_batched, mask, *args):
        mask = mask if in_batched[0] else jnp.broadcast_to(mask, (axis_size,))
        leaves, treedef = jax.tree.flatten(args)
        flags = tuple(jax.tree.leaves(in_batched[1:]))
        out = _batched(fn, tiers, treedef, flags)(mask, *leaves)
        return out, jax.tree.map(lambda _: True, out)

    return g


@functools.lru_cache(maxsize=None)
def _batched(fn, tiers, treedef, flags):
    """h(mask (n,), *leaves): leaves[i] has the leading batch axis n where flags[i]."""

    def call(leaves, rows, n):
        """vmap(fn) over `rows` of the batched leaves (None: all n of them)."""
        if not any(flags):  # only the mask is batched: every row's fn is the same, computed once
            out = fn(*jax.tree.unflatten(treedef, leaves))
            size = n if rows is None else rows.shape[0]
            return jax.tree.map(lambda y: jnp.broadcast_to(y, (size,) + y.shape), out)
        picked = [leaf[rows] if flag and rows is not None else leaf for leaf, flag in zip(leaves, flags)]
        axes = jax.tree.unflatten(treedef, [0 if flag else None for flag in flags])
        return jax.vmap(fn, in_axes=tuple(axes))(*jax.tree.unflatten(treedef, picked))

    @custom_batching.custom_vmap
    def h(mask, *leaves):
        n = mask.shape[0]

        def masked(out):
            return jax.tree.map(lambda y: jnp.where(mask.reshape((n,) + (1,) * (y.ndim - 1)), y, 0), out)

        def compact(size):
            def run():
                rows = jnp.nonzero(mask, size=size, fill_value=0)[0]
                slot = jnp.clip(jnp.cumsum(mask) - 1, 0, size - 1)  # each row's place among the masked
                return masked(jax.tree.map(lambda y: y[slot], call(leaves, rows, n)))

            return run

        sizes = sorted({math.floor(n * f) for f in tiers if 0 < math.floor(n * f) < n})
        branches = [compact(s) for s in sizes] + [lambda: masked(call(leaves, None, n))]
        if len(branches) == 1:
            return branches[0]()
        count = jnp.sum(mask, dtype=jnp.int32)
        return jax.lax.switch(jnp.sum(jnp.asarray(sizes) < count), branches)

    @h.def_vmap
    def h_vmap(m, in_batched, mask, *leaves):
        # An outer vmap of size m: fold it into the batch (m * n rows) and compact over all of them.
        mask = mask if in_batched[0] else jnp.broadcast_to(mask, (m,) + mask.shape)
        n = mask.shape[1]
        merged, merged_flags = [], []
        for leaf, outer, inner in zip(leaves, in_batched[1:], flags):
            if inner:
                leaf = leaf if outer else jnp.broadcast_to(leaf, (m,) + leaf.shape)
                leaf = leaf.reshape((m * n,) + leaf.shape[2:])
            elif outer:  # batched over the outer axis only: one copy per row
                leaf = jnp.repeat(leaf, n, axis=0)
            merged.append(leaf)
            merged_flags.append(inner or outer)
        out = _batched(fn, tiers, treedef, tuple(merged_flags))(mask.reshape(m * n), *merged)
        out = jax.tree.map(lambda y: y.reshape((m, n) + y.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    return h
