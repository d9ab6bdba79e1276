"""A K-value psi sweep as one vmapped program against K sequential single runs of the same budget.

`bench_sweep(quick)` returns a dict (see its docstring); `benchmarks/__main__.py` calls it. Both sides
train the same K (psi, seed) runs for the same number of iterations (warmup plus whole chunks, as
the host loops do, without evaluation or logging), measured in the same process and interleaved,
best of `repeats`. The sequential side compiles the single-run program once and reuses it for all K
runs (psi is traced), the best case for it; separate `python -m train` processes would compile K
times, which the compile-inclusive numbers show.
"""

import time
from functools import partial

import jax
import jax.numpy as jnp

from vtsrl.config import Config, HParams
from vtsrl.learner import make_learner
from vtsrl.sweep import Sweep, programs, run_configs, stack, static_config

PSIS = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)


def _config(quick: bool, accelerator: bool) -> Config:
    if accelerator:  # the default networks and batch; many envs
        return Config(
            dynamics="kinematic",
            num_envs=256,
            chunk_iterations=100,
            total_steps=256 * (100 + (2 if quick else 10) * 100),
        )
    if quick:  # small networks: per-op overhead, which vmapping shares out, weighs most
        return Config(
            dynamics="kinematic",
            num_envs=8,
            hidden_sizes=(64, 64),
            batch_size=64,
            updates_per_iteration=1,
            buffer_capacity=20_000,
            random_steps=64,
            chunk_iterations=50,
            total_steps=8 * (8 + 8 * 50),
        )
    # the default networks, batch and G: compute-bound on the CPU
    return Config(
        dynamics="kinematic",
        num_envs=16,
        buffer_capacity=50_000,
        random_steps=256,
        chunk_iterations=50,
        total_steps=16 * (16 + 4 * 50),
    )


def _timed(fn) -> float:
    t = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t


def bench_sweep(quick: bool = True, k: int | None = None, repeats: int | None = None) -> dict:
    """Returns {
      "device", "k", "env_steps_per_run", "config": the static fields that set the work,
      "sweep_seconds", "sequential_seconds": best wall-clock of training all K runs (compiled),
      "ratio": sweep_seconds / sequential_seconds (<= 1: vmapping loses nothing),
      "sweep_first_seconds", "sequential_first_seconds": the first call, compilation included,
      "ratio_with_compile_per_run": sweep_first / (K x sequential_first), K processes each compiling,
      "sweep_env_steps_per_second", "sequential_env_steps_per_second": over all K runs,
    }; K = 4 on the CPU, 8 on an accelerator."""
    device = jax.devices()[0]
    accelerator = device.platform != "cpu"
    k = k or (8 if accelerator else 4)
    repeats = repeats or (5 if quick else 3)
    config = _config(quick, accelerator)
    configs = run_configs(config, Sweep("psi", PSIS[:k], (0,)))
    hps = [HParams.from_config(c) for c in configs]
    keys = [jax.random.PRNGKey(c.seed) for c in configs]

    # the vmapped programs the sweep uses, and the single-run programs of the trainer
    progs = programs(static_config(config))
    learner = make_learner(config, env=progs.learner.env)
    chunks = (learner.total_iterations - learner.warmup_iterations) // config.chunk_iterations
    stacked_hps, stacked_keys = stack(hps), jnp.stack(keys)
    init = jax.jit(learner.init)
    warmup = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))
    chunk = jax.jit(partial(learner.run_chunk, learn=True))

    def sweep():
        state, _ = progs.warmup(progs.init(stacked_keys, stacked_hps), stacked_hps)
        for _ in range(chunks):
            state, _ = progs.chunk(state, stacked_hps)
        return state

    def single(key, hp):
        state, _ = warmup(init(key, hp), hp)
        for _ in range(chunks):
            state, _ = chunk(state, hp)
        return jax.block_until_ready(state)  # one run after another, as separate runs are

    def sequential():
        return [single(key, hp) for key, hp in zip(keys, hps)]

    # first calls: compilation and one sweep / one single run
    sweep_first, sequential_first = _timed(sweep), _timed(lambda: single(keys[0], hps[0]))
    sweep_best = sequential_best = float("inf")
    for _ in range(repeats):  # interleaved, so load from other processes hits both sides alike
        sweep_best = min(sweep_best, _timed(sweep))
        sequential_best = min(sequential_best, _timed(sequential))
    steps = learner.total_iterations * config.num_envs
    return {
        "device": f"{device.platform}: {device.device_kind}",
        "k": k,
        "env_steps_per_run": steps,
        "config": {
            f: getattr(config, f)
            for f in (
                "num_envs",
                "hidden_sizes",
                "batch_size",
                "updates_per_iteration",
                "buffer_capacity",
                "chunk_iterations",
                "dynamics",
            )
        },
        "sweep_seconds": sweep_best,
        "sequential_seconds": sequential_best,
        "ratio": sweep_best / sequential_best,
        "sweep_first_seconds": sweep_first,
        "sequential_first_seconds": sequential_first,
        "ratio_with_compile_per_run": sweep_first / (k * sequential_first),
        "sweep_env_steps_per_second": k * steps / sweep_best,
        "sequential_env_steps_per_second": k * steps / sequential_best,
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(bench_sweep(quick="--full" not in sys.argv), indent=2))
