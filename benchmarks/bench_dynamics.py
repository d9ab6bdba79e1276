"""Env steps per second with the learned dynamics models, against this machine's matmul roofline.

`bench_dynamics()` returns a dict (see its docstring); `benchmarks/__main__.py` calls it. The
roofline is the float32 matmul throughput measured in the same run; the Transformer's share of it is
steps/s x `forward_flops()` (the FLOPs the model really does: 25.5 MFLOP per window with the
last-query trick), so env work beside the model (lidar, rewards) counts against it. Each timed call
of the Transformer env is followed by one roofline sample and the share is the median of the
per-pair ratios (as in bench_env.py): this machine's matmul rate drifts by up to 2x over a minute,
so one roofline taken at the start gave shares from 0.59 to 0.72 for the same program.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.roofline import Roofline
from envs.limo import LimoEnv, dynamics_models
from envs.limo.mlp_dynamics import DynamicsMLP, MLPDynamics
from envs.limo.transformer import TransformerDynamics, forward_flops

ENV_COUNTS = (256, 1024, 4096)


def _timed(fn, *args, min_seconds: float):
    """Best seconds per call over repeats that together last at least `min_seconds` (after warm-up)."""
    jax.block_until_ready(fn(*args))
    best, spent = float("inf"), 0.0
    while spent < min_seconds or best == float("inf"):
        dt = _call_seconds(fn, *args)
        best, spent = min(best, dt), spent + dt
    return best


def _call_seconds(fn, *args) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - start


def env_steps_per_second(
    dynamics, num_envs: int, steps: int = 4, min_seconds: float = 2.0, roofline: Roofline | None = None
):
    """vmap(env.step) over `num_envs`, `steps` steps per jitted call (lax.scan), random actions.
    -> best steps/s; with `roofline`, (median steps/s, [(steps/s, roofline GFLOP/s) per call])."""

    env = LimoEnv(dynamics=dynamics)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, key):
        def body(s, k):
            return step(s, jax.random.uniform(k, (num_envs, env.action_size), minval=-1, maxval=1)), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    if roofline is None:
        return num_envs * steps / _timed(run, state, jax.random.key(1), min_seconds=min_seconds)
    key = jax.random.key(1)
    jax.block_until_ready(run(state, key))  # compile and warm up
    pairs = [
        (num_envs * steps / dt, g)
        for dt, g in roofline.paired(lambda: _call_seconds(run, state, key), repeats=3, min_seconds=min_seconds)
    ]
    return float(np.median([rate for rate, _ in pairs])), pairs


def _variables(kind: str):
    path = dynamics_models.BUNDLED_TRANSFORMER if kind == "transformer" else dynamics_models.BUNDLED_MLP
    if path.exists():
        return dynamics_models.load_variables(path)
    # Speed does not depend on the weights: random ones when the asset is not built.
    if kind == "transformer":
        from envs.limo.transformer import init_variables

        return init_variables(jax.random.key(0))

    return DynamicsMLP().init(jax.random.key(0), jnp.zeros((1, 10, 7)), jnp.ones((1, 10), bool))


def bench_dynamics(env_counts=ENV_COUNTS, chunk_sizes=(None, 128, 256), min_seconds: float = 2.0) -> dict:
    """Returns {
      "matmul_gflops": median float32 matmul roofline sample of the run,
      "transformer_mflop_per_step": analytic FLOPs per env step (last-query model),
      "transformer": {num_envs: {"chunk_<c>"|"one_call": steps/s, ...}},
      "transformer_best": {num_envs: {"steps_per_s", "variant", "roofline_fraction"}}: the variant
          with the highest median share of the roofline (each call paired with a sample),
      "mlp": {num_envs: steps/s}, "kinematic": {num_envs: steps/s},
    }; chunk None is the whole batch as one call."""

    sampler = Roofline()
    flops = forward_flops()
    samples = []  # every roofline sample of the run
    t_vars, m_vars = _variables("transformer"), _variables("mlp")
    report = {
        "matmul_gflops": None,
        "transformer_mflop_per_step": round(flops / 1e6, 2),
        "transformer": {},
        "transformer_best": {},
        "mlp": {},
        "kinematic": {},
    }
    for n in env_counts:
        runs, fractions = {}, {}
        for chunk in chunk_sizes:
            if chunk is not None and chunk >= n:
                continue  # the same as one call
            model = TransformerDynamics(t_vars, chunk_size=chunk or n)
            name = f"chunk_{chunk}" if chunk else "one_call"
            runs[name], pairs = env_steps_per_second(model, n, min_seconds=min_seconds, roofline=sampler)
            fractions[name] = float(np.median([rate * flops / 1e9 / g for rate, g in pairs]))
            samples += [g for _, g in pairs]
        best = max(fractions, key=fractions.get)
        report["transformer"][n] = {k: round(v, 1) for k, v in runs.items()}
        report["transformer_best"][n] = {
            "steps_per_s": round(runs[best], 1),
            "variant": best,
            "roofline_fraction": round(fractions[best], 3),
        }
        report["mlp"][n] = round(env_steps_per_second(MLPDynamics(m_vars), n, steps=16, min_seconds=min_seconds), 1)
        report["kinematic"][n] = round(env_steps_per_second("kinematic", n, steps=16, min_seconds=min_seconds), 1)
    report["matmul_gflops"] = round(float(np.median(samples)), 1)  # the median sample, for the per-GFLOP columns
    return report


if __name__ == "__main__":
    import json

    print(json.dumps(bench_dynamics(), indent=2))
