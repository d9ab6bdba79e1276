"""Why SEAC is a little faster per task than MOSEAC, where the paper has MOSEAC faster: two
learners' holds and speeds on the comparison's 100 tasks, per goal, on the tasks both solved cleanly
(run against run), beside the time term each reward has (docs in experiments/paper/README.md).

    python -m experiments.paper.durations --runs runs/moseac-s0 runs/seac-s0 [--out DIR]
    # a sweep's run: FOLDER:policies/run-000.npz

Each policy drives the comparison's tasks (its config's eval_seed, 100) in its env twice: through
the evaluator (clean success per task) and through the evaluator's loop body step by step
(experiments.paper.fidelity.drive_env: every hold's D, speed and steering). The two are one loop, so
they must agree on every task's step count; a policy trained in an env that has changed since does
not reproduce its recorded evaluation, which is why this re-drives rather than reading old sweeps.
"""

import argparse
from pathlib import Path

import jax
import numpy as np

from envs.limo.map_data import GOALS
from experiments.paper.fidelity import drive_env, load_policy
from vtsrl.evaluation import make_task_runner, task_outcomes, task_set
from vtsrl.files import write_json_atomic
from vtsrl.policy import POLICY_FILE

HERE = Path(__file__).parent
SPEED = "speed_time_weighted_m_s"
NUM_TASKS = 100


def drives(spec: str) -> dict:
    """`FOLDER[:POLICY_FILE]` -> {"algo", "episodes" (per task), "clean" (per task), "d_max"}."""
    folder, _, policy = spec.partition(":")
    config, env, meta, act = load_policy(Path(folder), policy or POLICY_FILE)
    if meta["fixed_duration"] is not None:
        raise SystemExit(f"{spec}: holds a fixed D; durations compares policies that choose their holds")
    keys, goals = task_set(config.eval_seed, NUM_TASKS, env.num_goals)
    episodes = drive_env(env, meta, act, keys, goals)
    per_task = jax.device_get(make_task_runner(env, config.eval_seed, NUM_TASKS)(lambda _, s: act(s.obs), None))
    steps = np.asarray(per_task["steps"]).astype(int)
    if not np.array_equal(steps, [e["steps"] for e in episodes]):
        raise SystemExit(f"{spec}: the evaluator and the step-by-step loop disagree on the tasks' steps")
    clean = np.asarray(task_outcomes({k: np.asarray(v) for k, v in per_task.items()})["clean"], bool)
    return {"algo": meta["algo"], "episodes": episodes, "clean": clean, "d_max": float(meta["d_max"])}


def hold_stats(episodes: list, d_max: float) -> dict:
    """Pooled over the given episodes: holds per task, time per task, the holds' durations, the
    time-weighted commanded speed, and the first and last hold's length (start and arrival)."""
    d = np.concatenate([e["actions"][:, 0] for e in episodes]).astype(float)
    v = np.concatenate([e["actions"][:, 1] for e in episodes]).astype(float)
    return {
        "tasks": len(episodes),
        "holds_per_task": float(np.mean([e["steps"] for e in episodes])),
        "time_per_task_s": float(np.mean([e["actions"][:, 0].sum() for e in episodes])),
        "hold_mean_s": float(d.mean()),
        "hold_quartiles_s": [float(q) for q in np.quantile(d, [0.25, 0.5, 0.75])],
        "share_at_d_max": float(np.mean(d >= 0.98 * d_max)),
        "speed_time_weighted_m_s": float(np.sum(v * d) / np.sum(d)),
        "first_hold_s": float(np.mean([e["actions"][0, 0] for e in episodes])),
        "last_hold_s": float(np.mean([e["actions"][-1, 0] for e in episodes])),
    }


def study(specs: list) -> dict:
    """Hold statistics of each run over the tasks every run solved cleanly, pooled and per goal."""
    if len(set(specs)) < len(specs):
        raise SystemExit(f"--runs names a run twice: {' '.join(specs)}")
    runs = [drives(spec) for spec in specs]
    both = np.logical_and.reduce([r["clean"] for r in runs])
    if not both.any():
        raise SystemExit("no task was solved cleanly by every run: nothing to compare")
    result = {"runs": list(specs), "paired_tasks": int(both.sum()), "arms": {}, "per_goal": {}}
    for spec, run in zip(specs, runs):
        name = f"{run['algo']} ({spec})"
        chosen = [e for e, ok in zip(run["episodes"], both) if ok]
        result["arms"][name] = hold_stats(chosen, run["d_max"])
        for goal in sorted({e["goal_index"] for e in chosen}):
            per = [e for e in chosen if e["goal_index"] == goal]
            result["per_goal"].setdefault(str(goal), {})[name] = hold_stats(per, run["d_max"])
    result["clean_success"] = {name: float(r["clean"].mean()) for name, r in zip(result["arms"], runs)}
    return result


def markdown(result: dict, goals) -> str:
    a = result["arms"]
    names = list(a)
    lines = [
        "# MOSEAC against SEAC: holds and speeds on the tasks both solved cleanly",
        "",
        f"`python -m experiments.paper.durations --runs {' '.join(result['runs'])}`; {result['paired_tasks']} "
        f"of the {NUM_TASKS} tasks solved cleanly by every run (clean success: "
        + ", ".join(f"{n} {c:.2f}" for n, c in result["clean_success"].items())
        + ").",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    rows = (
        ("holds per task", "holds_per_task", "{:.2f}"),
        ("time per task (s)", "time_per_task_s", "{:.3f}"),
        ("hold, mean (s)", "hold_mean_s", "{:.3f}"),
        ("share of holds at D_max", "share_at_d_max", "{:.2f}"),
        ("speed, time-weighted (m/s)", "speed_time_weighted_m_s", "{:.3f}"),
        ("first hold (s)", "first_hold_s", "{:.3f}"),
        ("last hold (s)", "last_hold_s", "{:.3f}"),
    )
    for label, key, fmt in rows:
        lines.append(f"| {label} | " + " | ".join(fmt.format(a[n][key]) for n in names) + " |")
    q = " | ".join("{:.3f} / {:.3f} / {:.3f}".format(*a[n]["hold_quartiles_s"]) for n in names)
    lines.append(f"| hold quartiles (s) | {q} |")
    lines += ["", "Per goal (time per task s, holds per task, time-weighted speed m/s):", ""]
    lines += ["| goal | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for goal, per in result["per_goal"].items():
        cells = [
            "{:.3f} s, {:.2f}, {:.3f}".format(*(per[n][k] for k in ("time_per_task_s", "holds_per_task", SPEED)))
            for n in names
        ]
        lines.append(f"| {goals[int(goal)]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="run folders (FOLDER or FOLDER:POLICY_FILE)")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "durations")
    args = parser.parse_args(argv)
    if (args.out / "durations.json").exists():
        raise SystemExit(f"{args.out / 'durations.json'} exists: pass another --out")
    result = study(args.runs)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "durations.json", result)
    text = markdown(result, [f"({x:g}, {y:g})" for x, y in GOALS])
    (args.out / "durations.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
