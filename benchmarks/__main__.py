"""Run every registered benchmark and write one report.

    python -m benchmarks                 # all of them (make bench)
    python -m benchmarks --quick         # fewer sizes and repeats, for a smoke check
    python -m benchmarks --only env      # one (repeatable); --list names them
    python -m benchmarks --out benchmarks/results   # replace the committed report

Writes report.md (the markdown tables, also printed), report.json (the rows and the run's context:
machine, devices, load average, commit) and throughput.png (env steps/s against num_envs for every
row that has `series`, `num_envs` and `steps_per_s`) into a new folder, runs/bench-<time>/, unless
--out names one. The committed report in benchmarks/results/ is replaced only by naming it.

To add a benchmark: a function fn(quick: bool) -> {row: {column: scalar}} in benchmarks/registry.py,
named in its REGISTRY (fn(quick, out) if it writes files of its own: out is the report's folder).
"""

import argparse
import inspect
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.registry import REGISTRY
from benchmarks.report import context as run_context
from benchmarks.report import fresh_folder, markdown_tables, plot


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Run the benchmarks and write a report (default: a new runs/bench-<time>/)."
    )
    parser.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help=f"run only these (repeatable or comma-separated): {', '.join(REGISTRY)}",
    )
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="report folder (default: a new runs/bench-<time>/; benchmarks/results replaces the committed report)",
    )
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
    context = run_context()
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
    context.update(
        load_average_end=[round(x, 2) for x in os.getloadavg()], seconds=seconds, quick=args.quick, failed=failed
    )

    drew = plot(results, args.out / "throughput.png")
    lines = [
        f"# Benchmark report ({context['date']})",
        "",
        f"{context['cpu']}, {context['cores']} cores; jax {context['jax']}, devices {context['devices']}; "
        f"commit {context['commit']}{' (dirty)' if context['dirty'] else ''}; "
        f"load average {context['load_average_start']} at start, {context['load_average_end']} at end"
        + ("; --quick" if args.quick else "")
        + ".",
        "Ratios are to the float32 matmul roofline measured in the same run (beside each figure).",
        "",
    ]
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
    print(
        f"[benchmarks] wrote {args.out}/report.md, report.json" + (", throughput.png" if drew else ""), file=sys.stderr
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
