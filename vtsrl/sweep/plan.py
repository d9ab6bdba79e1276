"""How a sweep's runs are grouped to fit memory: the compiled programs (init, warmup, chunk and
evaluation, vmapped over a group of runs and cached per static config), the bytes a run's carry
holds, the memory available, and the group size, first guessed at CARRIES_ALIVE carries per run and
then checked against the compiled programs' own memory analysis."""

import dataclasses
import functools
import math
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from vtsrl.config import SWEEPABLE, Config, HParams
from vtsrl.evaluation import make_evaluator
from vtsrl.learner import Learner, make_learner
from vtsrl.sweep.spec import Sweep, run_configs

# The first guess at a run's memory while a chunk runs, in carries: the chunk is donated its input,
# so the output reuses it; the second carry's worth stands for the temporaries. The plan is then
# checked (and resized) against the compiled programs' own memory analysis (`fit_group_size`).
CARRIES_ALIVE = 2
# Fields that change neither the compiled program nor the carry's shapes (as in Config.static_hash).
_RUN_LENGTH_FIELDS = ("total_steps", "eval_every_chunks", "checkpoint_every_chunks")


def stack(trees: list):
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


class Programs(NamedTuple):
    learner: Learner
    init: Callable  # (keys (G, 2), hps (G,)) -> stacked TrainState
    warmup: Callable  # (state, hps) -> (state, metrics); uniform random actions
    chunk: Callable  # (state, hps) -> (state, metrics (G,) each)
    evaluate: Callable  # stacked actor params -> per-task arrays (G, tasks)
    peak_bytes: dict  # {group size: the compiled programs' peak memory}, filled as sweeps plan


def static_config(config: Config) -> Config:
    """config with the traced and run-length fields set to their defaults: the programs' cache key."""
    defaults = Config()
    return dataclasses.replace(
        config, seed=defaults.seed, **{f: getattr(defaults, f) for f in SWEEPABLE + _RUN_LENGTH_FIELDS}
    )


@functools.lru_cache(maxsize=4)
def programs(static: Config) -> Programs:
    """The jitted, vmapped programs of one static config; cached so that later sweeps reuse them."""
    learner = make_learner(static)
    evaluator = make_evaluator(learner.env, learner.sac.actor, static.eval_seed, static.eval_tasks)
    return Programs(
        learner=learner,
        init=jax.jit(jax.vmap(learner.init)),
        warmup=jax.jit(
            jax.vmap(functools.partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations)),
            donate_argnums=0,
        ),
        # donated, as in a single run: the stacked replay buffers are updated in place
        chunk=jax.jit(jax.vmap(functools.partial(learner.run_chunk, learn=True)), donate_argnums=0),
        # one run after another, not vmapped: each run's loop stops when its own tasks have ended
        # (vmapped, every run steps until the slowest task of any run ends), and each run is
        # evaluated by the single run's program, so its figures are the single run's to the bit
        evaluate=jax.jit(lambda actor_params: jax.lax.map(evaluator, actor_params)),
        peak_bytes={},
    )


def _tree_bytes(tree) -> int:
    return sum(int(np.prod(leaf.shape)) * leaf.dtype.itemsize for leaf in jax.tree.leaves(tree))


def carry_bytes(learner: Learner, config: Config) -> tuple:
    """(bytes of one run's carry, of which the replay buffer), from abstract shapes: nothing allocated."""
    abstract = jax.eval_shape(learner.init, jax.random.PRNGKey(0), HParams.from_config(config))
    return _tree_bytes(abstract), _tree_bytes(abstract.replay)


def _host_available() -> int:
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    raise RuntimeError("cannot tell the available host memory (no psutil, no MemAvailable in /proc/meminfo)")


def available_memory(device=None) -> tuple:
    """(bytes free on the device, what was measured): accelerator memory, or host RAM on the CPU."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), f"free on {device.device_kind}"
    return _host_available(), "host RAM available"


def plan_groups(num_runs: int, bytes_per_run: int, budget: int, carries: float = CARRIES_ALIVE) -> tuple:
    """(groups, group size): the fewest sequential groups whose runs, `carries` times `bytes_per_run`
    each, fit the budget, sizes balanced."""
    needed = int(math.ceil(carries * bytes_per_run))
    fits = budget // needed
    if fits < 1:
        raise MemoryError(
            f"one run needs {_mib(needed)} ({carries:g} x {_mib(bytes_per_run)}), only {_mib(budget)} "
            "available; lower buffer_capacity or num_envs"
        )
    groups = -(-num_runs // fits)
    return groups, -(-num_runs // groups)


def compiled_peak_bytes(progs: "Programs", state, hps) -> int:
    """The most memory the compiled chunk or evaluation of this group size holds at once, by XLA's
    own analysis of the compiled programs: the chunk's inputs and outputs (less what the donated
    input shares with them) and temporaries; the evaluation's, beside the whole carry it leaves
    alive. Abstract `state` and `hps` suffice; the programs compiled here are the ones jit reuses."""
    chunk = progs.chunk.lower(state, hps).compile().memory_analysis()
    chunk_bytes = (
        chunk.argument_size_in_bytes + chunk.output_size_in_bytes - chunk.alias_size_in_bytes + chunk.temp_size_in_bytes
    )
    evaluate = progs.evaluate.lower(state.sac.actor_params).compile().memory_analysis()
    evaluate_bytes = _tree_bytes(state) + evaluate.output_size_in_bytes + evaluate.temp_size_in_bytes
    return int(max(chunk_bytes, evaluate_bytes))


def group_inputs(configs: list, members: list, size: int) -> tuple:
    """(stacked HParams, stacked keys) of a group: padding repeats its last run, so every group has
    one shape (one compilation)."""
    padded = members + [members[-1]] * (size - len(members))
    hps = stack([HParams.from_config(configs[r]) for r in padded])
    return hps, jnp.stack([jax.random.PRNGKey(configs[r].seed) for r in padded])


def _group_peak_bytes(progs: "Programs", configs: list, size: int) -> int:
    if size not in progs.peak_bytes:
        hps, keys = group_inputs(configs, list(range(min(size, len(configs)))), size)
        progs.peak_bytes[size] = compiled_peak_bytes(progs, jax.eval_shape(progs.init, keys, hps), hps)
    return progs.peak_bytes[size]


def fit_group_size(num_runs: int, size: int, peak_of: Callable, budget: int) -> tuple:
    """(groups, group size, peak bytes): the first plan's `size` kept if `peak_of(size)` (the
    compiled programs' peak for a group of that size) fits the budget, else shrunk to what the
    measured bytes per run allow until it fits. The programs measured at the size kept are the
    ones the sweep runs, so a plan that fits costs no extra compilation."""
    peak = peak_of(size)
    while peak > budget:
        if size == 1:
            raise MemoryError(
                f"one run's compiled programs need {_mib(peak)}, only {_mib(budget)} available; "
                "lower buffer_capacity or num_envs"
            )
        _, smaller = plan_groups(num_runs, peak / size, budget, carries=1)
        size = min(smaller, size - 1)
        peak = peak_of(size)
    return -(-num_runs // size), size, peak


def _mib(n: int) -> str:
    return f"{n / 2**20:,.1f} MiB"


def plan_sweep(config: Config, sweep: Sweep, memory_budget: Optional[int] = None, group_size=None) -> dict:
    """How the sweep's runs are grouped to fit memory, printed and returned: the carries' bytes, the
    budget, and the compiled programs' peak for the group size chosen (compiling the programs the
    sweep then runs). `group_size` given (a resume: the checkpoint's) is kept as it is."""
    configs = run_configs(config, sweep)
    progs = programs(static_config(config))
    # the programs' learner has this config's shapes (static_config keeps them): no second learner
    per_run, replay = carry_bytes(progs.learner, config)
    peak = None
    if group_size is not None:
        budget, measured = None, "as recorded"
    else:
        budget, measured = (memory_budget, "given budget") if memory_budget is not None else available_memory()
        if progs.peak_bytes:  # an earlier sweep of these programs measured them: the most per run
            _, group_size = plan_groups(
                len(configs), max(b / k for k, b in progs.peak_bytes.items()), budget, carries=1
            )
        else:
            _, group_size = plan_groups(len(configs), per_run, budget)
        if progs.learner.devices == 1:
            # (split over devices, the programs are lowered for sharded inputs: the first guess stands)
            _, group_size, peak = fit_group_size(
                len(configs), group_size, lambda size: _group_peak_bytes(progs, configs, size), budget
            )
    groups = -(-len(configs) // group_size)
    if peak is not None:
        planned = (
            f"the compiled programs hold {_mib(peak)} at most for a group of {group_size} "
            f"({peak / (group_size * per_run):.2f} carries per run)"
        )
    elif budget is not None:
        planned = f"for {CARRIES_ALIVE} carries per run while a chunk runs"
    else:
        planned = "the checkpoint's grouping"
    print(
        f"sweep of {sweep.field} over {len(sweep.values)} values x {len(sweep.seeds)} seeds = {len(configs)} runs: "
        f"stacked carries need {_mib(per_run * len(configs))} ({_mib(per_run)} per run, replay {_mib(replay)}); "
        f"{measured}: {'-' if budget is None else _mib(budget)}; {planned} -> {groups} group(s) of {group_size}"
    )
    return {
        "bytes_per_run": per_run,
        "replay_bytes_per_run": replay,
        "stacked_bytes": per_run * len(configs),
        "budget_bytes": budget,
        "groups": groups,
        "group_size": group_size,
        "compiled_peak_bytes": peak,
        "carries_per_run": None if peak is None else peak / (group_size * per_run),
    }
