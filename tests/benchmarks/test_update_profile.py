"""The per-op profile of one update: its matmul work read from the optimized HLO (against a hand
count of 2 M N K per product), and its trace's ops adding up to no more than the update."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.update_profile import dot_flops, profile


def test_dot_flops_counts_2mnk_for_each_product_and_gives_a_fusion_its_dots():
    m, k, n, p = 32, 48, 64, 8
    f = jax.jit(lambda a, b, c: jnp.tanh(a @ b) @ c)
    hlo = f.lower(jnp.ones((m, k)), jnp.ones((k, n)), jnp.ones((n, p))).compile().as_text()
    dots, per_op = dot_flops(hlo)
    assert sorted(dots.values()) == sorted([2 * m * k * n, 2 * m * n * p])
    # the ops the program runs (its entry computation's) carry every product once, fused or not
    entry = hlo[hlo.index("\nENTRY") :].split("\n}")[0]
    top = [line.split("=")[0].split()[-1].lstrip("%") for line in entry.splitlines()[1:] if "=" in line]
    assert sum(per_op.get(name, 0) for name in top) == sum(dots.values())


@pytest.mark.parametrize("batch", [64])
def test_the_traced_ops_of_an_update_add_up_to_at_most_its_time(batch):
    r = profile(batch, calls=3)
    assert r["ops"] and 0 < r["op_seconds"] <= 1.5 * r["update_seconds"]
    assert abs(sum(o["share_of_ops"] for o in r["ops"]) - 1.0) < 1e-9
    assert r["dot_flops"] > 0 and 0 < r["dot_seconds"] <= r["op_seconds"]
    # the default networks' products: 2 x 256 x 256 per hidden layer and row, several per update
    assert r["dot_flops"] >= 2 * batch * 256 * 256


def test_the_timed_chunk_applies_each_update_once_on_its_own_batch_in_order():
    """The chunk timed as "an update as training runs it" must be `updates` updates, the i-th on
    batches[i] with the i-th key: a scan over one batch only, or over fewer steps, would time
    something else. Checked against the same updates called one by one."""
    from benchmarks.update_profile import _batch, update_chunk
    from vtsrl.config import Config, HParams
    from vtsrl.sac import init_sac, make_sac, update

    config = Config(batch_size=16, hidden_sizes=(32, 32))
    sac, hp = make_sac(config), HParams.from_config(config)
    state = init_sac(sac, jax.random.key(1), 49, 3, hp)
    batches = [_batch(16, 49, 3, jax.random.key(10 + i)) for i in range(3)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *batches)
    key = jax.random.key(7)
    chunked = jax.jit(update_chunk(sac, hp, 3))(state, stacked, key)
    one = jax.jit(lambda s, b, k: update(sac, s, b, k, hp)[0])
    for batch, k in zip(batches, jax.random.split(key, 3)):
        state = one(state, batch, k)
    for got, want in zip(jax.tree.leaves(chunked), jax.tree.leaves(state)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-6)
    assert not np.allclose(
        np.asarray(jax.tree.leaves(chunked.critic_params)[0]),
        np.asarray(jax.tree.leaves(init_sac(sac, jax.random.key(1), 49, 3, hp).critic_params)[0]),
    )
