"""Re-evaluate saved policies of run folders with the current evaluator, on the run's own 100
evaluation tasks or on fresh ones (another task seed and count: a policy that fits only the 100
tasks it was selected on shows here), beside the map-aware planner on the same tasks.

    python -m experiments.learnability.reevaluate runs/clean/moseac-s0 runs/clean/moseac-s1 \
        [--policy policy_best.npz] [--eval-seed 777 --tasks 400] [--planner]
"""

import argparse
from pathlib import Path

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.evaluation import summarize_evaluation
from vtsrl.onnx_evaluation import run_config, run_eval_env, run_jax
from vtsrl.planner import evaluate_planner
from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE


def reevaluate(run_dir: Path, policy_file: str, eval_seed=None, tasks=None) -> dict:
    return summarize_evaluation(
        run_jax(run_dir, tasks, eval_seed, policy_file=policy_file), run_eval_env(run_config(run_dir)).goals
    )


def _row(name: str, policy: str, e: dict) -> str:
    return (
        f"| {name} | {policy} | {e['tasks']} | **{e['clean_success_rate']:.2f}** | {e['clean_min_goal_success']:.2f} | "
        f"{e['energy_mean']:.2f} | {e['time_mean']:.3f} | {e['chord_clean_success_rate']:.2f} | "
        f"{e['plain_success_rate']:.2f} | {e['line_task_share']:.2f} |"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--policy", default=POLICY_FILE, help="policy file in each run folder")
    parser.add_argument("--eval-seed", type=int, default=None, help="task seed (default: the run's own)")
    parser.add_argument("--tasks", type=int, default=None, help="number of tasks (default: the run's own)")
    parser.add_argument("--planner", action="store_true", help="add the map-aware planner's row on the same tasks")
    args = parser.parse_args(argv)
    print(
        "| run | policy | tasks | clean success | min per-goal clean | energy (actions/clean task) | "
        "time (s/clean task) | clean on chords only | plain success | tasks touching a line |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run_dir in args.runs:
        policy = args.policy if (run_dir / args.policy).exists() else BEST_POLICY_FILE
        print(_row(f"`{run_dir}`", policy, reevaluate(run_dir, policy, args.eval_seed, args.tasks)), flush=True)
    if args.planner:
        config = run_config(args.runs[0])
        e = evaluate_planner(
            LimoEnv(env_config(config)),
            config.eval_seed if args.eval_seed is None else args.eval_seed,
            args.tasks or config.eval_tasks,
        )
        print(_row("map-aware planner", "-", e))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
