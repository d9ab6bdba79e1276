"""Re-evaluate saved policies of run folders on the fixed 100 tasks with the current evaluator
(which also counts the tasks that touched a line), e.g. for runs made before it counted them.

    python -m experiments.learnability.reevaluate runs/issue5/moseac-s0 runs/issue5/moseac-s1 [--policy policy_best.npz]
"""

import argparse
from pathlib import Path


def reevaluate(run_dir: Path, policy_file: str) -> dict:
    from train.onnx_runner import run_eval_env, run_config, run_jax
    from vtsrl.evaluation import summarize_evaluation

    return summarize_evaluation(run_jax(run_dir, policy_file=policy_file), run_eval_env(run_config(run_dir)).goals)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--policy", default="policy.npz", help="policy file in each run folder")
    args = parser.parse_args(argv)
    print("| run | policy | success | min per-goal | energy | time (s) | tasks touching a line | solved tasks touching a line |")
    print("|---|---|---|---|---|---|---|---|")
    for run_dir in args.runs:
        policy = args.policy if (run_dir / args.policy).exists() else "policy_best.npz"
        e = reevaluate(run_dir, policy)
        print(f"| `{run_dir}` | {policy} | {e['success_rate']:.2f} | {e['min_goal_success']:.2f} | "
              f"{e['energy_mean']:.2f} | {e['time_mean']:.3f} | {e['line_task_share']:.2f} | "
              f"{e['solved_line_task_share']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
