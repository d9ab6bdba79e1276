"""The brax peer benchmark's pieces: the device_put_replicated shim, brax's SAC on LimoEnv, and our
evaluation of brax's policy (tiny budget; the timings themselves are not checked)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

peer = pytest.importorskip("benchmarks.bench_brax_peer")

from envs.limo import LimoEnv  # noqa: E402
from vtsrl.networks import deterministic_action  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _reference():
    """JAX 0.10 still holds the removed function privately; compare against it where it is."""
    from jax._src import api

    return getattr(api, "device_put_replicated", None)


def test_shim_matches_device_put_replicated_on_one_device():
    tree = {"a": jnp.arange(6.0).reshape(2, 3), "b": (np.int32(7), 0.5), "c": jnp.zeros((), jnp.uint32)}
    devices = jax.local_devices()[:1]
    out = peer.device_put_replicated(tree, devices)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(out)):
        assert y.shape == (1,) + np.shape(x) and y.dtype == jnp.asarray(x).dtype
        np.testing.assert_array_equal(np.asarray(y)[0], np.asarray(x))
        assert y.addressable_shards[0].data.squeeze(0).shape == np.shape(x)  # what brax's _unpmap reads
    reference = _reference()
    if reference is not None:
        for y, r in zip(jax.tree.leaves(out), jax.tree.leaves(reference(tree, devices))):
            assert y.shape == r.shape and y.dtype == r.dtype and y.sharding.is_equivalent_to(r.sharding, y.ndim)
            np.testing.assert_array_equal(np.asarray(y), np.asarray(r))
    with pytest.raises(ValueError):
        peer.device_put_replicated(tree, [])


def test_shim_context_restores_jax():
    had = "device_put_replicated" in vars(jax)
    with peer.device_put_replicated_shim():
        assert callable(jax.device_put_replicated)
    assert ("device_put_replicated" in vars(jax)) == had


def test_shim_over_two_devices():
    """A leading axis of 2, slice i on device i, every slice the value (2 host devices)."""
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from benchmarks.bench_brax_peer import device_put_replicated
        devices = jax.devices()
        assert len(devices) == 2, devices
        x = jnp.arange(5.0)
        y = device_put_replicated({"x": x, "s": 3.0}, devices)
        assert y["x"].shape == (2, 5) and y["s"].shape == (2,)
        np.testing.assert_array_equal(np.asarray(y["x"]), np.stack([x, x]))
        shards = sorted(y["x"].addressable_shards, key=lambda s: s.index[0].start)
        assert [s.device for s in shards] == devices and all(s.data.shape == (1, 5) for s in shards)
        r = jax.pmap(lambda v: v * 2)(y["x"])
        np.testing.assert_array_equal(np.asarray(r), 2 * np.stack([x, x]))
        print("ok")
    """)
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-2000:]


def test_wrap_for_brax_needs_the_envs_own_reset():
    with pytest.raises(ValueError):
        peer.wrap_for_brax(LimoEnv(dynamics="kinematic", fixed_duration=0.05, auto_reset=False), episode_length=500)
    with pytest.raises(ValueError):
        peer.wrap_for_brax(LimoEnv(dynamics="kinematic", fixed_duration=0.05), episode_length=1000)
    env = peer.wrap_for_brax(LimoEnv(dynamics="kinematic", fixed_duration=0.05, max_steps=3), episode_length=3)
    state, step_fn = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2)), jax.jit(env.step)
    for step in range(1, 4):
        state = step_fn(state, jnp.zeros((2, 2)))
        np.testing.assert_array_equal(state.info["steps"], [step, step])
    # the env's own time limit: done and truncation together, as brax's SAC reads them
    np.testing.assert_array_equal(state.done, [1, 1])
    np.testing.assert_array_equal(state.info["truncation"], [1, 1])


@pytest.mark.slow
def test_brax_sac_runs_and_our_evaluator_scores_its_policy():
    config = peer.peer_config(
        True, total_steps=160, num_envs=4, batch_size=16, random_steps=64, hidden_sizes=(16,), buffer_capacity=1000
    )
    result = peer.run_brax_sac(config, segments=1, num_eval_envs=1)
    assert "device_put_replicated" not in vars(jax) or _reference() is None
    assert result["env_steps"] >= config.total_steps and result["prefill_env_steps"] == 64
    assert np.isfinite(result["clean_success_rate"]) and 0.0 <= result["clean_success_rate"] <= 1.0
    assert result["evaluation"]["tasks"] == 100 and np.isfinite(result["eval_return"])
    # the adapter gives the evaluator brax's deterministic action (to the atanh clip)
    obs = jax.vmap(LimoEnv(dynamics="kinematic", fixed_duration=0.05).reset)(
        jax.random.split(jax.random.PRNGKey(1), 8)
    ).obs
    brax_action, _ = result["make_policy"](result["params"], deterministic=True)(obs, jax.random.PRNGKey(0))
    mean, _ = peer.PolicyActor(result["make_policy"]).apply(result["params"], obs)
    np.testing.assert_allclose(np.asarray(deterministic_action(mean)), np.asarray(brax_action), atol=2e-6)
