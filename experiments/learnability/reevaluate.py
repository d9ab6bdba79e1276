"""Re-evaluate saved policies of run folders on the fixed 100 tasks with the current evaluator
(which also counts the tasks that touched a line), e.g. for runs made before it counted them.

    python -m experiments.learnability.reevaluate runs/issue5/moseac-s0 runs/issue5/moseac-s1 [--policy policy_best.npz]
"""

import argparse
import json
from pathlib import Path


def reevaluate(run_dir: Path, policy_file: str) -> dict:
    import jax

    from envs.limo import LimoEnv
    from vtsrl.algorithms import env_config
    from vtsrl.config import config_from_dict
    from vtsrl.evaluation import make_evaluator, summarize_evaluation
    from vtsrl.networks import Actor
    from vtsrl.policy import read_policy, unflatten

    config = config_from_dict(json.loads((run_dir / "config.json").read_text())["config"])
    flat, meta = read_policy(run_dir / policy_file)
    env = LimoEnv(env_config(config))
    evaluate = make_evaluator(env, Actor(tuple(meta["hidden_sizes"]), int(meta["action_size"])),
                              config.eval_seed, config.eval_tasks)
    return summarize_evaluation(jax.jit(evaluate)(unflatten(flat)), env.goals)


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
