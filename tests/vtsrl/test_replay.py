"""vtsrl/replay.py on its own, row by row: the capacity rounding, the empty buffer's layout and
dtypes, writes (where they land, the pointer, the fill count, a dtype kept), and the sampler's range
(which rows it can draw, with and without a fill count). Expected rows are written out by hand;
each test runs in well under a second."""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vtsrl.replay import ReplayBuffer, add_batch, buffer_capacity, init_replay, sample, sample_rows


@struct.dataclass
class Row:
    """Two leaves of different shapes and dtypes (the buffer is generic over its pytree)."""

    obs: jnp.ndarray  # (3,) float32
    count: jnp.ndarray  # () int32


def _rows(values):
    v = np.asarray(values)
    return Row(obs=jnp.asarray(np.stack([v, 10 * v, 100 * v], 1), jnp.float32), count=jnp.asarray(v, jnp.int32))


def test_capacity_is_rounded_down_to_a_multiple_of_the_env_count_and_holds_one_write():
    """Catches the rounding done with / (a float, not a multiple) and the floor of num_envs lost."""
    assert buffer_capacity(20, 8) == 16 and isinstance(buffer_capacity(20, 8), int)
    assert buffer_capacity(24, 8) == 24
    assert buffer_capacity(3, 8) == 8  # never below one write of every env
    assert buffer_capacity(100_000, 16) == 100_000 and buffer_capacity(100_001, 16) == 100_000


def test_an_empty_buffer_has_capacity_rows_of_each_leaf_with_its_dtype_and_int_counters():
    """Catches a leaf's shape or dtype changed (an int leaf stored as float), and the pointer or
    fill count made float or left out."""
    buffer = init_replay(Row(obs=jnp.zeros((3,)), count=jnp.zeros((), jnp.int32)), capacity=6)
    assert buffer.data.obs.shape == (6, 3) and buffer.data.obs.dtype == jnp.float32
    assert buffer.data.count.shape == (6,) and buffer.data.count.dtype == jnp.int32
    assert not np.asarray(buffer.data.obs).any() and not np.asarray(buffer.data.count).any()
    for counter in (buffer.insert_at, buffer.size):
        assert counter.shape == () and counter.dtype == jnp.int32 and int(counter) == 0


def test_writes_land_at_the_pointer_along_rows_and_wrap():
    """Four writes of 2 rows into 6 rows: [1 2 . . . .], [1 2 3 4 . .], [1 2 3 4 5 6], [7 8 3 4 5 6];
    pointer 2, 4, 0, 2 and fill 2, 4, 6, 6, all int32 (6 rows, not 4: with a capacity of two writes
    a pointer moved backward lands on the same rows). Catches rows counted along the wrong axis, the
    pointer moved backward or by division, the fill count subtracted or unbounded, the write at the
    wrong axis or position."""
    buffer = init_replay(Row(obs=jnp.zeros((3,)), count=jnp.zeros((), jnp.int32)), capacity=6)
    expected = [
        ([1, 2, 0, 0, 0, 0], 2, 2),
        ([1, 2, 3, 4, 0, 0], 4, 4),
        ([1, 2, 3, 4, 5, 6], 0, 6),
        ([7, 8, 3, 4, 5, 6], 2, 6),
    ]
    for (a, b), (count, insert_at, size) in zip(((1, 2), (3, 4), (5, 6), (7, 8)), expected):
        buffer = jax.jit(add_batch)(buffer, _rows([a, b]))
        np.testing.assert_array_equal(np.asarray(buffer.data.count), count)
        np.testing.assert_array_equal(
            np.asarray(buffer.data.obs), np.stack([count, np.multiply(10, count), np.multiply(100, count)], 1)
        )
        assert (int(buffer.insert_at), int(buffer.size)) == (insert_at, size)
        assert buffer.insert_at.dtype == jnp.int32 and buffer.size.dtype == jnp.int32
    assert buffer.data.count.dtype == jnp.int32


def test_a_write_is_cast_to_the_stored_dtype():
    """A float64 NumPy batch into float32 / int32 leaves is stored in the buffer's dtypes. Catches
    the cast dropped or made to the default float (an int leaf then fails to update)."""
    buffer = init_replay(Row(obs=jnp.zeros((3,)), count=jnp.zeros((), jnp.int32)), capacity=2)
    batch = Row(obs=np.full((2, 3), 1.5), count=np.asarray([7, 8], np.int64))
    buffer = add_batch(buffer, batch)
    assert buffer.data.obs.dtype == jnp.float32 and buffer.data.count.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(buffer.data.count), [7, 8])


def _drawn(rows, size=None, n=400, seed=0):
    return sample_rows(rows, jax.random.PRNGKey(seed), n, size)


def test_sample_rows_draws_every_row_and_only_those_within_the_count():
    """Ten rows with a 3-wide leaf first: without a count every row 0..9 can come (not only the
    first 3, the leaf's width; row 0 too); with count 4 only rows 0..3; with count 1 only row 0,
    and with count 0 (an empty buffer) row 0. Catches the count taken from the wrong axis, the
    lower bound 1, the `size is None` test inverted or short-circuited, and a floor of 2 rows."""
    rows = _rows(np.arange(10))
    drawn = _drawn(rows)
    assert drawn.obs.shape == (400, 3) and drawn.count.shape == (400,)
    assert set(np.asarray(drawn.count).tolist()) == set(range(10))
    np.testing.assert_array_equal(np.asarray(drawn.obs)[:, 1], 10 * np.asarray(drawn.count))  # whole rows
    assert set(np.asarray(_drawn(rows, jnp.asarray(4)).count).tolist()) == {0, 1, 2, 3}
    assert set(np.asarray(_drawn(rows, jnp.asarray(1)).count).tolist()) == {0}
    assert set(np.asarray(_drawn(rows, jnp.asarray(0)).count).tolist()) == {0}


def test_sample_draws_the_filled_rows_of_the_buffer_by_its_key():
    """sample is sample_rows over the buffer's data and fill count, with the key and batch size
    given: 3 filled rows of 8 are all drawn and no other; another key gives another draw."""
    buffer = init_replay(Row(obs=jnp.zeros((3,)), count=jnp.zeros((), jnp.int32)), capacity=8)
    buffer = add_batch(buffer, _rows([4, 5, 6]))
    assert isinstance(buffer, ReplayBuffer) and int(buffer.size) == 3
    a = np.asarray(sample(buffer, jax.random.PRNGKey(1), 64).count)
    b = np.asarray(sample(buffer, jax.random.PRNGKey(2), 64).count)
    assert a.shape == (64,) and set(a.tolist()) == {4, 5, 6} and not np.array_equal(a, b)
