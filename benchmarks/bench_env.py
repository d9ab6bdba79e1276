"""Kinematic LimoEnv throughput over num_envs, the cost of one ray-segment test, and both as
ratios to the matmul roofline measured beside them.

Every timed call is followed by one roofline sample, so a figure and its baseline share the
machine's load at that moment (this project's CPUs are shared): ratios are medians of those
per-pair ratios. The env batch runs on one host device (jit) and split over two (`shard_map`),
the two alternating call by call for the same reason; XLA CPU runs one device's fusions on about
one core, so the second device is how a step uses the second core. The benchmark runs in a
subprocess started with `XLA_FLAGS=--xla_force_host_platform_device_count=2`.

    python -m benchmarks.bench_env [--quick]          # this benchmark alone, as JSON
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from benchmarks.roofline import Roofline
from envs.limo import LimoEnv, geometry, map_data
from envs.limo.arena import write_arena
from envs.limo.env import NUM_RAYS
from envs.limo.map_generator import generate_arenas

ENV_COUNTS = (1, 256, 4096, 16384)
QUICK_ENV_COUNTS = (256, 4096)
TARGET_CALL_SECONDS = 0.2  # steps per jitted call are chosen so a call lasts about this long
PAIR_ENVS = 4096
MAP_SET_ENVS = 4096
MAP_SET_SIZE = 20  # the paper's map and generated ones
DEVICES = 2  # host devices for the sharded rows (this machine has 2 cores)


def _steps_per_call(num_envs: int, guess_rate: float = 1e6) -> int:
    return int(np.clip(TARGET_CALL_SECONDS * guess_rate / num_envs, 10, 2000))


def _rollout(env, num_envs: int, devices: int):
    """(jitted fn(state, actions) -> state, state, actions) for `steps` steps of vmap(env.step)."""

    steps = _steps_per_call(num_envs)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    # Precomputed uniform actions: drawing them inside the loop would time the RNG too.
    actions = jax.random.uniform(jax.random.key(1), (steps, num_envs, env.action_size), minval=-1, maxval=1)

    def run(state, actions):
        return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), state, actions)[0]

    if devices == 1:
        return jax.jit(run), state, actions, steps
    mesh = Mesh(np.array(jax.devices()[:devices]), ("envs",))
    sharded = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=(P("envs"), P(None, "envs")), out_specs=P("envs")))
    state = jax.device_put(state, NamedSharding(mesh, P("envs")))
    actions = jax.device_put(actions, NamedSharding(mesh, P(None, "envs")))
    return sharded, state, actions, steps


def _xla_flops_per_step(env, num_envs: int) -> float:
    """FLOPs XLA counts in one compiled vmap(env.step), per env."""
    state = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.key(0), num_envs))
    actions = jax.ShapeDtypeStruct((num_envs, env.action_size), jnp.float32)
    cost = jax.jit(jax.vmap(env.step)).lower(state, actions).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", float("nan"))) / num_envs


def _paired(timed, roofline: Roofline, repeats: int):
    """Alternate `timed()` (seconds) with roofline samples; (median seconds, median GFLOP/s, pairs)."""
    pairs = roofline.paired(timed, repeats)
    seconds, gflops = np.array(pairs).T
    return float(np.median(seconds)), float(np.median(gflops)), pairs


def _interleaved(rollouts: dict, repeats: int, roofline: Roofline) -> dict:
    """{name: (steps per call, seconds (repeats,), roofline GFLOP/s (repeats,))} of each rollout
    (fn, state, actions, steps), compiled and warmed, then called in turn, each call followed by a
    roofline sample, so all of them are compared under the same load. The first round is a
    second warm-up, not recorded."""
    runs = {
        name: [fn, jax.block_until_ready(fn(state, actions)), actions, steps, []]
        for name, (fn, state, actions, steps) in rollouts.items()
    }
    for _ in range(repeats + 1):
        for run in runs.values():
            fn, state, actions, steps, pairs = run
            start = time.perf_counter()
            run[1] = jax.block_until_ready(fn(state, actions))
            pairs.append((time.perf_counter() - start, roofline.sample()))
    return {name: (run[3], *np.array(run[4][1:]).T) for name, run in runs.items()}


def env_rows(env_counts, repeats: int, device_counts=(1, 2), roofline: Roofline = None) -> dict:
    """Steps/s for every (num_envs, devices), the device counts interleaved call by call (and each
    call paired with a roofline sample), so they are compared under the same load."""

    env = LimoEnv(dynamics="kinematic")
    roofline = roofline or Roofline()
    flops = _xla_flops_per_step(env, 4096)
    device_counts = [d for d in device_counts if d <= len(jax.devices())]
    rows = {}
    for n in env_counts:
        timed = _interleaved({d: _rollout(env, n, d) for d in device_counts if n % d == 0}, repeats, roofline)
        for d, (steps, seconds, gflops) in timed.items():
            rate = n * steps / np.median(seconds)
            label = f"{d} device{'s' if d > 1 else ''}" + (" (shard_map)" if d > 1 else "")
            rows[f"kinematic, {n} envs, {label}"] = {
                "series": f"kinematic, {label}",
                "num_envs": n,
                "steps_per_s": round(rate, 1),
                "best_steps_per_s": round(n * steps / seconds.min(), 1),
                "roofline_gflops": round(float(np.median(gflops)), 1),
                "steps_per_s_per_roofline_gflops": round(float(np.median(n * steps / seconds / gflops)), 1),
                "roofline_fraction": round(rate * flops / 1e9 / float(np.median(gflops)), 4),
                "steps_per_call": steps,
                "repeats": repeats,
            }
    return rows


def pair_row(repeats: int, roofline: Roofline) -> dict:
    """One lidar pass (20 rays x 28 segments) over PAIR_ENVS envs: ns per ray-segment pair."""

    segments = geometry.SegmentSet.from_segments(map_data.ALL_SEGMENTS)
    pairs_per_env = NUM_RAYS * len(map_data.ALL_SEGMENTS)
    origins = jax.random.uniform(jax.random.key(2), (PAIR_ENVS, 2), minval=-1.3, maxval=1.3)
    headings = jax.random.uniform(jax.random.key(3), (PAIR_ENVS,), minval=-np.pi, maxval=np.pi)
    lidar = jax.jit(
        jax.vmap(lambda o, h: geometry.lidar_distances(o, geometry.ray_directions(h, NUM_RAYS), segments, 4.0))
    )
    calls = 20  # one call is ~2 ms: time a batch of them

    def timed():
        start = time.perf_counter()
        for _ in range(calls):
            out = lidar(origins, headings)
        jax.block_until_ready(out)
        return (time.perf_counter() - start) / calls

    jax.block_until_ready(lidar(origins, headings))
    seconds, gflops, pairs = _paired(timed, roofline, repeats)
    ns = seconds / (PAIR_ENVS * pairs_per_env) * 1e9
    return {
        f"ray-segment pair ({PAIR_ENVS} envs x {NUM_RAYS} rays x {len(map_data.ALL_SEGMENTS)} segments)": {
            "ns_per_pair": round(ns, 3),
            "lidar_passes_per_s": round(PAIR_ENVS / seconds, 1),
            "roofline_gflops": round(gflops, 1),
            # matmul FLOPs the machine does in the time of one pair test: lower is better
            "roofline_flops_per_pair": round(
                float(np.median([s / (PAIR_ENVS * pairs_per_env) * g * 1e9 for s, g in pairs])), 1
            ),
            "repeats": repeats,
        }
    }


def map_set_rows(repeats: int, roofline: Roofline, num_envs: int = MAP_SET_ENVS, size: int = MAP_SET_SIZE) -> dict:
    """Steps/s of the kinematic env on the paper's map against the same env drawing each episode's
    map from `size` arenas (padded lines, stacked arrays), `num_envs` envs on one device,
    the two alternating call by call, each call paired with a roofline sample."""
    with tempfile.TemporaryDirectory() as folder:
        for arena in generate_arenas(size - 1, seed=1000):
            write_arena(Path(folder) / f"{arena.name}.json", arena)
        envs = {
            "one map": LimoEnv(dynamics="kinematic"),
            f"{size} maps": LimoEnv(dynamics="kinematic", maps=("paper", folder)),
        }
        rollouts = {name: _rollout(env, num_envs, 1) for name, env in envs.items()}
    timed = _interleaved(rollouts, repeats, roofline)
    rates = {name: num_envs * steps / np.median(seconds) for name, (steps, seconds, _) in timed.items()}
    rows = {}
    for name, (steps, seconds, gflops) in timed.items():
        rows[f"kinematic, {num_envs} envs, {name}"] = {
            "steps_per_s": round(rates[name], 1),
            "steps_per_s_per_roofline_gflops": round(float(np.median(num_envs * steps / seconds / gflops)), 1),
            "vs_one_map": round(rates[name] / rates["one map"], 3),
            "repeats": repeats,
        }
    return rows


def _measure(env_counts, repeats: int) -> dict:
    roofline = Roofline()
    rows = {f"matmul roofline ({roofline.n}^2 float32, start)": {"gflops": round(roofline.gflops(repeats), 1)}}
    rows.update(pair_row(repeats, roofline))
    rows.update(env_rows(env_counts, repeats, (1, DEVICES), roofline))
    rows.update(map_set_rows(repeats, roofline))
    rows[f"matmul roofline ({roofline.n}^2 float32, end)"] = {"gflops": round(roofline.gflops(repeats), 1)}
    return rows


def bench_env(quick: bool = False, env_counts=None, repeats: int = None) -> dict:
    """Rows: the roofline, the ray-segment pair cost, and env steps/s per (num_envs, devices).

    Each row carries the median roofline GFLOP/s sampled beside it, the throughput per roofline
    GFLOP/s, and `roofline_fraction` = steps/s x (XLA-counted FLOPs per env step) / roofline. Runs
    in a subprocess with DEVICES host devices unless this process already has them (JAX fixes
    the device count when it starts)."""
    env_counts = tuple(env_counts or (QUICK_ENV_COUNTS if quick else ENV_COUNTS))
    repeats = repeats or (3 if quick else 7)
    if len(jax.devices()) >= DEVICES:
        return _measure(env_counts, repeats)
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={DEVICES}").strip()
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.bench_env",
        "--repeats",
        str(repeats),
        "--counts",
        ",".join(str(n) for n in env_counts),
    ]
    done = subprocess.run(
        cmd, env=env, capture_output=True, text=True, check=False, cwd=Path(__file__).resolve().parents[1]
    )
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--counts", default=None, help="comma-separated num_envs")
    args = parser.parse_args(argv)
    counts = tuple(int(c) for c in args.counts.split(",")) if args.counts else None
    print(json.dumps(bench_env(args.quick, counts, args.repeats), indent=2))


if __name__ == "__main__":
    main()
