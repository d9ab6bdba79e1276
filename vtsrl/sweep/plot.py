"""A sweep's figures: learning curves (mean +- std over seeds per value) and the final figures
against the swept value."""

import math
import warnings
from pathlib import Path

import numpy as np

from vtsrl.sweep.spec import Sweep, format_value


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
