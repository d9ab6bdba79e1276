"""Run every registered benchmark and write one report.

    python -m benchmarks                 # all of them (make bench)
    python -m benchmarks --quick         # fewer sizes and repeats, for a smoke check
    python -m benchmarks --only env      # one (repeatable); --list names them
    python -m benchmarks --out benchmarks/results   # replace the committed report

Writes report.md (the markdown tables, also printed), report.json (the rows and the run's context:
machine, devices, load average, commit) and throughput.png (env steps/s against num_envs for every
row that has `series`, `num_envs` and `steps_per_s`) into a new folder, runs/bench-<time>/, unless
--out names one. The committed report in benchmarks/results/ is replaced only by naming it.

To add a benchmark: a function fn(quick: bool) -> {row: {column: scalar}} below, named in REGISTRY
(fn(quick, out) if it writes files of its own: out is the report's folder).
"""

import argparse
import datetime
import inspect
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"  # the committed report


def fresh_folder(stem: str) -> Path:
    """A new folder name under runs/, so that no default run replaces an earlier report."""
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"

def _env(quick):
    from benchmarks.bench_env import bench_env

    return bench_env(quick=quick)


def _dynamics(quick):
    from benchmarks.bench_dynamics import bench_dynamics

    kwargs = dict(env_counts=(256,), chunk_sizes=(None,), min_seconds=0.5) if quick else {}
    return dynamics_rows(bench_dynamics(**kwargs))


def _learner(quick):
    from benchmarks.bench_learner import bench_learner

    return bench_learner(quick)


def _sweep(quick):
    from benchmarks.bench_sweep import bench_sweep

    # the small-network setting always: the default networks' K runs take many minutes on 2 cores
    result = bench_sweep(quick=True)
    return {f"K={result['k']} sweep vs K sequential runs": {
        k: v for k, v in result.items() if isinstance(v, (int, float, str))}}


def _peer(quick):  # brax's own SAC beside ours, same task and budget
    from benchmarks.bench_brax_peer import bench_brax_peer

    # the one-goal task both learn within the budget, so that speed is compared at equal success
    return bench_brax_peer(quick, easy=True)


def _scaling(quick, out):  # memory and time vs num_envs, replay size, sweep width; also writes out/scaling.md
    from benchmarks.bench_scaling import bench_scaling

    return bench_scaling(quick, out=out)["rows"]


# name -> fn(quick) -> rows, in report order. Each imports its module when run, so a broken one is
# reported as failed without keeping the others from running.
REGISTRY = {"env": _env, "dynamics": _dynamics, "learner": _learner, "sweep": _sweep, "peer": _peer,
            "scaling": _scaling}


def dynamics_rows(result: dict) -> dict:
    """bench_dynamics' nested dict (see its docstring) as rows; unknown shapes are flattened."""
    known = {"matmul_gflops", "transformer_mflop_per_step", "transformer", "transformer_best", "mlp", "kinematic"}
    if not known <= set(result):
        return flatten(result)
    roofline = result["matmul_gflops"]
    rows = {"matmul roofline (dynamics run)": {"gflops": roofline,
                                               "transformer_mflop_per_step": result["transformer_mflop_per_step"]}}
    for n, best in result["transformer_best"].items():
        rows[f"transformer, {n} envs"] = {
            "series": "transformer (best chunk)", "num_envs": int(n), "steps_per_s": best["steps_per_s"],
            "steps_per_s_per_roofline_gflops": round(best["steps_per_s"] / roofline, 1),
            "roofline_fraction": best["roofline_fraction"], "variant": best.get("variant", best.get("chunk")),
            **{f"steps_per_s ({k})": v for k, v in result["transformer"].get(n, {}).items()}}
    for model, label in (("mlp", "mlp"), ("kinematic", "kinematic, actions drawn in the loop")):
        for n, rate in result[model].items():
            rows[f"{label}, {n} envs"] = {"series": label, "num_envs": int(n), "steps_per_s": rate,
                                          "steps_per_s_per_roofline_gflops": round(rate / roofline, 1)}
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


# --- the report ------------------------------------------------------------------------------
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
        lines += [f"| {name} | " + " | ".join(_fmt(row[c]) if c in row else "" for c in columns) + " |"
                  for name, row in group.items()]
        tables.append("\n".join(lines))
    return "\n\n".join(tables)


def _context() -> dict:
    import jax

    def git(*args):
        try:
            return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                                  cwd=Path(__file__).parent).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"), "cpu": cpu, "cores": os.cpu_count(),
        "python": platform.python_version(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()],
        "commit": git("rev-parse", "--short", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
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
    ax.set(xscale="log", yscale="log", xlabel="num_envs", ylabel="env steps / s",
           title="LimoEnv throughput (jit + lax.scan over vmap(step))")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv=None):
    parser = argparse.ArgumentParser(description="Run the benchmarks and write a report (default: a new "
                                                 "runs/bench-<time>/).")
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help=f"run only these (repeatable or comma-separated): {', '.join(REGISTRY)}")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default: a new runs/bench-<time>/; benchmarks/results replaces the "
                             "committed report)")
    parser.add_argument("--list", action="store_true", help="name the benchmarks and exit")
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(REGISTRY))
        return 0
    names = [n for item in args.only for n in item.split(",") if n] or list(REGISTRY)
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; known: {list(REGISTRY)}")

    args.out = args.out or fresh_folder("bench")
    args.out.mkdir(parents=True, exist_ok=True)
    context = _context()
    results, seconds, failed = {}, {}, {}
    for name in names:
        print(f"[benchmarks] running {name}{' (quick)' if args.quick else ''} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            fn = REGISTRY[name]
            wants_out = "out" in inspect.signature(fn).parameters
            results[name] = fn(args.quick, args.out) if wants_out else fn(args.quick)
        except Exception as error:  # one broken benchmark must not lose the others' figures
            failed[name] = f"{type(error).__name__}: {error}"
            print(f"[benchmarks] {name} failed: {failed[name]}", file=sys.stderr)
        seconds[name] = round(time.perf_counter() - start, 1)
    context.update(load_average_end=[round(x, 2) for x in os.getloadavg()], seconds=seconds, quick=args.quick,
                   failed=failed)

    drew = plot(results, args.out / "throughput.png")
    lines = [f"# Benchmark report ({context['date']})", "",
             f"{context['cpu']}, {context['cores']} cores; jax {context['jax']}, devices {context['devices']}; "
             f"commit {context['commit']}{' (dirty)' if context['dirty'] else ''}; "
             f"load average {context['load_average_start']} at start, {context['load_average_end']} at end"
             + ("; --quick" if args.quick else "") + ".",
             "Ratios are to the float32 matmul roofline measured in the same run (beside each figure).", ""]
    for name, rows in results.items():
        lines += [f"## {name} ({seconds[name]} s)", "", markdown_tables(rows), ""]
    for name, why in failed.items():
        lines += [f"## {name}: not run", "", why, ""]
    if drew:
        lines += ["![throughput](throughput.png)", ""]
    report = "\n".join(lines)
    (args.out / "report.md").write_text(report)
    (args.out / "report.json").write_text(json.dumps({"context": context, "results": results}, indent=2, default=str))
    print(report)
    print(f"[benchmarks] wrote {args.out}/report.md, report.json" + (", throughput.png" if drew else ""),
          file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
