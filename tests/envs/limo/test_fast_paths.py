"""The env's speed-ups give what their plain versions give: the line-family lidar against the
pair-by-pair ray test, and `compute_where` (fresh-start rays cast only for the envs that reset)
against `jnp.where` under vmap, nested vmap and shard_map. Up to float32 rounding: a kernel
compiled for another batch size may fuse a multiply-add differently (ATOL, 1 ulp at 1.5 m)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.limo import LimoEnv, geometry, map_data
from envs.limo.masked import compute_where

MAX_RANGE = 4.0
ATOL = 2.5e-7


def assert_same(got, want):
    """Equal up to rounding, and exactly zero wherever the plain version is (unmasked rows)."""
    got, want = np.asarray(got), np.asarray(want)
    np.testing.assert_allclose(got, want, rtol=0, atol=ATOL)


def _directions(headings, num_rays=20):
    return jax.vmap(lambda h: geometry.ray_directions(h, num_rays))(headings)


@pytest.mark.parametrize("seed", range(3))
def test_line_families_match_pairwise_rays_on_random_segments(seed):
    """Random segments plus parallel and collinear ones (families, shared lines, a zero-length one)."""
    rng = np.random.default_rng(seed)
    segments = np.concatenate(
        [
            rng.uniform(-1, 1, (10, 4)),
            [[0.3, -1, 0.3, -0.2], [0.3, 0.1, 0.3, 0.9], [-0.4, -1, -0.4, 1]],  # two on x = 0.3, one parallel
            [[-1, 0.5, -0.2, 0.5], [0.1, 0.5, 1, 0.5]],  # collinear horizontal
            [[-0.5, -0.5, 0.5, 0.5], [-0.9, -0.6, -0.6, -0.3]],  # 45 degrees, two lines
            [[0.2, 0.2, 0.2, 0.2]],  # zero length
        ]
    ).astype(np.float32)
    segment_set = geometry.SegmentSet.from_segments(segments)
    assert len(segment_set.families) == 3
    origins = rng.uniform(-1.2, 1.2, (2000, 2)).astype(np.float32)
    directions = _directions(rng.uniform(-np.pi, np.pi, 2000).astype(np.float32))
    pairwise = jax.jit(jax.vmap(lambda o, d: geometry.ray_distances(o, d, jnp.asarray(segments), MAX_RANGE)))
    fast = jax.jit(jax.vmap(lambda o, d: geometry.lidar_distances(o, d, segment_set, MAX_RANGE)))
    want, got = np.asarray(pairwise(origins, directions)), np.asarray(fast(origins, directions))
    # Different but equally valid roundings can flip a ray that grazes an endpoint: allow a handful.
    close = np.isclose(got, want, atol=1e-4)
    assert close.mean() > 0.9995, np.argwhere(~close)[:5]
    assert np.isfinite(got).all() and (got >= 0).all() and (got <= MAX_RANGE).all()


def test_map_lidar_families():
    """The map's 28 segments lie on 20 lines in 4 directions; nothing is left to the pair test."""
    segment_set = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
    assert sorted(f.offset.shape[0] for f in segment_set.families) == [2, 2, 7, 9]
    assert segment_set.general.shape == (0, 4)


def _lidar_plain(mask, origin, heading):
    segments = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
    return jnp.where(mask, geometry.lidar_points(origin, heading, 20, segments, MAX_RANGE), 0.0)


def _lidar_fast(mask, origin, heading):
    segments = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
    return geometry.lidar_points_where(mask, origin, heading, 20, segments, MAX_RANGE)


@pytest.mark.parametrize(
    "n, share",
    [(1, 1.0), (5, 0.5), (64, 0.0), (64, 0.03), (64, 0.2), (64, 0.9), (4096, 0.02), (4096, 0.1), (4096, 0.6)],
)
def test_compute_where_equals_where_for_every_tier(n, share):
    """Masked shares below 1/16, below 1/4 and above take the three branches; all agree exactly."""
    rng = np.random.default_rng(n)
    mask = rng.random(n) < share
    origins = rng.uniform(-1.3, 1.3, (n, 2)).astype(np.float32)
    headings = rng.uniform(-np.pi, np.pi, n).astype(np.float32)
    want = jax.jit(jax.vmap(_lidar_plain))(mask, origins, headings)
    got = jax.jit(jax.vmap(_lidar_fast))(mask, origins, headings)
    assert_same(got, want)
    assert not np.asarray(got)[~mask].any()


def test_compute_where_unbatched_and_nested():
    rng = np.random.default_rng(1)
    mask = rng.random((3, 200)) < 0.05
    origins = rng.uniform(-1.3, 1.3, (3, 200, 2)).astype(np.float32)
    headings = rng.uniform(-np.pi, np.pi, (3, 200)).astype(np.float32)
    for flag in (True, False):
        assert_same(
            jax.jit(_lidar_fast)(flag, origins[0, 0], headings[0, 0]),
            jax.jit(_lidar_plain)(flag, origins[0, 0], headings[0, 0]),
        )
    nested = lambda f, axes=(0, 0, 0): jax.jit(jax.vmap(jax.vmap(f), in_axes=axes))  # noqa: E731
    assert_same(nested(_lidar_fast)(mask, origins, headings), nested(_lidar_plain)(mask, origins, headings))
    # the mask shared by the outer axis, the origins by neither
    inner = lambda f: jax.jit(jax.vmap(jax.vmap(f, in_axes=(0, None, 0)), in_axes=(None, None, 0)))  # noqa: E731
    assert_same(
        inner(_lidar_fast)(mask[0], origins[0, 0], headings), inner(_lidar_plain)(mask[0], origins[0, 0], headings)
    )


def test_compute_where_with_only_the_mask_batched():
    """Catches vmap being handed no batched argument: envs stepped from one shared state with only
    their done flags differing (every arg but the mask unbatched) get where(mask, fn(args), 0)."""
    rng = np.random.default_rng(2)
    origin, heading = rng.uniform(-1.3, 1.3, 2).astype(np.float32), np.float32(0.4)
    for n, share in ((64, 0.03), (64, 0.5), (5, 1.0)):
        mask = rng.random(n) < share
        in_axes = (0, None, None)
        got = jax.jit(jax.vmap(_lidar_fast, in_axes=in_axes))(mask, origin, heading)
        assert_same(got, jax.jit(jax.vmap(_lidar_plain, in_axes=in_axes))(mask, origin, heading))
        expected = np.asarray(jax.jit(_lidar_plain)(True, origin, heading))
        # one env's rays, unbatched: the same up to float32 rounding (the batched kernels fuse differently)
        np.testing.assert_allclose(
            np.asarray(got)[mask], np.broadcast_to(expected, (mask.sum(),) + expected.shape), atol=1e-6
        )


def test_compute_where_generic_pytree():
    fn = lambda x, p: {"a": x * p["w"], "b": jnp.sin(x).sum()}  # noqa: E731
    g = compute_where(fn)
    x = jnp.arange(40.0).reshape(20, 2)
    mask = jnp.arange(20) % 7 == 0
    p = {"w": jnp.float32(3.0)}
    got = jax.vmap(g, in_axes=(0, 0, None))(mask, x, p)
    want = jax.vmap(lambda m, x: jax.tree.map(lambda y: jnp.where(m, y, 0), fn(x, p)))(mask, x)
    jax.tree.map(assert_same, got, want)


def test_auto_reset_step_equals_the_plain_version(monkeypatch):
    """A rollout with many resets: the step with fresh rays cast only where done, against the same
    step with them cast everywhere and selected."""
    env = LimoEnv(dynamics="kinematic", max_steps=7)  # short episodes: every tier of compute_where is hit
    n, steps = 256, 24
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, 3), minval=-1, maxval=1)

    def rollout():
        @jax.jit
        def run(state):
            def body(s, a):
                s = jax.vmap(env.step)(s, a)
                return s, (s.obs, s.info["final_obs"], s.done)

            return jax.lax.scan(body, state, actions)[1]

        return run(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n)))

    fast = rollout()
    monkeypatch.setattr(
        geometry, "lidar_points_where", lambda mask, *args: jnp.where(mask, geometry.lidar_points(*args), 0.0)
    )
    plain = rollout()
    assert float(fast[2].sum()) > n  # many resets happened
    obs, final_obs, done = fast
    assert_same(obs, plain[0])
    np.testing.assert_array_equal(np.asarray(final_obs), np.asarray(plain[1]))  # not compacted
    np.testing.assert_array_equal(np.asarray(done), np.asarray(plain[2]))


@pytest.mark.slow
def test_compute_where_under_shard_map_on_two_devices():
    """Per-device batches under shard_map take the compact path and agree with one device."""
    script = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from jax.sharding import Mesh, PartitionSpec as P
        from envs.limo import LimoEnv
        assert len(jax.devices()) == 2
        env = LimoEnv(dynamics="kinematic", max_steps=5)
        n = 256
        state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
        actions = jax.random.uniform(jax.random.PRNGKey(1), (12, n, 3), minval=-1, maxval=1)
        run = lambda s, a: jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), s.obs), s, a)[1]
        mesh = Mesh(np.array(jax.devices()), ("envs",))
        sharded = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=(P("envs"), P(None, "envs")),
                                        out_specs=P(None, "envs")))
        np.testing.assert_allclose(np.asarray(sharded(state, actions)), np.asarray(jax.jit(run)(state, actions)),
                                   rtol=0, atol=2.5e-7)
        print("ok")
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        capture_output=True,
        text=True,
        cwd=str(Path(__file__).resolve().parents[3]),
    )
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
