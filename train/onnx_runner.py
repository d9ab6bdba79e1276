"""`python -m train.onnx_runner --run runs/<run>`: the exported policy.onnx driving LimoEnv, closed
loop, compared task by task with the JAX evaluation of the same policy (vtsrl.onnx_evaluation)."""

import argparse
import sys
from pathlib import Path

from vtsrl.evaluation import summarize_evaluation
from vtsrl.onnx_evaluation import compare, run_config, run_eval_env, run_jax, run_onnx
from vtsrl.onnx_export import ONNX_FILE, ExportError
from vtsrl.policy import PolicyFileError


def main(argv=None) -> int:

    parser = argparse.ArgumentParser(
        prog="python -m train.onnx_runner", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, required=True, help="run folder, runs/<algo>-<time>")
    parser.add_argument("--onnx", type=Path, default=None, help=f"exported policy (default: RUN/{ONNX_FILE})")
    parser.add_argument("--tasks", type=int, default=None, help="evaluation tasks (default: the run's eval_tasks)")
    parser.add_argument("--no-compare", action="store_true", help="skip the JAX evaluation and the comparison")
    args = parser.parse_args(argv)
    try:
        onnx_tasks = run_onnx(args.run, args.onnx, args.tasks)
        jax_tasks = None if args.no_compare else run_jax(args.run, args.tasks)
        goals = run_eval_env(run_config(Path(args.run))).goals
    except (ExportError, PolicyFileError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    rows = [("onnx", summarize_evaluation(onnx_tasks, goals))]
    if jax_tasks is not None:
        rows.append(("jax", summarize_evaluation(jax_tasks, goals)))
    for name, s in rows:
        print(
            f"{name:>4}: {s['tasks']} tasks, clean success {s['clean_success_rate']:.2%} (plain "
            f"{s['plain_success_rate']:.2%}), energy {s['energy_mean']:.2f} actions/task, time {s['time_mean']:.3f} "
            "s/task (over the clean successes; nan when none is)"
        )
    if jax_tasks is None:
        return 0
    problems = compare(onnx_tasks, jax_tasks)
    if problems:
        print(f"MISMATCH on {len(problems)} task(s):\n  " + "\n  ".join(problems[:20]), file=sys.stderr)
        return 1
    print("onnx and jax agree on every task (success, steps, time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
