"""Env steps per second with the learned dynamics models, against this machine's matmul roofline.

`bench_dynamics()` returns a dict (see its docstring); `benchmarks/__main__.py` calls it. The
roofline is the float32 matmul throughput measured in the same run; the Transformer's share of it is
steps/s x `forward_flops()` (the FLOPs the model really does: 25.5 MFLOP per window with the
last-query trick), so env work beside the model (lidar, rewards) counts against it.
"""

import time

import jax
import jax.numpy as jnp

ENV_COUNTS = (256, 1024, 4096)


def _timed(fn, *args, min_seconds: float):
    """Best seconds per call over repeats that together last at least `min_seconds` (after warm-up)."""
    jax.block_until_ready(fn(*args))
    best, spent = float("inf"), 0.0
    while spent < min_seconds or best == float("inf"):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        dt = time.perf_counter() - t
        best, spent = min(best, dt), spent + dt
    return best


def matmul_gflops(n: int = 2048, min_seconds: float = 2.0) -> float:
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(lambda a, b: a @ b)
    return 2 * n ** 3 / _timed(f, a, b, min_seconds=min_seconds) / 1e9


def env_steps_per_second(dynamics, num_envs: int, steps: int = 4, min_seconds: float = 2.0) -> float:
    """vmap(env.step) over `num_envs`, `steps` steps per jitted call (lax.scan), random actions."""
    from envs.limo import LimoEnv

    env = LimoEnv(dynamics=dynamics)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, key):
        def body(s, k):
            return step(s, jax.random.uniform(k, (num_envs, env.action_size), minval=-1, maxval=1)), None
        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    return num_envs * steps / _timed(run, state, jax.random.key(1), min_seconds=min_seconds)


def _variables(kind: str):
    from envs.limo import dynamics_models

    path = dynamics_models.BUNDLED_TRANSFORMER if kind == "transformer" else dynamics_models.BUNDLED_MLP
    if path.exists():
        return dynamics_models.load_variables(path)
    # Speed does not depend on the weights: random ones when the asset is not built.
    if kind == "transformer":
        from envs.limo.transformer import init_variables

        return init_variables(jax.random.key(0))
    from envs.limo.mlp_dynamics import DynamicsMLP

    return DynamicsMLP().init(jax.random.key(0), jnp.zeros((1, 10, 7)), jnp.ones((1, 10), bool))


def bench_dynamics(env_counts=ENV_COUNTS, chunk_sizes=(None, 128, 256), min_seconds: float = 2.0) -> dict:
    """Returns {
      "matmul_gflops": measured float32 matmul roofline,
      "transformer_mflop_per_step": analytic FLOPs per env step (last-query model),
      "transformer": {num_envs: {"chunk_<c>"|"one_call": steps/s, ...}},
      "transformer_best": {num_envs: {"steps_per_s", "chunk", "roofline_fraction"}},
      "mlp": {num_envs: steps/s}, "kinematic": {num_envs: steps/s},
    }; chunk None is the whole batch as one call."""
    from envs.limo.mlp_dynamics import MLPDynamics
    from envs.limo.transformer import TransformerDynamics, forward_flops

    roofline = matmul_gflops(min_seconds=min_seconds)
    flops = forward_flops()
    t_vars, m_vars = _variables("transformer"), _variables("mlp")
    report = {"matmul_gflops": round(roofline, 1), "transformer_mflop_per_step": round(flops / 1e6, 2),
              "transformer": {}, "transformer_best": {}, "mlp": {}, "kinematic": {}}
    for n in env_counts:
        runs = {}
        for chunk in chunk_sizes:
            if chunk is not None and chunk >= n:
                continue  # the same as one call
            model = TransformerDynamics(t_vars, chunk_size=chunk or n)
            runs[f"chunk_{chunk}" if chunk else "one_call"] = env_steps_per_second(model, n, min_seconds=min_seconds)
        best = max(runs, key=runs.get)
        report["transformer"][n] = {k: round(v, 1) for k, v in runs.items()}
        report["transformer_best"][n] = {"steps_per_s": round(runs[best], 1), "variant": best,
                                         "roofline_fraction": round(runs[best] * flops / 1e9 / roofline, 3)}
        report["mlp"][n] = round(env_steps_per_second(MLPDynamics(m_vars), n, steps=16,
                                                      min_seconds=min_seconds), 1)
        report["kinematic"][n] = round(env_steps_per_second("kinematic", n, steps=16, min_seconds=min_seconds), 1)
    return report


if __name__ == "__main__":
    import json

    print(json.dumps(bench_dynamics(), indent=2))
