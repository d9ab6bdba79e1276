"""The benchmark report's pieces: where reports go, rows from nested results, markdown tables, the
run's context (machine, devices, load, commit) and the throughput figure. Every benchmark module
and the `python -m benchmarks` entry point import them from here."""

import datetime
import os
import platform
import subprocess
import time
from pathlib import Path

import jax

RESULTS = Path(__file__).resolve().parent / "results"  # the committed report


def fresh_folder(stem: str) -> Path:
    """A new folder name under runs/, so that no default run replaces an earlier report."""
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def dynamics_rows(result: dict) -> dict:
    """bench_dynamics' nested dict (see its docstring) as rows; unknown shapes are flattened."""
    known = {"matmul_gflops", "transformer_mflop_per_step", "transformer", "transformer_best", "mlp", "kinematic"}
    if not known <= set(result):
        return flatten(result)
    roofline = result["matmul_gflops"]
    rows = {
        "matmul roofline (dynamics run)": {
            "gflops": roofline,
            "transformer_mflop_per_step": result["transformer_mflop_per_step"],
        }
    }
    for n, best in result["transformer_best"].items():
        rows[f"transformer, {n} envs"] = {
            "series": "transformer (best chunk)",
            "num_envs": int(n),
            "steps_per_s": best["steps_per_s"],
            "steps_per_s_per_roofline_gflops": round(best["steps_per_s"] / roofline, 1),
            "roofline_fraction": best["roofline_fraction"],
            "variant": best.get("variant", best.get("chunk")),
            **{f"steps_per_s ({k})": v for k, v in result["transformer"].get(n, {}).items()},
        }
    for model, label in (("mlp", "mlp"), ("kinematic", "kinematic, actions drawn in the loop")):
        for n, rate in result[model].items():
            rows[f"{label}, {n} envs"] = {
                "series": label,
                "num_envs": int(n),
                "steps_per_s": rate,
                "steps_per_s_per_roofline_gflops": round(rate / roofline, 1),
            }
    return rows


def flatten(result, prefix="") -> dict:
    """Any nested dict as rows: dicts of scalars become rows, scalars gather in one row."""
    rows, scalars = {}, {}
    for key, value in result.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and all(not isinstance(v, dict) for v in value.values()):
            rows[name] = dict(value)
        elif isinstance(value, dict):
            rows.update(flatten(value, f"{name} / "))
        else:
            scalars[key] = value
    if scalars:
        rows = {prefix.rstrip(" /") or "summary": scalars, **rows}
    return rows


def _fmt(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value).replace("|", "/")
    if value != value:  # NaN
        return "nan"
    if abs(value) >= 100:
        return f"{value:,.0f}"
    return f"{value:.4g}"


def markdown_tables(rows: dict) -> str:
    """One table per kind of row, in order of appearance: throughput rows (those with a `series`)
    share one, the others one per set of columns."""
    groups = {}
    for name, row in rows.items():
        groups.setdefault("series" if "series" in row else tuple(row), {})[name] = row
    tables = []
    for group in groups.values():
        columns = []
        for row in group.values():
            columns += [c for c in row if c not in columns]
        lines = ["| | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
        lines += [
            f"| {name} | " + " | ".join(_fmt(row[c]) if c in row else "" for c in columns) + " |"
            for name, row in group.items()
        ]
        tables.append("\n".join(lines))
    return "\n\n".join(tables)


def context() -> dict:
    def git(*args):
        try:
            return subprocess.run(
                ["git", *args], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
            ).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "commit": git("rev-parse", "--short", "HEAD"),
        "dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
    }


def plot(results: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {}
    for rows in results.values():
        for row in rows.values():
            if {"series", "num_envs", "steps_per_s"} <= set(row):
                series.setdefault(row["series"], []).append((row["num_envs"], row["steps_per_s"]))
    if not series:
        return False
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, points in series.items():
        points.sort()
        ax.plot(*zip(*points), marker="o", label=label)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="num_envs",
        ylabel="env steps / s",
        title="LimoEnv throughput (jit + lax.scan over vmap(step))",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
