"""Reproduce the paper's comparison on the clean task: MOSEAC, MOSEAC without alpha_max, SEAC, and
SAC at 10, 20 and 60 Hz, each over the same seeds and the same env-step budget, then the paper's
tables and figures from their final evaluations on the same 100 tasks; and a psi study of where
alpha_max binds.

    make paper ARGS=--quick          # the quick budget (see BUDGETS): a smoke test of the pipeline
    make paper                       # the full budget
    python -m experiments.paper.run --only seac sac_20hz   # some sweeps (two processes may split them)
    python -m experiments.paper.run --analyze   # tables and figures from finished sweeps only

Every algorithm trains as one vmapped sweep over its seeds (one compiled program); MOSEAC and
MOSEAC without alpha_max are one sweep over alpha_max = (3, none), since alpha_max is a traced
hyperparameter, and the psi study is one sweep over psi with the cap and one without. The sweeps
land in experiments/paper/sweeps/<budget>/<name>/ and resume where they stopped; a finished sweep's
evaluations, policies, metrics and timing are committed there (its checkpoints are not), so the
report can be drawn again from a clone. Tables, figures and the exact commands and configs go to
experiments/paper/results/<budget>/.
"""

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Optional

from experiments.paper.arms import BUDGETS, LABELS, SEEDS, TRAINING, clean_as_success  # noqa: F401 (LABELS, SEEDS: for callers)
from experiments.paper.report import write_report
from vtsrl.checkpoint import write_json_atomic
from vtsrl.config import Config, config_from_dict
from vtsrl.sweep import Sweep, run_sweep

HERE = Path(__file__).parent


def base_config(algo: str, overrides: dict, total_steps: int, extra=None):
    """The default Config of `make train` for this algo; `extra` overrides fields for every arm."""

    return Config(**{"algo": algo, "total_steps": total_steps, **overrides, **(extra or {})})


def command_line(budget: str) -> str:
    return f"python -m experiments.paper.run{' --quick' if budget == 'quick' else ''}"


def read_timing(runs_root: Path) -> dict:
    """{sweep name: training seconds over every call}, from each sweep folder's timing.json (one file
    per sweep, so sweeps trained by two processes at once do not overwrite each other's time)."""
    timing = {}
    for spec in TRAINING:
        path = runs_root / spec.name / "timing.json"
        if path.exists():
            timing[spec.name] = json.loads(path.read_text())["seconds"]
    return timing


def recorded_config(folder: Path) -> Config:
    """The config a sweep folder was trained with (its config.json)."""
    return config_from_dict(json.loads((folder / "config.json").read_text())["config"])


def check_same_config(folder: Path, config: Config, sweep: Optional[Sweep] = None) -> None:
    """A finished sweep stands for its arm only if it was trained with the arm's config (and swept
    field, values and seeds) today; one trained with another is neither reused nor overwritten."""
    recorded, wanted = recorded_config(folder).to_dict(), config.to_dict()
    if sweep is not None:
        swept = json.loads((folder / "config.json").read_text()).get("sweep", {})
        recorded.update({f"sweep {k}": swept.get(k) for k in ("field", "values", "seeds")})
        wanted.update({f"sweep {k}": v for k, v in sweep.to_dict().items()})
    differing = {k: (recorded.get(k), v) for k, v in wanted.items() if recorded.get(k) != v}
    if differing:
        fields = ", ".join(f"{k} = {old!r} (the arm now: {new!r})" for k, (old, new) in sorted(differing.items()))
        raise SystemExit(
            f"{folder} finished with another config: {fields}. Move it aside, or train into another root "
            "with --runs DIR, to train the arm as it is now"
        )


def train_all(budget: str, runs_root: Path, only=None, max_minutes=None, extra=None, progress=True) -> dict:
    """Run (or resume, or skip when finished) every training sweep; -> {name: seconds this call}.
    Each sweep's seconds are added to its timing.json as soon as it stops, interrupted or not."""

    seconds = {}
    started = time.perf_counter()
    for spec in TRAINING:
        name = spec.name
        if only and name not in only:
            continue
        folder = runs_root / name
        config = base_config(spec.algo, spec.overrides, spec.total_steps(budget), extra)
        sweep = Sweep(spec.field, tuple(v for v, _ in spec.arms), spec.seeds)
        if (folder / "summary.json").exists():
            check_same_config(folder, config, sweep)
            print(f"{name}: finished earlier ({folder})")
            continue
        left = None if max_minutes is None else max_minutes * 60 - (time.perf_counter() - started)
        if left is not None and left <= 0:
            break
        resume = (folder / "checkpoints").exists() and any((folder / "checkpoints").iterdir())
        print(f"{name}: {'resuming' if resume else 'training'} {len(sweep.runs)} runs in {folder}", flush=True)
        t0 = time.perf_counter()
        result = run_sweep(config, sweep, run_dir=folder, resume=resume, max_seconds=left, progress=progress)
        seconds[name] = time.perf_counter() - t0
        earlier = read_timing(runs_root).get(name, 0.0)
        write_json_atomic(folder / "timing.json", {"seconds": earlier + seconds[name]})
        if result.interrupted:
            raise KeyboardInterrupt
        if result.best is None:  # stopped by max_minutes
            break
    return seconds


def arm_runs(runs_root: Path) -> dict:
    """{arm: [(seed, evaluation with per_task, policy file, sweep folder)]} of the finished sweeps."""
    arms = {}
    for spec in TRAINING:
        folder = runs_root / spec.name
        if not (folder / "summary.json").exists():
            continue
        for path in sorted((folder / "evals").glob("run-*.json")):
            evaluation = json.loads(path.read_text())
            evaluation["per_task"] = clean_as_success(evaluation["per_task"])
            arm = dict((v, a) for v, a in spec.arms)[evaluation[spec.field]]
            arms.setdefault(arm, []).append((evaluation["seed"], evaluation, f"policies/{path.stem}.npz", folder))
    return {arm: sorted(runs, key=lambda r: r[0]) for arm, runs in arms.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--quick", action="store_true", help=f"the quick budget ({BUDGETS['quick']:,} env steps per run)"
    )
    parser.add_argument("--analyze", action="store_true", help="skip training: tables and figures from finished sweeps")
    parser.add_argument("--only", nargs="*", choices=[t.name for t in TRAINING], help="train only these sweeps")
    parser.add_argument(
        "--minutes", type=float, default=None, help="stop training after this much wall-clock (resumable)"
    )
    parser.add_argument(
        "--runs",
        type=Path,
        default=Path("experiments/paper/sweeps"),
        help="root of the sweep folders (default: experiments/paper/sweeps)",
    )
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
    arms = arm_runs(runs_root)
    if not arms:
        print(f"no finished sweeps under {runs_root}", file=sys.stderr)
        return 1
    timing = read_timing(runs_root)
    # each finished sweep's config as recorded when it trained, not as the arm is declared today
    configs = {
        t.name: {
            **recorded_config(runs_root / t.name).to_dict(),
            "swept": t.field,
            "values": [v for v, _ in t.arms],
            "seeds": list(t.seeds),
        }
        for t in TRAINING
        if (runs_root / t.name / "summary.json").exists()
    }
    write_report(out, arms, budget=budget, command=command_line(budget), configs=configs, timing=timing)
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
