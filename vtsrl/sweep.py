"""Hyperparameter sweeps: every (value, seed) pair of one sweepable field trained as one program.

The runs' `HParams` and keys are stacked along a leading axis and `jax.jit(jax.vmap(...))` of the
learner's init and run_chunk trains them together. The values are traced inputs, not constants,
so a sweep compiles once whatever they are; the compiled programs are cached per static config, so
a second sweep of the same size in one process compiles nothing. When the stacked carries do not
fit the device, the runs go in the fewest sequential groups that fit, each padded to one size so
that every group runs the same compiled program.

A sweep folder `runs/sweep-<time>/` holds config.json (base config and the sweep), metrics.jsonl
(one row per run per chunk, with run index, the swept value and the seed), evals/run-NNN.json (each
run's final evaluation on the fixed task set, per task too), policies/run-NNN.npz, results.md and
results.csv (mean +- std over seeds per value, best value named), summary.json,
learning_curves.png, final_vs_<field>.png and checkpoints/ (the stacked carry of the group in
training). `resume=True` continues from the checkpoint exactly, as a single run does.
"""

import csv
import dataclasses
import functools
import json
import math
import time
import warnings
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from vtsrl import __version__, checkpoint
from vtsrl.config import SWEEPABLE, Config, HParams
from vtsrl.evaluation import make_evaluator, summarize_evaluation
from vtsrl.files import read_jsonl, write_text_atomic
from vtsrl.host_loop import Cadence, run_chunks, starts_over
from vtsrl.learner import Learner, make_learner, summarize_chunk
from vtsrl.stopping import stop_on_signals
from vtsrl.trainer import evaluation_row, save_policy

# Fields that change neither the compiled program nor the carry's shapes (as in Config.static_hash).
_RUN_LENGTH_FIELDS = ("total_steps", "eval_every_chunks", "checkpoint_every_chunks")
# Checkpoint step = group * _GROUP_STRIDE + iteration: one manager holds the carry of whichever group
# runs, and the step says which, whatever total_steps a resumed sweep asks for.
_GROUP_STRIDE = 10**9
# The first guess at a run's memory while a chunk runs, in carries: the chunk is donated its input,
# so the output reuses it; the second carry's worth stands for the temporaries. The plan is then
# checked (and resized) against the compiled programs' own memory analysis (`fit_group_size`).
CARRIES_ALIVE = 2


def check_field(field: str) -> None:
    if field not in SWEEPABLE:
        raise ValueError(
            f"cannot sweep {field!r}: only traced hyperparameters can be swept without "
            f"recompiling; sweepable fields: {', '.join(SWEEPABLE)} (seeds: use seeds / --seeds)"
        )


def parse_value(field: str, text: str):
    """A command-line value; alpha_max also takes none/off/inf (no cap)."""
    if field == "alpha_max" and text.lower() in ("none", "off", "inf"):
        return None
    return float(text)


def format_value(value) -> str:
    return "none" if value is None else f"{value:g}"


@dataclasses.dataclass(frozen=True)
class Sweep:
    field: str
    values: tuple
    seeds: tuple

    def __post_init__(self):
        check_field(self.field)
        values = tuple(None if v is None else float(v) for v in self.values)
        seeds = tuple(int(s) for s in self.seeds)
        if not values or not seeds:
            raise ValueError("a sweep needs at least one value and one seed")
        if None in values and self.field != "alpha_max":
            raise ValueError(f"{self.field} takes numbers only (none means no cap, for alpha_max)")
        if not all(v is None or math.isfinite(v) for v in values):
            raise ValueError(f"{self.field} takes finite numbers only, not {values} (no cap on alpha_max: none)")
        # repeated values would merge into one table row; repeated seeds would be the same run twice
        if len(set(values)) != len(values) or len(set(seeds)) != len(seeds):
            raise ValueError(f"sweep values and seeds must not repeat: values {values}, seeds {seeds}")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "seeds", seeds)

    @property
    def runs(self) -> list:
        """(value, seed) of each run; run index = value index * len(seeds) + seed index."""
        return [(v, s) for v in self.values for s in self.seeds]

    def to_dict(self) -> dict:
        return {"field": self.field, "values": list(self.values), "seeds": list(self.seeds)}


def run_configs(config: Config, sweep: Sweep) -> list:
    """The Config of each run: validated, so a bad value fails here naming the field."""
    return [dataclasses.replace(config, **{sweep.field: value}, seed=seed) for value, seed in sweep.runs]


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


def _group_hps_and_keys(configs: list, members: list, size: int) -> tuple:
    """(stacked HParams, stacked keys) of a group: padding repeats its last run, so every group has
    one shape (one compilation)."""
    padded = members + [members[-1]] * (size - len(members))
    hps = stack([HParams.from_config(configs[r]) for r in padded])
    return hps, jnp.stack([jax.random.PRNGKey(configs[r].seed) for r in padded])


def _group_peak_bytes(progs: "Programs", configs: list, size: int) -> int:
    if size not in progs.peak_bytes:
        hps, keys = _group_hps_and_keys(configs, list(range(min(size, len(configs)))), size)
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


@dataclasses.dataclass
class SweepResult:
    run_dir: Path
    sweep: Sweep
    states: list  # final stacked carry of each group trained in this call (padded rows included)
    evaluations: Optional[list]  # per run: summarized final evaluation, alpha_m, per-task arrays
    table: Optional[list]  # per value: mean and std over seeds
    best: object  # the best value (highest success, then lowest energy); None if incomplete
    memory: dict
    interrupted: bool
    wall_seconds: float


def default_sweep_dir(root="runs") -> Path:
    return Path(root) / f"sweep-{time.strftime('%Y%m%d-%H%M%S')}"


def read_rows(path: Path) -> list:
    """The rows of a metrics.jsonl (a run's or a sweep's); [] if there is none yet."""
    return read_jsonl(path)


def _write_rows(path: Path, rows: list) -> None:
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


def _check_same_sweep(run_dir: Path, sweep: Sweep) -> dict:
    recorded = json.loads((run_dir / "config.json").read_text()).get("sweep", {})
    differing = [k for k, v in sweep.to_dict().items() if recorded.get(k) != v]
    if differing:
        raise checkpoint.CheckpointMismatch(
            f"sweep in {run_dir} differs in {differing}: it has "
            f"{ {k: recorded.get(k) for k in differing} }, asked for { {k: sweep.to_dict()[k] for k in differing} }"
        )
    return recorded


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


def run_sweep(
    config: Config,
    sweep: Sweep,
    run_dir: Optional[Path] = None,
    resume: bool = False,
    progress: bool = True,
    max_seconds: Optional[float] = None,
    memory_budget: Optional[int] = None,
) -> SweepResult:
    """Train every (value, seed) of `sweep` on `config`; memory_budget (bytes) overrides the device's."""
    started = time.perf_counter()
    configs = run_configs(config, sweep)
    run_dir = Path(run_dir) if run_dir else default_sweep_dir()
    ckpt_dir = run_dir / "checkpoints"
    progs = programs(static_config(config))
    learner = make_learner(config, env=progs.learner.env)  # only for this config's run length
    n, total = config.num_envs, learner.total_iterations

    if resume and starts_over(run_dir, "sweep"):
        resume = False
        if (run_dir / "metrics.jsonl").exists():
            _write_rows(run_dir / "metrics.jsonl", [])
    restore_step = checkpoint.latest_intact_step(ckpt_dir) if resume else None
    if resume and restore_step is None:
        raise checkpoint.CheckpointDamaged(f"no intact checkpoint in {ckpt_dir} (every kept step is damaged)")
    if resume:
        checkpoint.check_compatible(ckpt_dir, config, progs.learner.devices)
        # the recorded grouping, not a new plan: the checkpoint holds a carry of that group size
        group_size = _check_same_sweep(run_dir, sweep)["group_size"]
        first_group, at = divmod(restore_step, _GROUP_STRIDE)
        trained_for = json.loads((run_dir / "config.json").read_text())["config"]["total_steps"]
        if first_group > 0 and trained_for != config.total_steps:
            raise checkpoint.CheckpointMismatch(
                f"{first_group} group(s) of {run_dir} finished with total_steps = {trained_for}: "
                f"resume with that, not {config.total_steps}"
            )
    else:
        if checkpoint.latest_step(ckpt_dir) is not None:
            raise FileExistsError(f"{run_dir} already holds a sweep checkpoint: resume it or choose another folder")
        first_group, restore_step = 0, None
    memory = plan_sweep(config, sweep, memory_budget, group_size=group_size if resume else None)
    groups, group_size = memory["groups"], memory["group_size"]

    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoint.write_json_atomic(
        run_dir / "config.json",
        {
            "config": config.to_dict(),
            "version": __version__,
            "sweep": {**sweep.to_dict(), "group_size": group_size, "groups": groups},
        },
    )
    metrics_path = run_dir / "metrics.jsonl"
    (run_dir / "evals").mkdir(exist_ok=True)
    (run_dir / "policies").mkdir(exist_ok=True)

    def step_of(group, iteration):
        return group * _GROUP_STRIDE + iteration

    if resume:
        # rows after the checkpoint will be written again
        _write_rows(
            metrics_path,
            [
                r
                for r in read_rows(metrics_path)
                if r["run"] // group_size < first_group
                or (r["run"] // group_size == first_group and r["iteration"] <= at)
            ],
        )
    elif metrics_path.exists():
        metrics_path.unlink()

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(configs) * total * n,
            initial=first_group * group_size * total * n,
            unit="step",
            dynamic_ncols=True,
            desc=f"sweep {sweep.field}",
        )
    states, interrupted, stopped = [], False, False
    held = None  # (group, carry) of the last completed chunk or warmup: what an interrupt saves
    with stop_on_signals() as stop:  # SIGINT/SIGTERM stop at the next chunk boundary
        try:
            for group in range(first_group, groups):
                members = list(range(group * group_size, min((group + 1) * group_size, len(configs))))
                hps, keys = _group_hps_and_keys(configs, members, group_size)
                state = progs.init(keys, hps)
                if group == first_group and restore_step is not None:
                    state, _ = checkpoint.restore(
                        ckpt_dir, state, config, step=restore_step, devices=progs.learner.devices
                    )
                    if progs.learner.devices == 1:
                        # orbax returns arrays committed to a device, and jit keys its cache on that: through
                        # the host once, they come back uncommitted like init's, so the programs are reused
                        # (split over devices, they keep init's sharding as restored)
                        state = jax.tree.map(jnp.asarray, jax.device_get(state))
                else:
                    state, _ = progs.warmup(state, hps)
                held = (group, state)
                if bar is not None:
                    bar.update(int(state.iteration[0]) * n * len(members))

                def on_chunk(state, metrics, seconds, per_task, members=members, group=group) -> bool:
                    rows = _chunk_rows(
                        sweep,
                        members,
                        state,
                        jax.device_get(metrics),
                        per_task,
                        learner,
                        wall=time.perf_counter() - started,
                        seconds=seconds,
                    )
                    with open(metrics_path, "a") as f:
                        f.write("".join(json.dumps(r) + "\n" for r in rows))
                    if bar is not None:
                        bar.update(config.chunk_iterations * n * len(members))
                        postfix = {"group": f"{group + 1}/{groups}"}
                        if per_task is not None:
                            postfix["eval_clean"] = f"{np.mean([r['eval_clean_success'] for r in rows]):.2f}"
                        bar.set_postfix(postfix, refresh=False)
                    return False

                end = run_chunks(
                    state,
                    lambda state, hps=hps: progs.chunk(state, hps),
                    iteration_of=lambda state: int(state.iteration[0]),
                    total=total,
                    cadence=Cadence.of(config, learner.warmup_iterations),
                    evaluate=lambda state: jax.device_get(progs.evaluate(state.sac.actor_params)),
                    on_chunk=on_chunk,
                    save_checkpoint=lambda state, group=group: checkpoint.save(
                        ckpt_dir, step_of(group, int(state.iteration[0])), state, config, progs.learner.devices
                    ),
                    stop=stop,
                    deadline=None if max_seconds is None else started + max_seconds,
                )
                state = end.state
                held = (group, state)
                if end.reason == "interrupted":
                    raise KeyboardInterrupt(stop.signal_name)
                checkpoint.save(ckpt_dir, step_of(group, int(state.iteration[0])), state, config, progs.learner.devices)
                states.append(state)
                if end.reason == "deadline":
                    stopped = True
                    break
                per_task = end.evaluation
                if per_task is None:  # resumed at the group's end: no chunk ran
                    per_task = jax.device_get(progs.evaluate(state.sac.actor_params))
                _write_final(run_dir, sweep, members, state, per_task, learner)
        except KeyboardInterrupt:
            interrupted = True
            if held is not None and held[1] is not None:
                group, state = held
                print(f"\ninterrupted: saving the last completed chunk of group {group + 1} to {ckpt_dir}")
                checkpoint.save(ckpt_dir, step_of(group, int(state.iteration[0])), state, config, progs.learner.devices)
            elif held is not None:  # run_chunks gave None: stopped inside a chunk that took the carry
                print(f"\nstopped at once: the last checkpoint in {ckpt_dir} stands; continue with --resume")
        finally:
            if bar is not None:
                bar.close()

    evaluations = table = best = None
    if not (interrupted or stopped):
        evaluations = [json.loads((run_dir / "evals" / f"run-{r:03d}.json").read_text()) for r in range(len(configs))]
        table = summary_table(sweep, evaluations)
        best = best_value(sweep, table)
        from vtsrl.planner import evaluate_planner

        planner = evaluate_planner(progs.learner.env, config.eval_seed, config.eval_tasks)
        write_report(run_dir, sweep, config, table, best, read_rows(metrics_path), planner)
    return SweepResult(
        run_dir=run_dir,
        sweep=sweep,
        states=states,
        evaluations=evaluations,
        table=table,
        best=best,
        memory=memory,
        interrupted=interrupted,
        wall_seconds=time.perf_counter() - started,
    )


def _run(tree, j):
    return jax.tree.map(lambda x: x[j], tree)


def _chunk_rows(sweep, members, state, metrics, per_task, learner, wall, seconds) -> list:
    """One metrics row per (real) run of the group, with the keys of a single run's rows."""
    n = learner.config.num_envs
    counters = jax.device_get(
        {
            "iteration": state.iteration,
            "updates": state.updates,
            "alpha_m": state.scheduler.alpha_m,
            "alpha_eps": state.scheduler.alpha_eps,
        }
    )
    rows = []
    for j, r in enumerate(members):
        value, seed = sweep.runs[r]
        iteration = int(counters["iteration"][j])
        row = {
            "run": r,
            sweep.field: value,
            "seed": seed,
            "iteration": iteration,
            "env_steps": iteration * n,
            "updates": int(counters["updates"][j]),
            "wall_seconds": wall,
            "env_steps_per_second": float(metrics["iterations"][j]) * n / seconds,  # per run
            "alpha_m": float(counters["alpha_m"][j]),
            "alpha_eps": float(counters["alpha_eps"][j]),
            **summarize_chunk(_run(metrics, j), n),
        }
        if per_task is not None:
            row.update(evaluation_row(summarize_evaluation(_run(per_task, j), learner.env.goals)))
        rows.append(row)
    return rows


def _write_final(run_dir, sweep, members, state, per_task, learner) -> None:
    counters = jax.device_get({"iteration": state.iteration, "alpha_m": state.scheduler.alpha_m})
    for j, r in enumerate(members):
        value, seed = sweep.runs[r]
        tasks = _run(per_task, j)
        checkpoint.write_json_atomic(
            run_dir / "evals" / f"run-{r:03d}.json",
            {
                "run": r,
                sweep.field: value,
                "seed": seed,
                "env_steps": int(counters["iteration"][j]) * learner.config.num_envs,
                "alpha_m": float(counters["alpha_m"][j]),
                **summarize_evaluation(tasks, learner.env.goals),
                "per_task": {k: np.asarray(v).tolist() for k, v in tasks.items()},
            },
        )
        save_policy(run_dir / "policies" / f"run-{r:03d}.npz", learner, _run(state.sac.actor_params, j))


_TABLE = (
    ("clean_success", "clean_success_rate"),
    ("energy", "energy_mean"),
    ("time", "time_mean"),
    ("plain_success", "plain_success_rate"),
    ("alpha_m", "alpha_m"),
)


def _mean_std(x) -> tuple:
    """Mean and std (ddof 1) over the seeds that have a value: energy and time are NaN for a run
    that solved no task. NaN where no seed (mean) or fewer than two (std) have one."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return (float(x.mean()) if x.size else float("nan")), (float(x.std(ddof=1)) if x.size > 1 else float("nan"))


def _fmt(x: float, digits: int) -> str:
    return "–" if not np.isfinite(x) else f"{x:.{digits}f}"


def summary_table(sweep: Sweep, evaluations: list) -> list:
    """Per value: clean success, energy and time (over clean tasks), plain success and final alpha_m
    as mean and std (ddof 1) over seeds."""
    table = []
    for value in sweep.values:
        runs = [e for e in evaluations if e[sweep.field] == value]
        row = {sweep.field: value, "seeds": len(runs)}
        for name, key in _TABLE:
            row[f"{name}_mean"], row[f"{name}_std"] = _mean_std([e[key] for e in runs])
        table.append(row)
    return table


def best_value(sweep: Sweep, table: list):
    """Highest mean clean success, then lowest mean energy (none, NaN, counts as the highest)."""
    return min(table, key=lambda row: (-row["clean_success_mean"], np.nan_to_num(row["energy_mean"], nan=np.inf)))[
        sweep.field
    ]


def write_report(
    run_dir: Path, sweep: Sweep, config: Config, table: list, best, rows: list, planner: dict | None = None
) -> None:
    field = sweep.field
    columns = [field, "seeds"] + [f"{name}_{stat}" for name, _ in _TABLE for stat in ("mean", "std")]
    with open(run_dir / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows({**row, field: format_value(row[field])} for row in table)
    best_row = next(row for row in table if row[field] == best)
    lines = [
        f"# {config.algo} sweep of {field}: {len(sweep.values)} values x {len(sweep.seeds)} seeds",
        "",
        f"{config.total_steps} env steps per run; evaluation on {config.eval_tasks} fixed tasks "
        f"(seed {config.eval_seed}); mean ± std over seeds {list(sweep.seeds)}.",
        "",
        f"| {field} | seeds | clean success | energy (actions/clean task) | time (s/clean task) | "
        "plain success | final alpha_m |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in table:
        mark = " **best**" if row[field] == best else ""
        lines.append(
            f"| {format_value(row[field])}{mark} | {row['seeds']} | "
            f"{_fmt(row['clean_success_mean'], 3)} ± {_fmt(row['clean_success_std'], 3)} | "
            f"{_fmt(row['energy_mean'], 2)} ± {_fmt(row['energy_std'], 2)} | "
            f"{_fmt(row['time_mean'], 3)} ± {_fmt(row['time_std'], 3)} | "
            f"{_fmt(row['plain_success_mean'], 3)} ± {_fmt(row['plain_success_std'], 3)} | "
            f"{_fmt(row['alpha_m_mean'], 4)} ± {_fmt(row['alpha_m_std'], 4)} |"
        )
    if planner is not None:
        lines.append(
            f"| map-aware planner (baseline) | – | {planner['clean_success_rate']:.3f} | "
            f"{_fmt(planner['energy_mean'], 2)} ± {_fmt(planner['energy_std'], 2)} | "
            f"{_fmt(planner['time_mean'], 3)} ± {_fmt(planner['time_std'], 3)} | "
            f"{planner['plain_success_rate']:.3f} | – |"
        )
    lines += [
        "",
        f"best {field}: {format_value(best)} (clean success {best_row['clean_success_mean']:.3f}, "
        f"energy {_fmt(best_row['energy_mean'], 2)}; highest clean success, then lowest energy; energy "
        "and time over the clean successes, – where none; clean: goal reached with no line, region "
        "or boundary touched on any move's chord or arc)",
        "",
    ]
    (run_dir / "results.md").write_text("\n".join(lines))
    checkpoint.write_json_atomic(run_dir / "summary.json", {**sweep.to_dict(), "best": best, "table": table})
    plot_learning_curves(run_dir / "learning_curves.png", sweep, rows)
    plot_final(run_dir / f"final_vs_{field}.png", sweep, table)
    print("\n".join(lines))


def _curve(sweep: Sweep, rows: list, value, key: str):
    """(env_steps, mean, std) over the seeds of one value, at the steps where `key` was logged."""
    by_step = {}
    for r in rows:
        if r[sweep.field] == value and key in r:
            by_step.setdefault(r["env_steps"], []).append(r[key])
    steps = np.asarray(sorted(by_step), np.float64)
    values = [np.asarray(by_step[s], np.float64) for s in sorted(by_step)]
    with warnings.catch_warnings():  # a chunk without finished episodes has NaN train metrics
        warnings.simplefilter("ignore", RuntimeWarning)
        return steps, np.asarray([np.nanmean(v) for v in values]), np.asarray([np.nanstd(v) for v in values])


def _figure(panels: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # no pyplot: no global backend state to set

    fig = Figure(figsize=(5 * panels, 4), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, panels)


def plot_learning_curves(path: Path, sweep: Sweep, rows: list) -> None:
    keys = (("train_return", "training return per episode"), ("eval_clean_success", "evaluation clean success"))
    fig, axes = _figure(len(keys))
    for ax, (key, title) in zip(axes, keys):
        for value in sweep.values:
            steps, mean, std = _curve(sweep, rows, value, key)
            (line,) = ax.plot(steps, mean, label=f"{sweep.field} = {format_value(value)}")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set(title=title, xlabel="env steps per run")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.savefig(path, dpi=110)


def _x_axis(values: tuple):
    """Numeric positions where every value is a finite number (log scale when they span 10x), else categories."""
    if all(v is not None and math.isfinite(v) for v in values):
        x = np.asarray(values, np.float64)
        log = bool(np.all(x > 0) and x.max() / x.min() >= 10)
        return x, log, None
    return np.arange(len(values), dtype=np.float64), False, [format_value(v) for v in values]


def plot_final(path: Path, sweep: Sweep, table: list) -> None:
    x, log, labels = _x_axis(sweep.values)
    panels = (
        ("clean_success", "final evaluation clean success"),
        ("energy", "final energy (actions/task)"),
        ("time", "final time (s/task)"),
    )
    fig, axes = _figure(len(panels))
    for ax, (name, title) in zip(axes, panels):
        mean = np.asarray([row[f"{name}_mean"] for row in table])
        std = np.asarray([row[f"{name}_std"] for row in table])
        ax.errorbar(x, mean, yerr=std, marker="o", capsize=3)
        ax.set(title=title, xlabel=sweep.field)
        if log:
            ax.set_xscale("log")
        if labels is not None:
            ax.set_xticks(x, labels)
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
