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
from vtsrl.config import Config, HParams, preset_config
from vtsrl.learner import jit_chunk, make_learner


def _timed_chunk(config: Config, iterations: int):
    """A compiled, warmed-up chunk of `iterations` learning iterations: -> timed() -> seconds of one more."""
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jit_chunk(learner, iterations=iterations)
    holder = [jax.block_until_ready(chunk(state, hp)[0])]  # compile and warm up

    def timed():
        start = time.perf_counter()
        holder[0] = jax.block_until_ready(chunk(holder[0], hp)[0])
        return time.perf_counter() - start

    return timed


def _median_seconds_in_turn(configs: dict, iterations: int, repeats: int) -> dict:
    """{name: median seconds of one chunk} of each config, the configs timed one after another in
    every repeat, so all of them see the same machine."""
    timers = {name: _timed_chunk(config, iterations) for name, config in configs.items()}
    seconds = {name: [] for name in timers}
    for _ in range(repeats):
        for name, timed in timers.items():
            seconds[name].append(timed())
    return {name: statistics.median(t) for name, t in seconds.items()}


def _chunk_seconds(config: Config, iterations: int, repeats: int) -> float:
    timed = _timed_chunk(config, iterations)
    return statistics.median(timed() for _ in range(repeats))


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
            "roofline_gflops": gflops,
            "iterations": iterations,
            "repeats": repeats,
        }
    # What the clean-success default adds (demonstration rows in every batch, the arc check, LayerNorm
    # critics) against the previous default, --preset shortcut, all timed in turn so that every
    # program sees the same machine. Two compiled programs differ in speed by up to 10 % on their
    # own, so each config is compiled `replicates` times (seeds 0, 1, ...): the ratio is of the
    # medians over all replicates, beside the lowest and highest ratio of one seed's pair.
    replicates = 1 if quick else 3
    for label, dynamics in (("kinematic", "kinematic"), ("bundled Transformer", "default")):
        configs = {
            (name, seed): preset_config(name, dynamics=dynamics, seed=seed)
            for seed in range(replicates)
            for name in ("default", "shortcut")
        }
        median = _median_seconds_in_turn(configs, iterations, repeats)
        pooled = {
            name: statistics.median(median[(name, s)] for s in range(replicates)) for name in ("default", "shortcut")
        }
        pairs = [median[("shortcut", s)] / median[("default", s)] for s in range(replicates)]
        rows[f"default vs --preset shortcut, {label}"] = {
            "updates_per_s": iterations * base.updates_per_iteration / pooled["default"],
            "shortcut_updates_per_s": iterations * base.updates_per_iteration / pooled["shortcut"],
            "default_over_shortcut": pooled["shortcut"] / pooled["default"],
            "lowest_pair_ratio": min(pairs),
            "highest_pair_ratio": max(pairs),
            "replicates": replicates,
            "roofline_gflops": roofline.gflops(3),
            "iterations": iterations,
            "repeats": repeats,
        }
    # Each addition taken back alone (bundled Transformer, the default env): where the cost above lies.
    # All timed in turn, as the pair above.
    additions = {
        "default": {},
        "without demonstration rows": dict(demo_fraction=0.0),
        "without LayerNorm critics": dict(critic_layer_norm=False),
        "chord only (no arc check)": dict(line_check="chord"),
        "line crossing continues the episode": dict(line_crossing="continue"),
    }
    median = _median_seconds_in_turn(
        {name: dataclasses.replace(base, **fields) for name, fields in additions.items()}, iterations, repeats
    )
    for name in additions:
        rows[f"default, {name}"] = {
            "updates_per_s": iterations * base.updates_per_iteration / median[name],
            "over_default": median["default"] / median[name],
            "roofline_gflops": roofline.gflops(3),
            "iterations": iterations,
            "repeats": repeats,
        }
    # the update alone: one env per iteration and many updates make stepping negligible
    config = dataclasses.replace(
        base, dynamics="kinematic", num_envs=1, updates_per_iteration=16, random_steps=256, buffer_capacity=10_000
    )
    seconds = _chunk_seconds(config, max(2, iterations // 4), repeats)
    nets = "x".join(str(h) for h in config.hidden_sizes)
    rows[f"SAC update in training, stepping negligible ({nets} nets, batch {config.batch_size})"] = {
        "updates_per_s": max(2, iterations // 4) * 16 / seconds,
        "roofline_gflops": roofline.gflops(3),
        "iterations": max(2, iterations // 4),
        "repeats": repeats,
    }
    return rows
