"""A sweep's evaluation, vmapped over its runs against run by run (what `vtsrl.sweep` does), on a
finished sweep's policies, timed in turn in one process.

    python -m benchmarks.sweep_evaluation experiments/paper/sweeps/previous-env/psi_alpha_max [--repeats 2]

Vmapped, the evaluation loop steps every run until the slowest task of any run has ended (the
500-step limit, where one task of one run stalls); run by run, each run stops with its own tasks.
Prints the seconds of each, each run's longest task, and whether the two agree with the single
run's evaluator on every task (verdicts, steps, times, returns).
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.roofline import Roofline
from vtsrl.config import config_from_dict
from vtsrl.evaluation import make_evaluator
from vtsrl.policy import read_policy, unflatten
from vtsrl.run_files import read_run_config
from vtsrl.sweep import programs as sweep_programs
from vtsrl.sweep import static_config


def compare(sweep_dir: Path, repeats: int = 2) -> dict:
    config = config_from_dict(read_run_config(sweep_dir))
    files = sorted((sweep_dir / "policies").glob("run-*.npz"))
    params = jax.tree.map(lambda *x: jnp.stack(x), *[unflatten(read_policy(f)[0]) for f in files])
    sweep = sweep_programs(static_config(config))
    evaluator = make_evaluator(sweep.learner.env, sweep.learner.sac.actor, config.eval_seed, config.eval_tasks)
    programs = {"vmapped": jax.jit(jax.vmap(evaluator)), "run by run": sweep.evaluate}
    results = {name: jax.device_get(f(params)) for name, f in programs.items()}  # compile, warm up
    single = jax.jit(evaluator)
    alone = [jax.device_get(single(jax.tree.map(lambda x: x[j], params))) for j in range(len(files))]
    agree = {
        name: all(np.array_equal(r[k][j], alone[j][k]) for j in range(len(files)) for k in alone[j])
        for name, r in results.items()
    }
    roofline = Roofline()
    seconds = {name: [] for name in programs}
    rates = []
    for _ in range(repeats):
        for name, f in programs.items():
            start = time.perf_counter()
            jax.block_until_ready(f(params))
            seconds[name].append(time.perf_counter() - start)
            rates.append(roofline.sample())
    return {
        "sweep": str(sweep_dir),
        "runs": len(files),
        "tasks_per_run": config.eval_tasks,
        "longest_task_steps_per_run": np.asarray(results["run by run"]["steps"]).max(axis=1).tolist(),
        "seconds": seconds,
        "median_seconds": {name: statistics.median(s) for name, s in seconds.items()},
        "vmapped_over_run_by_run": statistics.median(seconds["vmapped"]) / statistics.median(seconds["run by run"]),
        "bit_equal_to_the_single_run": agree,
        "roofline_gflops": statistics.median(rates),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="a finished sweep's folder (config.json, policies/)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="write the result as JSON here too")
    args = parser.parse_args(argv)
    result = compare(args.sweep_dir, args.repeats)
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
