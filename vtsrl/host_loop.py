"""The one host loop of training: compiled chunks up to a total, evaluation and checkpoints at a
cadence counted from the run's start, a wall-clock deadline, and stop requests at chunk boundaries.

A single run (vtsrl.trainer) and each group of a sweep's runs (vtsrl.sweep) go through
`run_chunks`; what each writes (rows, evaluations, policies, progress) is theirs, passed in as
`on_chunk`. `starts_over` is where both decide whether a resume continues or begins again.
"""

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import jax

from vtsrl import checkpoint
from vtsrl.stopping import StopRequest


@dataclasses.dataclass(frozen=True)
class Cadence:
    """When a chunk is evaluated and checkpointed: every `eval_every` / `checkpoint_every` chunks,
    counted from the end of the warm-up. Counted from the run's start, not a process's, so a
    resumed run evaluates and checkpoints at the same iterations as the run left alone."""

    warmup_iterations: int
    chunk_iterations: int
    eval_every: int
    checkpoint_every: int

    @classmethod
    def of(cls, config, warmup_iterations: int) -> "Cadence":
        return cls(warmup_iterations, config.chunk_iterations, config.eval_every_chunks, config.checkpoint_every_chunks)

    def chunk_number(self, iteration: int) -> int:
        return (iteration - self.warmup_iterations) // self.chunk_iterations


@dataclasses.dataclass
class LoopEnd:
    """How the loop ended: `reason` is "done" (total reached), "deadline", "target" (on_chunk asked
    to stop) or "interrupted" (a stop request or a second signal); `state` is the carry of the last
    completed chunk (None after a second signal while a chunk ran that was donated its input), and
    `evaluation` the last one made in this loop (None if none was), which is the last chunk's when
    the loop is "done": the last chunk is always evaluated."""

    state: Any
    reason: str
    evaluation: Any = None


def run_chunks(
    state,
    chunk: Callable,
    *,
    iteration_of: Callable,
    total: int,
    cadence: Cadence,
    evaluate: Callable,
    on_chunk: Callable,
    save_checkpoint: Callable,
    stop: StopRequest,
    deadline: Optional[float] = None,
) -> LoopEnd:
    """Run `chunk(state) -> (state, metrics)` until `iteration_of(state)` reaches `total`. After each
    chunk: `evaluate(state)` when the cadence (or the last chunk) says so, then `on_chunk(state,
    metrics, seconds, evaluation)` (returns True to stop here: a target reached), then
    `save_checkpoint(state)` when the cadence says so. `deadline` is a time.perf_counter() value."""
    evaluation = None
    try:
        while iteration_of(state) < total:
            if deadline is not None and time.perf_counter() > deadline:
                return LoopEnd(state, "deadline", evaluation)
            if stop.requested:  # at a chunk boundary, where the carry is whole
                return LoopEnd(state, "interrupted", evaluation)
            started = time.perf_counter()
            new_state, metrics = chunk(state)
            jax.block_until_ready(new_state)
            state, seconds = new_state, time.perf_counter() - started
            iteration = iteration_of(state)
            number = cadence.chunk_number(iteration)
            due = number % cadence.eval_every == 0 or iteration >= total
            if due:
                evaluation = evaluate(state)
            reached = on_chunk(state, metrics, seconds, evaluation if due else None)
            if number % cadence.checkpoint_every == 0:
                save_checkpoint(state)
            if reached:
                return LoopEnd(state, "target", evaluation)
    except KeyboardInterrupt:  # a second signal: the last completed chunk stands, if it still exists
        return LoopEnd(state if alive(state) else None, "interrupted", evaluation)
    return LoopEnd(state, "done", evaluation)


def alive(state) -> bool:
    """False when `state`'s arrays were donated to a chunk that was still running: the carry of the
    last completed chunk is gone, and the checkpoint on disk is what stands."""
    return not any(getattr(leaf, "is_deleted", lambda: False)() for leaf in jax.tree.leaves(state))


def starts_over(run_dir: Path, what: str = "run") -> bool:
    """Whether a resume of `run_dir` starts from the beginning: it stopped before its first
    checkpoint, so nothing was kept, and the same (deterministic) run starts over and ends as the
    uninterrupted one would. Refused when the folder holds neither a checkpoint nor a config.json
    (it never held this run). Which kept step a resume restores is the checkpoint module's."""
    ckpt_dir = Path(run_dir) / "checkpoints"
    if checkpoint.latest_step(ckpt_dir) is not None:
        return False
    if not (Path(run_dir) / "config.json").exists():
        raise FileNotFoundError(f"--resume: no checkpoint in {ckpt_dir} and no config.json in {run_dir}")
    print(f"{ckpt_dir}: no checkpoint yet; the {what} starts from the beginning", file=sys.stderr)
    return True
