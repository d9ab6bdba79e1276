"""The host loop of one training run: compiled chunks, progress, logs, evaluation, checkpoints.

A run folder `runs/<algo>-<time>/` holds config.json, metrics.jsonl, TensorBoard events, eval.json
(the last evaluation), checkpoints/ (the whole carry) and policy.npz (the actor's parameters, for
export without JAX). Ctrl-C or SIGTERM saves the last completed chunk and exits cleanly (vtsrl.stopping); `resume=True`
continues from the latest checkpoint exactly. On several hosts (`jax.distributed.initialize()`
first, the same call on each) every process trains and saves its checkpoint shards; only process 0
writes the logs, evaluation and policy.
"""

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Optional

import jax
import numpy as np

from vtsrl import __version__, checkpoint
from vtsrl.config import Config, HParams
from vtsrl.evaluation import make_evaluator, summarize_evaluation
from vtsrl.files import atomic_write, read_jsonl, write_text_atomic
from vtsrl.host_loop import Cadence, run_chunks, starts_over
from vtsrl.learner import Learner, jit_chunk, make_learner, summarize_chunk
from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE
from vtsrl.run_files import RunExists, refuse_to_overwrite  # noqa: F401 (RunExists: for callers)
from vtsrl.stopping import stop_on_signals


@dataclasses.dataclass
class RunResult:
    run_dir: Path
    state: object
    evaluation: Optional[dict]
    interrupted: bool
    wall_seconds: float


def default_run_dir(config: Config, root="runs") -> Path:
    return Path(root) / f"{config.algo}-{time.strftime('%Y%m%d-%H%M%S')}"


def flatten_params(params, prefix="") -> dict:
    flat = {}
    for name, value in params.items():
        key = f"{prefix}/{name}" if prefix else name
        if isinstance(value, dict) or hasattr(value, "items"):
            flat.update(flatten_params(value, key))
        else:
            flat[key] = np.asarray(value)
    return flat


def save_policy(path: Path, learner: Learner, actor_params) -> None:
    """The actor as plain arrays plus what a runtime needs to decode its output."""
    c = learner.config
    meta = {
        "algo": c.algo,
        "hidden_sizes": list(c.hidden_sizes),
        "action_size": c.action_size,
        "obs_size": learner.env.observation_size,
        "d_min": c.d_min,
        "d_max": c.d_max,
        "fixed_duration": c.fixed_duration,
        "static_hash": c.static_hash(),
        "map": "" if c.maps else c.map,  # over many maps: no one map, `maps` names them
        "map_hash": learner.env.map_hash,
        "maps": [a.name for a in learner.env.arenas] if c.maps else [],
        "version": __version__,
    }
    atomic_write(
        path, lambda tmp: np.savez(tmp, __meta__=np.asarray(json.dumps(meta)), **flatten_params(actor_params)), ".npz"
    )


def evaluation_row(evaluation: dict) -> dict:
    """The numbers of a summarized evaluation that a metrics row carries (shared with sweeps)."""
    return {
        "eval_clean_success": evaluation["clean_success_rate"],
        "eval_clean_min_goal_success": evaluation["clean_min_goal_success"],
        "eval_energy": evaluation["energy_mean"],
        "eval_time": evaluation["time_mean"],
        "eval_chord_clean_success": evaluation["chord_clean_success_rate"],
        "eval_plain_success": evaluation["plain_success_rate"],
        "eval_plain_min_goal_success": evaluation["plain_min_goal_success"],
        "eval_return": evaluation["return_mean"],
        "eval_line_task_share": evaluation.get("line_task_share"),
    }


def reached_target(row: dict, target_success: float, target_min_goal: float) -> bool:
    """An evaluation row at or above the clean-success target, overall and for every goal."""
    return (
        "eval_clean_success" in row
        and row["eval_clean_success"] >= target_success
        and row["eval_clean_min_goal_success"] >= target_min_goal
    )


class _Logger:
    def __init__(self, run_dir: Path, tensorboard: bool, enabled: bool = True):
        self.jsonl = run_dir / "metrics.jsonl"
        self.enabled = enabled  # False on hosts other than process 0
        self.writer = None
        if tensorboard and enabled:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tb"))

    def truncate_after(self, iteration: int) -> float:
        """Drop rows written after the checkpoint being resumed (they will be recomputed); -> the run's
        wall-clock at its last kept row (0 if none), from which a resumed run counts on."""
        if not self.enabled or not self.jsonl.exists():
            return 0.0
        kept = [row for row in read_jsonl(self.jsonl) if row.get("iteration", 0) <= iteration]
        write_text_atomic(self.jsonl, "".join(json.dumps(row) + "\n" for row in kept))
        return float(kept[-1].get("wall_seconds", 0.0)) if kept else 0.0

    def log(self, row: dict) -> None:
        if not self.enabled:
            return
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(row) + "\n")
        if self.writer is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and math.isfinite(v) and k not in ("iteration", "env_steps"):
                    self.writer.add_scalar(k, v, row["env_steps"])
            self.writer.flush()

    def close(self):
        if self.writer is not None:
            self.writer.close()


class _Chunks:
    """What the host loop does at each chunk's end of a single run: the metrics row (JSONL,
    TensorBoard, the progress bar), the evaluation files, the best policy so far, and whether the
    target is reached."""

    def __init__(self, run_dir, learner, logger, bar, lead: bool, clock, best, target_success, target_min_goal):
        self.run_dir, self.learner, self.logger, self.bar, self.lead, self.clock = (
            run_dir,
            learner,
            logger,
            bar,
            lead,
            clock,
        )
        self.best, self.target_success, self.target_min_goal = best, target_success, target_min_goal

    def row(self, state, metrics, seconds) -> dict:
        n = self.learner.config.num_envs
        return {
            "iteration": int(state.iteration),
            "env_steps": int(state.iteration) * n,
            "updates": int(state.updates),
            "wall_seconds": self.clock(),
            "env_steps_per_second": float(metrics["iterations"]) * n / seconds,
            "alpha_m": float(state.scheduler.alpha_m),
            "alpha_eps": float(state.scheduler.alpha_eps),
            **summarize_chunk(metrics, n),
        }

    def keep(self, state, evaluation: dict, row: dict) -> None:
        """The evaluation as eval.json, and as the best so far (by clean success, then the worst goal)."""
        if not self.lead:
            return
        checkpoint.write_json_atomic(self.run_dir / "eval.json", {**evaluation, "env_steps": row["env_steps"]})
        score = (evaluation["clean_success_rate"], evaluation["clean_min_goal_success"])
        if self.best is None or score > self.best:
            self.best = score
            save_policy(self.run_dir / BEST_POLICY_FILE, self.learner, state.sac.actor_params)
            checkpoint.write_json_atomic(
                self.run_dir / "eval_best.json",
                {**evaluation, "env_steps": row["env_steps"], "wall_seconds": row["wall_seconds"]},
            )

    def show(self, row: dict, iterations: int) -> None:
        if self.bar is None:
            return
        self.bar.update(iterations * self.learner.config.num_envs)
        shown = {
            "steps/s": f"{row['env_steps_per_second']:.0f}",
            "clean": f"{row['eval_clean_success']:.2f}" if "eval_clean_success" in row else "-",
            "train_clean": f"{row['train_clean_success']:.2f}",
            "return": f"{row['train_return']:.1f}",
            "alpha_m": f"{row['alpha_m']:.4f}",
            "alpha_eps": f"{row['alpha_eps']:.4f}",
        }
        self.bar.set_postfix(shown, refresh=False)

    def __call__(self, state, metrics, seconds, evaluation) -> bool:
        row = self.row(state, metrics, seconds)
        if evaluation is not None:
            row.update(evaluation_row(evaluation))
            self.keep(state, evaluation, row)
        self.logger.log(row)
        self.show(row, int(metrics["iterations"]))
        return self.target_success is not None and reached_target(row, self.target_success, self.target_min_goal)


def _best_so_far(run_dir: Path, resume: bool):
    """A resumed run's best evaluation so far stays its best."""
    if resume and (run_dir / "eval_best.json").exists():
        kept = json.loads((run_dir / "eval_best.json").read_text())
        if "clean_success_rate" in kept:
            return kept["clean_success_rate"], kept["clean_min_goal_success"]
    return None


def _progress_bar(learner, state):
    from tqdm import tqdm

    n = learner.config.num_envs
    return tqdm(
        total=learner.total_iterations * n,
        initial=int(state.iteration) * n,
        unit="step",
        dynamic_ncols=True,
        desc=learner.config.algo,
    )


def _finish(run_dir, ckpt_dir, learner, end, evaluate, lead: bool, started: float) -> RunResult:
    """After the loop: the final checkpoint and policy (or what stands after a stop inside a chunk),
    and the last evaluation if the loop ended between two."""
    state, evaluation, interrupted = end.state, end.evaluation, end.reason == "interrupted"
    if state is None:  # stopped at once inside a chunk, which had been given the carry
        at = checkpoint.latest_step(ckpt_dir)
        print(
            f"\nstopped at once: the last checkpoint ({'none yet' if at is None else f'iteration {at}'}) "
            f"in {ckpt_dir} stands; continue with --resume"
        )
        return RunResult(run_dir, None, None, True, time.perf_counter() - started)
    if interrupted:
        print(f"\ninterrupted: saving the last completed chunk (iteration {int(state.iteration)}) to {ckpt_dir}")
    config = learner.config
    checkpoint.save(ckpt_dir, int(state.iteration), state, config, learner.devices)
    if lead:
        save_policy(run_dir / POLICY_FILE, learner, state.sac.actor_params)
    if not interrupted and evaluation is None:
        evaluation = summarize_evaluation(evaluate(state.sac.actor_params), learner.env.goals)
        if lead:
            steps = int(state.iteration) * config.num_envs
            checkpoint.write_json_atomic(run_dir / "eval.json", {**evaluation, "env_steps": steps})
    return RunResult(run_dir, state, evaluation, interrupted, time.perf_counter() - started)


def train(
    config: Config,
    run_dir: Optional[Path] = None,
    resume: bool = False,
    progress: bool = True,
    tensorboard: bool = True,
    max_seconds: Optional[float] = None,
    target_success: Optional[float] = None,
    target_min_goal: float = 0.75,
) -> RunResult:
    """Train to config.total_steps (or until max_seconds of wall-clock, or until an evaluation reaches
    target_success clean success with every goal >= target_min_goal), evaluating and checkpointing.
    The best evaluated policy so far (by clean success, then its worst goal) is kept as
    policy_best.npz beside the final policy.npz."""
    started = time.perf_counter()
    run_dir = Path(run_dir) if run_dir else default_run_dir(config)
    ckpt_dir = run_dir / "checkpoints"
    if not resume:
        refuse_to_overwrite(run_dir)
    started_over = resume and starts_over(run_dir)
    resume = resume and not started_over
    learner = make_learner(config)
    if resume:
        checkpoint.check_compatible(ckpt_dir, config, learner.devices)
    lead = jax.process_index() == 0  # the one process that writes files other than checkpoint shards
    run_dir.mkdir(parents=True, exist_ok=True)
    if lead:
        checkpoint.write_json_atomic(run_dir / "config.json", {"config": config.to_dict(), "version": __version__})

    hp = HParams.from_config(config)
    warmup = jit_chunk(learner, learn=False, iterations=learner.warmup_iterations)
    # Donated its carry: a second signal while a chunk runs leaves the last checkpoint as what stands.
    chunk = jit_chunk(learner)
    evaluate = jax.jit(make_evaluator(learner.env, learner.sac.actor, config.eval_seed, config.eval_tasks))
    logger = _Logger(run_dir, tensorboard, enabled=lead)
    state = jax.jit(learner.init)(jax.random.PRNGKey(config.seed), hp)
    earlier_seconds = 0.0  # wall-clock of the run before this process (its rows count on from it)
    if resume:
        state, _ = checkpoint.restore(ckpt_dir, state, config, devices=learner.devices)
        earlier_seconds = logger.truncate_after(int(state.iteration))
    else:
        if started_over:
            logger.truncate_after(-1)  # rows of the attempt that never reached a checkpoint
        state, _ = warmup(state, hp)
    bar = _progress_bar(learner, state) if progress and lead else None
    clock = lambda: earlier_seconds + time.perf_counter() - started  # noqa: E731
    on_chunk = _Chunks(
        run_dir, learner, logger, bar, lead, clock, _best_so_far(run_dir, resume), target_success, target_min_goal
    )
    with stop_on_signals() as stop:  # handlers restored before the final save below
        try:
            end = run_chunks(
                state,
                lambda state: chunk(state, hp),
                iteration_of=lambda state: int(state.iteration),
                total=learner.total_iterations,
                cadence=Cadence.of(config, learner.warmup_iterations),
                evaluate=lambda state: summarize_evaluation(evaluate(state.sac.actor_params), learner.env.goals),
                on_chunk=on_chunk,
                save_checkpoint=lambda state: checkpoint.save(
                    ckpt_dir, int(state.iteration), state, config, learner.devices
                ),
                stop=stop,
                deadline=None if max_seconds is None else started + max_seconds,
            )
        finally:
            if bar is not None:
                bar.close()
            logger.close()
    return _finish(run_dir, ckpt_dir, learner, end, evaluate, lead, started)
