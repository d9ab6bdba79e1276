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

The package by job: `spec` (the sweep and its run configs), `plan` (the compiled programs and the
grouping to fit memory), `run` (training the groups), `report` and `plot` (the finished sweep's).
"""

from vtsrl.sweep.plan import (
    CARRIES_ALIVE,
    Programs,
    available_memory,
    carry_bytes,
    compiled_peak_bytes,
    fit_group_size,
    plan_groups,
    plan_sweep,
    programs,
    stack,
    static_config,
)
from vtsrl.sweep.report import best_value, summary_table, write_report
from vtsrl.sweep.run import SweepResult, default_sweep_dir, read_rows, run_sweep
from vtsrl.sweep.spec import Sweep, check_field, format_value, parse_value, run_configs

__all__ = [
    "CARRIES_ALIVE",
    "Programs",
    "Sweep",
    "SweepResult",
    "available_memory",
    "best_value",
    "carry_bytes",
    "check_field",
    "compiled_peak_bytes",
    "default_sweep_dir",
    "fit_group_size",
    "format_value",
    "parse_value",
    "plan_groups",
    "plan_sweep",
    "programs",
    "read_rows",
    "run_configs",
    "run_sweep",
    "stack",
    "static_config",
    "summary_table",
    "write_report",
]
