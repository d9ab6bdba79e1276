"""The exported policy.onnx driving LimoEnv, closed loop, beside the JAX evaluation of the same
policy (`python -m train.onnx_runner --run runs/<run>` is its command line).

onnxruntime computes each action on the host, as on the robot; the env step stays jitted and the
tasks are batched, so one onnxruntime call serves every task at a step. The tasks are the run's
evaluation tasks (config.json's eval_seed and eval_tasks, normally 100) and the episode rules are
those of vtsrl.evaluation.make_evaluator, so success, energy and time are directly comparable with
the JAX evaluation of the same policy, which the runner also computes and compares against.
"""

from functools import partial
from pathlib import Path

import numpy as np

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.config import config_from_dict
from vtsrl.evaluation import advance_tasks, evaluation_env, make_evaluator, start_tasks, task_results, task_set
from vtsrl.onnx_export import ONNX_FILE, ExportError, load_run
from vtsrl.onnx_policy import OnnxPolicy
from vtsrl.policy import POLICY_FILE, actor_of, encode_action, unflatten
from vtsrl.run_files import RunFolderError, read_run_config

TIME_TOLERANCE_S = 1e-4  # float32 sums of up to 500 durations, in two different orders of rounding


def run_config(run_dir: Path):

    try:
        return config_from_dict(read_run_config(run_dir))
    except RunFolderError as error:
        raise ExportError(f"run folder {run_dir} is incomplete or damaged (the env and tasks come from it): {error}")


def run_eval_env(config):

    return evaluation_env(LimoEnv(env_config(config)))


def run_onnx(run_dir, onnx_path=None, num_tasks=None, eval_seed=None) -> dict:
    """-> per-task arrays (vtsrl.evaluation.task_results) of the ONNX policy, driven step by step
    through the evaluator's own loop body."""
    import jax
    import jax.numpy as jnp

    run_dir = Path(run_dir)
    onnx_path = Path(onnx_path) if onnx_path else run_dir / ONNX_FILE
    if not onnx_path.exists():
        raise ExportError(f"{onnx_path} does not exist: export it first (python -m train export --run {run_dir})")
    _, meta = load_run(run_dir)
    config = run_config(run_dir)
    num_tasks = num_tasks or config.eval_tasks
    eval_seed = config.eval_seed if eval_seed is None else eval_seed
    env = run_eval_env(config)
    keys, goals = task_set(eval_seed, num_tasks, env.num_goals)
    policy = OnnxPolicy(onnx_path)

    start, step = jax.jit(partial(start_tasks, env)), jax.jit(partial(advance_tasks, env))
    tasks = start(keys, goals)
    for _ in range(env.config.max_steps):
        if bool(jnp.all(tasks.ended)):
            break
        robot = policy.act(np.asarray(tasks.state.obs, np.float32))
        # back to the env's [-1, 1] action: LimoEnv decodes it to the same robot units again
        tasks = step(tasks, jnp.asarray(encode_action(robot, meta)))
    return {k: np.asarray(v) for k, v in task_results(tasks, goals).items()}


def run_jax(run_dir, num_tasks=None, eval_seed=None, policy_file: str = POLICY_FILE) -> dict:
    """-> per-task arrays of the JAX evaluation (make_evaluator) of the run's policy_file."""
    import jax

    run_dir = Path(run_dir)
    flat, meta = load_run(run_dir, policy_file)
    config = run_config(run_dir)
    env = run_eval_env(config)
    evaluate = make_evaluator(
        env,
        actor_of(meta),
        config.eval_seed if eval_seed is None else eval_seed,
        num_tasks or config.eval_tasks,
    )
    return {k: np.asarray(v) for k, v in jax.jit(evaluate)(unflatten(flat)).items()}


def compare(onnx_tasks: dict, jax_tasks: dict) -> list:
    """Per-task differences that matter (success, step count, time beyond float rounding); [] if none."""
    problems = []
    for i in range(len(jax_tasks["success"])):
        o, j = {k: v[i] for k, v in onnx_tasks.items()}, {k: v[i] for k, v in jax_tasks.items()}
        if (
            (o["success"] > 0.5) != (j["success"] > 0.5)
            or o["steps"] != j["steps"]
            or not abs(o["time"] - j["time"]) <= TIME_TOLERANCE_S
        ):
            problems.append(
                f"task {i} (goal {int(j['goal_index'])}): onnx success {o['success']:.0f}, "
                f"{o['steps']:.0f} steps, {o['time']:.4f} s; jax {j['success']:.0f}, "
                f"{j['steps']:.0f} steps, {j['time']:.4f} s"
            )
    return problems
