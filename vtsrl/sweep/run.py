"""Training a sweep: its groups one after another, each the host loop over the vmapped programs, with
checkpoints of the group in training, metrics rows per run and chunk, and each run's final
evaluation and policy; a resume continues from the checkpoint exactly, as a single run does."""

import dataclasses
import json
import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from vtsrl import __version__, checkpoint
from vtsrl.config import Config
from vtsrl.evaluation import summarize_evaluation
from vtsrl.files import read_jsonl, write_text_atomic
from vtsrl.host_loop import Cadence, run_chunks, starts_over
from vtsrl.learner import make_learner, summarize_chunk
from vtsrl.planner import evaluate_planner
from vtsrl.stopping import stop_on_signals
from vtsrl.sweep.plan import group_inputs, plan_sweep, programs, static_config
from vtsrl.sweep.report import best_value, summary_table, write_report
from vtsrl.sweep.spec import Sweep, run_configs
from vtsrl.trainer import evaluation_row, save_policy

# Checkpoint step = group * _GROUP_STRIDE + iteration: one manager holds the carry of whichever group
# runs, and the step says which, whatever total_steps a resumed sweep asks for.
_GROUP_STRIDE = 10**9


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


@dataclasses.dataclass(frozen=True)
class _Start:
    """Where a sweep's training starts: from scratch, or a resume at a checkpoint step."""

    resume: bool
    first_group: int = 0
    restore_step: Optional[int] = None
    at: int = 0  # the iteration of the checkpoint, in its group
    group_size: Optional[int] = None  # the checkpoint's grouping (a resume keeps it)


def _start_of(run_dir: Path, ckpt_dir: Path, config: Config, sweep: Sweep, resume: bool, devices: int) -> _Start:
    """Resume from the latest intact checkpoint (refusing one of another sweep or run length), or
    start fresh in a folder that holds no sweep checkpoint."""
    if resume and starts_over(run_dir, "sweep"):  # killed before its first checkpoint
        if (run_dir / "metrics.jsonl").exists():
            _write_rows(run_dir / "metrics.jsonl", [])
        resume = False
    if not resume:
        if checkpoint.latest_step(ckpt_dir) is not None:
            raise FileExistsError(f"{run_dir} already holds a sweep checkpoint: resume it or choose another folder")
        return _Start(resume=False)
    restore_step = checkpoint.latest_intact_step(ckpt_dir)
    if restore_step is None:
        raise checkpoint.CheckpointDamaged(f"no intact checkpoint in {ckpt_dir} (every kept step is damaged)")
    checkpoint.check_compatible(ckpt_dir, config, devices)
    # the recorded grouping, not a new plan: the checkpoint holds a carry of that group size
    group_size = _check_same_sweep(run_dir, sweep)["group_size"]
    first_group, at = divmod(restore_step, _GROUP_STRIDE)
    trained_for = json.loads((run_dir / "config.json").read_text())["config"]["total_steps"]
    if first_group > 0 and trained_for != config.total_steps:
        raise checkpoint.CheckpointMismatch(
            f"{first_group} group(s) of {run_dir} finished with total_steps = {trained_for}: "
            f"resume with that, not {config.total_steps}"
        )
    return _Start(True, first_group, restore_step, at, group_size)


def _prepare_folder(run_dir: Path, config: Config, sweep: Sweep, memory: dict, start: _Start) -> Path:
    """config.json with the sweep and its grouping, the evals/ and policies/ folders, and the
    metrics: cut back to the checkpoint on a resume (the rows after it are written again), else new."""
    run_dir.mkdir(parents=True, exist_ok=True)
    grouping = {"group_size": memory["group_size"], "groups": memory["groups"]}
    checkpoint.write_json_atomic(
        run_dir / "config.json",
        {"config": config.to_dict(), "version": __version__, "sweep": {**sweep.to_dict(), **grouping}},
    )
    (run_dir / "evals").mkdir(exist_ok=True)
    (run_dir / "policies").mkdir(exist_ok=True)
    metrics_path = run_dir / "metrics.jsonl"
    size = memory["group_size"]
    if start.resume:
        kept = [r for r in read_rows(metrics_path) if r["run"] // size < start.first_group
                or (r["run"] // size == start.first_group and r["iteration"] <= start.at)]  # fmt: skip
        _write_rows(metrics_path, kept)
    elif metrics_path.exists():
        metrics_path.unlink()
    return metrics_path


def _step_of(group: int, iteration: int) -> int:
    return group * _GROUP_STRIDE + iteration


class _SweepRun:
    """One call's training of a sweep's groups, in order: what each group's host loop needs."""

    def __init__(self, config, sweep, run_dir, progs, learner, start, memory, metrics_path, bar, started, deadline):
        self.config, self.sweep, self.run_dir, self.progs, self.learner = config, sweep, run_dir, progs, learner
        self.start, self.memory, self.metrics_path, self.bar = start, memory, metrics_path, bar
        self.started, self.deadline = started, deadline
        self.configs = run_configs(config, sweep)
        self.ckpt_dir = run_dir / "checkpoints"
        self.held = None  # (group, carry) of the last completed chunk or warmup: what an interrupt saves

    def save(self, group: int, state) -> None:
        step = _step_of(group, int(state.iteration[0]))
        checkpoint.save(self.ckpt_dir, step, state, self.config, self.progs.learner.devices)

    def initial_state(self, group: int, hps, keys):
        """The group's carry: restored from the checkpoint for the resumed group, else warmed up."""
        progs, start = self.progs, self.start
        state = progs.init(keys, hps)
        if group != start.first_group or start.restore_step is None:
            return progs.warmup(state, hps)[0]
        state, _ = checkpoint.restore(
            self.ckpt_dir, state, self.config, step=start.restore_step, devices=progs.learner.devices
        )
        if progs.learner.devices == 1:
            # orbax returns arrays committed to a device, and jit keys its cache on that: through the
            # host once, they come back uncommitted like init's, so the programs are reused (split over
            # devices, they keep init's sharding as restored)
            state = jax.tree.map(jnp.asarray, jax.device_get(state))
        return state

    def on_chunk(self, group: int, members: list, state, metrics, seconds, per_task) -> bool:
        rows = _chunk_rows(self.sweep, members, state, jax.device_get(metrics), per_task, self.learner,
                           wall=time.perf_counter() - self.started, seconds=seconds)  # fmt: skip
        with open(self.metrics_path, "a") as f:
            f.write("".join(json.dumps(r) + "\n" for r in rows))
        if self.bar is not None:
            self.bar.update(self.config.chunk_iterations * self.config.num_envs * len(members))
            postfix = {"group": f"{group + 1}/{self.memory['groups']}"}
            if per_task is not None:
                postfix["eval_clean"] = f"{np.mean([r['eval_clean_success'] for r in rows]):.2f}"
            self.bar.set_postfix(postfix, refresh=False)
        return False

    def train_group(self, group: int, stop):
        """-> (the group's final carry, "done" | "deadline"); KeyboardInterrupt when stopped."""
        size, progs = self.memory["group_size"], self.progs
        members = list(range(group * size, min((group + 1) * size, len(self.configs))))
        hps, keys = group_inputs(self.configs, members, size)
        state = self.initial_state(group, hps, keys)
        self.held = (group, state)
        if self.bar is not None:
            self.bar.update(int(state.iteration[0]) * self.config.num_envs * len(members))
        end = run_chunks(
            state,
            lambda state: progs.chunk(state, hps),
            iteration_of=lambda state: int(state.iteration[0]),
            total=self.learner.total_iterations,
            cadence=Cadence.of(self.config, self.learner.warmup_iterations),
            evaluate=lambda state: jax.device_get(progs.evaluate(state.sac.actor_params)),
            on_chunk=lambda *a: self.on_chunk(group, members, *a),
            save_checkpoint=lambda state: self.save(group, state),
            stop=stop,
            deadline=self.deadline,
        )
        self.held = (group, end.state)
        if end.reason == "interrupted":
            raise KeyboardInterrupt(stop.signal_name)
        self.save(group, end.state)
        if end.reason == "deadline":
            return end.state, "deadline"
        per_task = end.evaluation
        if per_task is None:  # resumed at the group's end: no chunk ran
            per_task = jax.device_get(progs.evaluate(end.state.sac.actor_params))
        _write_final(self.run_dir, self.sweep, members, end.state, per_task, self.learner)
        return end.state, "done"

    def save_held(self) -> None:
        """After an interrupt: the last completed chunk's carry, if the loop still holds one."""
        if self.held is not None and self.held[1] is not None:
            group, state = self.held
            print(f"\ninterrupted: saving the last completed chunk of group {group + 1} to {self.ckpt_dir}")
            self.save(group, state)
        elif self.held is not None:  # run_chunks gave None: stopped inside a chunk that took the carry
            print(f"\nstopped at once: the last checkpoint in {self.ckpt_dir} stands; continue with --resume")


def _progress_bar(config: Config, sweep: Sweep, runs: int, total: int, start: _Start, group_size: int):
    from tqdm import tqdm

    n = config.num_envs
    return tqdm(total=runs * total * n, initial=start.first_group * group_size * total * n, unit="step",
                dynamic_ncols=True, desc=f"sweep {sweep.field}")  # fmt: skip


def _report(run_dir: Path, sweep: Sweep, config: Config, progs, runs: int, metrics_path: Path) -> tuple:
    """The finished sweep's evaluations, table and best value, its report written (planner beside)."""

    evaluations = [json.loads((run_dir / "evals" / f"run-{r:03d}.json").read_text()) for r in range(runs)]
    table = summary_table(sweep, evaluations)
    best = best_value(sweep, table)
    planner = evaluate_planner(progs.learner.env, config.eval_seed, config.eval_tasks)
    write_report(run_dir, sweep, config, table, best, read_rows(metrics_path), planner)
    return evaluations, table, best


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
    progs = programs(static_config(config))
    learner = make_learner(config, env=progs.learner.env)  # only for this config's run length
    start = _start_of(run_dir, run_dir / "checkpoints", config, sweep, resume, progs.learner.devices)
    memory = plan_sweep(config, sweep, memory_budget, group_size=start.group_size)
    metrics_path = _prepare_folder(run_dir, config, sweep, memory, start)
    bar = None
    if progress:
        bar = _progress_bar(config, sweep, len(configs), learner.total_iterations, start, memory["group_size"])
    deadline = None if max_seconds is None else started + max_seconds
    training = _SweepRun(config, sweep, run_dir, progs, learner, start, memory, metrics_path, bar, started, deadline)
    states, interrupted, stopped = [], False, False
    with stop_on_signals() as stop:  # SIGINT/SIGTERM stop at the next chunk boundary
        try:
            for group in range(start.first_group, memory["groups"]):
                state, reason = training.train_group(group, stop)
                states.append(state)
                if reason == "deadline":
                    stopped = True
                    break
        except KeyboardInterrupt:
            interrupted = True
            training.save_held()
        finally:
            if bar is not None:
                bar.close()
    evaluations = table = best = None
    if not (interrupted or stopped):
        evaluations, table, best = _report(run_dir, sweep, config, progs, len(configs), metrics_path)
    return SweepResult(run_dir=run_dir, sweep=sweep, states=states, evaluations=evaluations, table=table, best=best,
                       memory=memory, interrupted=interrupted, wall_seconds=time.perf_counter() - started)  # fmt: skip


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
