"""A finished sweep's report: the table of mean +- std over seeds per value, the best value, and
results.md, results.csv, summary.json and the figures."""

import csv
from pathlib import Path

import numpy as np

from vtsrl import checkpoint
from vtsrl.config import Config
from vtsrl.sweep.plot import plot_final, plot_learning_curves
from vtsrl.sweep.spec import Sweep, format_value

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
