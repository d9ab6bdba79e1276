"""Learner throughput: gradient updates/s of the paper-sized SAC update, and end-to-end training
env steps/s (stepping, replay, G updates, scheduler) with the default config, each beside the
same run's matmul rate.

    python -m benchmarks --only learner
"""

import dataclasses
import statistics
import time
from functools import partial

import jax

from benchmarks.roofline import Roofline
from vtsrl.config import Config, HParams
from vtsrl.learner import make_learner


def _chunk_seconds(config: Config, iterations: int, repeats: int) -> float:
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True, iterations=iterations))
    state, _ = chunk(state, hp)  # compile and warm up
    jax.block_until_ready(state)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, _ = chunk(state, hp)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_learner(quick: bool = False) -> dict:
    roofline = Roofline()
    iterations, repeats = (10, 3) if quick else (25, 5)
    base = Config()
    rows = {}
    for label, dynamics in (("kinematic", "kinematic"), ("bundled Transformer", "default")):
        config = dataclasses.replace(base, dynamics=dynamics)
        seconds = _chunk_seconds(config, iterations, repeats)
        gflops = roofline.gflops(3)
        rows[f"default config ({config.num_envs} envs, G={config.updates_per_iteration}), {label}"] = {
            "updates_per_s": iterations * config.updates_per_iteration / seconds,
            "env_steps_per_s": iterations * config.num_envs / seconds,
            "roofline_gflops": gflops, "iterations": iterations, "repeats": repeats}
    # the update alone: one env per iteration and many updates make stepping negligible
    config = dataclasses.replace(base, dynamics="kinematic", num_envs=1, updates_per_iteration=16,
                                 random_steps=256, buffer_capacity=10_000)
    seconds = _chunk_seconds(config, max(2, iterations // 4), repeats)
    rows["SAC update alone (256x3 nets, batch 256)"] = {
        "updates_per_s": max(2, iterations // 4) * 16 / seconds, "roofline_gflops": roofline.gflops(3),
        "iterations": max(2, iterations // 4), "repeats": repeats}
    return rows
