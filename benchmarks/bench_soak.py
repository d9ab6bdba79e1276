"""Env soak: many envs stepped for many steps with random, extreme and NaN actions, for each
dynamics model: no NaN or inf may appear in observations, rewards, metrics or the state.

    python -m benchmarks --only soak        # 10,000 steps of 1,024 envs per model (--quick: fewer)

Each step's actions are drawn per env from a mixture: uniform in [-1, 1] (a learner's range), huge
values (+-1e6 and +-inf, clipped by the env), and NaN (read as 0, see the README's action rules).
The counts of non-finite numbers are summed inside the compiled scan, so nothing is copied to the
host until the end.
"""

import time

import jax
import jax.numpy as jnp

from envs.limo import LimoEnv

EXTREMES = jnp.asarray([1e6, -1e6, jnp.inf, -jnp.inf, jnp.nan], jnp.float32)


def wild_actions(key, shape):
    """Uniform in [-1, 1] for half the entries, the rest drawn from EXTREMES (NaN among them)."""
    k_uniform, k_pick, k_which = jax.random.split(key, 3)
    uniform = jax.random.uniform(k_uniform, shape, minval=-1.0, maxval=1.0)
    wild = EXTREMES[jax.random.randint(k_which, shape, 0, EXTREMES.size)]
    return jnp.where(jax.random.uniform(k_pick, shape) < 0.5, uniform, wild)


def nonfinite(tree) -> jnp.ndarray:
    """How many float entries of `tree` are NaN or inf."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return sum(jnp.sum(~jnp.isfinite(x)) for x in leaves)


def soak(dynamics: str, num_envs: int, steps: int, chunk: int = 500) -> dict:
    env = LimoEnv(dynamics=dynamics)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))

    @jax.jit
    def run(state, key):
        def one(carry, k):
            s, bad = carry
            s = jax.vmap(env.step)(s, wild_actions(k, (num_envs, env.action_size)))
            checked = (s.obs, s.reward, s.done, s.metrics, s.pipeline_state)
            return (s, bad + nonfinite(checked)), None

        (state, bad), _ = jax.lax.scan(one, (state, jnp.zeros((), jnp.int32)), jax.random.split(key, chunk))
        return state, bad

    state, _ = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))  # compile (not counted)
    bad, done, t0 = 0, 0, time.perf_counter()
    key = jax.random.PRNGKey(2)
    while done < steps:
        key, k = jax.random.split(key)
        state, count = run(state, k)
        bad += int(count)
        done += chunk
    seconds = time.perf_counter() - t0
    return {"envs": num_envs, "steps": done, "env_steps": done * num_envs, "nonfinite_values": bad,
            "seconds": round(seconds, 1), "env_steps_per_s": round(done * num_envs / seconds)}  # fmt: skip


def bench_soak(quick: bool = False) -> dict:
    num_envs, steps = (256, 1000) if quick else (1024, 10_000)
    return {f"soak, {name} dynamics": soak(name, num_envs, steps) for name in ("kinematic", "mlp", "transformer")}
