"""Reproduce the paper's comparison (issue 8): MOSEAC, MOSEAC without alpha_max, SEAC, SAC at 20 Hz
and at 60 Hz, each over the same seeds and the same env-step budget, then the paper's tables and
figures from their final evaluations on the same 100 tasks.

    make paper ARGS=--quick          # the quick budget (see BUDGETS), under an hour on 2 cores
    make paper                       # the full budget
    python -m experiments.paper.run --quick --analyze   # tables and figures from finished runs only

Every algorithm trains as one vmapped sweep over its seeds (one compiled program); MOSEAC and
MOSEAC without alpha_max are one sweep over alpha_max = (3, none), since alpha_max is a traced
hyperparameter, and the same pair again at psi = 1e-2 (alpha_m rises 100x faster per check). The sweeps land in runs/paper/<budget>/<name>/ and resume where they stopped;
tables, figures and the exact commands and configs go to experiments/paper/results/<budget>/.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from vtsrl.evaluation import task_outcomes

HERE = Path(__file__).parent

# (sweep folder, algo, config overrides, swept field, its values -> arm names)
TRAINING = (
    ("moseac", "moseac", {}, "alpha_max", ((3.0, "moseac"), (None, "moseac_no_alpha_max"))),
    # With the paper's psi = 1e-4 and a trend check every k_update episodes, alpha_m needs 20,000
    # declining checks to reach alpha_max = 3, so the cap never binds at these budgets (the authors'
    # code checked on every env step: REFERENCE.md, known faults). psi = 1e-2 needs 200; the quick
    # budget has about 7 declining checks (alpha_m 1.07), so there the pair shows the rise only.
    ("moseac_psi1e-2", "moseac", {"psi": 1e-2}, "alpha_max",
     ((3.0, "moseac_psi1e-2"), (None, "moseac_psi1e-2_no_alpha_max"))),
    ("seac", "seac", {}, "psi", ((1e-4, "seac"),)),  # SEAC ignores psi: a one-value sweep over seeds
    ("sac_20hz", "sac", {"hz": 20.0}, "psi", ((1e-4, "sac_20hz"),)),
    ("sac_60hz", "sac", {"hz": 60.0}, "psi", ((1e-4, "sac_60hz"),)),
)
LABELS = {"moseac": "MOSEAC", "moseac_no_alpha_max": "MOSEAC without alpha_max",
          "moseac_psi1e-2": "MOSEAC psi 1e-2", "moseac_psi1e-2_no_alpha_max": "MOSEAC psi 1e-2 without alpha_max",
          "seac": "SEAC",
          "sac_20hz": "SAC 20 Hz", "sac_60hz": "SAC 60 Hz"}
# Equal env steps for every arm. The quick budget fits 21 runs in under an hour on the 2-core CPU.
# The full budget is where MOSEAC has mostly converged on this task: `make train ALGO=moseac` (same
# config) first passed 90 % eval success at 114,512 / 194,512 / 258,512 env steps (seeds 0-2; seed 0
# at 100 % from 210,512, never below 97 % after), while SEAC and SAC stay under 25 % from 200,000 to
# 580,000 (runs/issue5), so a longer budget would mostly buy MOSEAC's slower seeds.
BUDGETS = {"quick": 50_000, "full": 200_000}
# The psi = 1e-2 pair is in the quick budget only: it shows how fast alpha_m rises per check, which
# the quick budget does (7 declining checks by 50,000 env steps), and the cap needs 200 of them.
QUICK_ONLY = ("moseac_psi1e-2",)
SEEDS = (0, 1, 2)


def base_config(algo: str, overrides: dict, total_steps: int, extra=None):
    """The default Config of `make train` for this algo; `extra` overrides fields for every arm."""
    from vtsrl.config import Config

    return Config(**{"algo": algo, "total_steps": total_steps, **overrides, **(extra or {})})


def command_line(budget: str) -> str:
    return f"python -m experiments.paper.run{' --quick' if budget == 'quick' else ''}"


def read_timing(runs_root: Path) -> dict:
    """{sweep name: training seconds over every call}, from runs_root/timing.json."""
    path = runs_root / "timing.json"
    return json.loads(path.read_text()) if path.exists() else {}


def train_all(budget: str, runs_root: Path, only=None, max_minutes=None, extra=None, progress=True) -> dict:
    """Run (or resume, or skip when finished) every training sweep; -> {name: seconds this call}.
    Each sweep's seconds are added to runs_root/timing.json as soon as it stops, interrupted or not."""
    from vtsrl.checkpoint import write_json_atomic
    from vtsrl.sweep import Sweep, run_sweep

    seconds = {}
    started = time.perf_counter()
    for name, algo, overrides, field, values in TRAINING:
        if (only and name not in only) or (budget != "quick" and name in QUICK_ONLY):
            continue
        folder = runs_root / name
        if (folder / "summary.json").exists():
            print(f"{name}: finished earlier ({folder})")
            continue
        left = None if max_minutes is None else max_minutes * 60 - (time.perf_counter() - started)
        if left is not None and left <= 0:
            break
        config = base_config(algo, overrides, BUDGETS[budget], extra)
        sweep = Sweep(field, tuple(v for v, _ in values), SEEDS)
        resume = (folder / "checkpoints").exists() and any((folder / "checkpoints").iterdir())
        print(f"{name}: {'resuming' if resume else 'training'} {len(sweep.runs)} runs in {folder}", flush=True)
        t0 = time.perf_counter()
        result = run_sweep(config, sweep, run_dir=folder, resume=resume, max_seconds=left, progress=progress)
        seconds[name] = time.perf_counter() - t0
        timing = read_timing(runs_root)
        write_json_atomic(runs_root / "timing.json", {**timing, name: timing.get(name, 0.0) + seconds[name]})
        if result.interrupted:
            raise KeyboardInterrupt
        if result.best is None:  # stopped by max_minutes
            break
    return seconds


def clean_as_success(per_task: dict) -> dict:
    """Per-task lists with "success" the clean outcome and the plain one kept as "plain_success": the
    tables describe and pair clean successes (the task the paper counts as done)."""
    per_task = {k: np.asarray(v).tolist() for k, v in per_task.items()}
    per_task["plain_success"] = per_task["success"]
    per_task["success"] = task_outcomes(per_task)["clean"].astype(float).tolist()
    return per_task


def arm_runs(runs_root: Path) -> dict:
    """{arm: [(seed, evaluation with per_task, policy file, sweep folder)]} of the finished sweeps."""
    arms = {}
    for name, _, _, field, values in TRAINING:
        folder = runs_root / name
        if not (folder / "summary.json").exists():
            continue
        for path in sorted((folder / "evals").glob("run-*.json")):
            evaluation = json.loads(path.read_text())
            evaluation["per_task"] = clean_as_success(evaluation["per_task"])
            arm = dict((v, a) for v, a in values)[evaluation[field]]
            arms.setdefault(arm, []).append((evaluation["seed"], evaluation, f"policies/{path.stem}.npz", folder))
    return {arm: sorted(runs, key=lambda r: r[0]) for arm, runs in arms.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=f"the quick budget ({BUDGETS['quick']:,} env steps per run)")
    parser.add_argument("--analyze", action="store_true", help="skip training: tables and figures from finished sweeps")
    parser.add_argument("--only", nargs="*", choices=[t[0] for t in TRAINING], help="train only these sweeps")
    parser.add_argument("--minutes", type=float, default=None, help="stop training after this much wall-clock (resumable)")
    parser.add_argument("--runs", type=Path, default=Path("runs/paper"), help="root of the sweep folders")
    args = parser.parse_args(argv)
    budget = "quick" if args.quick else "full"
    runs_root, out = args.runs / budget, HERE / "results" / budget
    if not args.analyze:
        runs_root.mkdir(parents=True, exist_ok=True)
        try:
            train_all(budget, runs_root, args.only, args.minutes)
        except KeyboardInterrupt:
            print(f"interrupted: continue with `{command_line(budget)}`", file=sys.stderr)
            return 130
    from experiments.paper.report import write_report

    arms = arm_runs(runs_root)
    if not arms:
        print(f"no finished sweeps under {runs_root}", file=sys.stderr)
        return 1
    timing = read_timing(runs_root)
    configs = {name: {**base_config(algo, overrides, BUDGETS[budget]).to_dict(), "swept": field,
                      "values": [v for v, _ in values], "seeds": list(SEEDS)}
               for name, algo, overrides, field, values in TRAINING}
    write_report(out, arms, budget=budget, command=command_line(budget), configs=configs, timing=timing)
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
