"""How a final policy misses the tasks it does not solve cleanly: each such task driven again in the
env, with how it ended (a line or region touched, off the map, or out of steps), its closest
approach to the goal against the goal's radius, and, where it ran out of steps, the step from which
it stood still and the command it stood on; then the same tasks driven by the run's stochastic
policy (its actions drawn, as in training; the evaluation drives the mean), counting those it
reaches (plain success: reached, lines or not).

    python -m experiments.paper.missed_tasks experiments/paper/sweeps/full/sac_60hz \
        [--out experiments/paper/results/full/missed-sac_60hz.json]

Every run of the sweep folder (policies/run-*.npz with evals/run-*.json) is read; the tasks are the
run's own evaluation tasks (its seeded task set), the outcomes its recorded evaluation's.
"""

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.paper.fidelity import drive_env, load_policy, show_and_save
from vtsrl.evaluation import task_outcomes, task_set
from vtsrl.onnx_export import load_run
from vtsrl.policy import actor_of, unflatten

STILL_M = 1e-4  # a step that moves the robot less than this stands still
STILL_STEPS = 30  # ... and this many such steps in a row to the end is standing still


def still_from(xy: np.ndarray):
    """The first step from which every later step moves less than STILL_M, if at least STILL_STEPS
    steps are left after it; None when the robot moves to the end."""
    moving = np.linalg.norm(np.diff(xy, axis=0), axis=1) >= STILL_M
    if moving.size == 0:
        return None
    last_move = int(np.flatnonzero(moving)[-1]) + 1 if moving.any() else 0
    return last_move if moving.size - last_move >= STILL_STEPS else None


def sampled_policy(folder: Path, policy_file: str, key):
    """obs -> an action drawn from the run's stochastic policy (tanh of a Gaussian draw), each call
    with the next key split from `key`: the policy as it acts in training, not its mean."""
    flat, meta = load_run(folder, policy_file)
    actor, params = actor_of(meta), unflatten(flat)

    @jax.jit
    def draw(obs, key):
        mean, log_std = actor.apply(params, obs)[:2]
        return jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape))

    keys = {"next": key}

    def act(obs):
        keys["next"], now = jax.random.split(keys["next"])
        return draw(obs, now)

    return act


def how_it_ended(per_task: dict, task: int, max_steps: int) -> str:
    if per_task["line_steps"][task] > 0 or per_task.get("arc_line_steps", [0] * (task + 1))[task] > 0:
        return "touched a line"
    if per_task["success"][task] > 0.5:
        return "reached"  # clean is reached without a line: not a missed task
    return "out of steps" if per_task["steps"][task] >= max_steps else "ended early (off the map or a region)"


def missed(folder: Path, run: str) -> dict:
    """One run's missed tasks, each driven again in the env."""
    evaluation = json.loads((folder / "evals" / f"{run}.json").read_text())
    per_task = evaluation["per_task"]
    clean = task_outcomes(per_task)["clean"]
    config, env, meta, act = load_policy(folder, f"policies/{run}.npz")
    keys, goals = task_set(config.eval_seed, config.eval_tasks, env.num_goals)
    tasks = np.flatnonzero(~clean)
    out = {"run": run, "seed": evaluation["seed"], "tasks": len(clean), "missed": len(tasks), "per_task": []}
    if len(tasks) == 0:
        return out
    episodes = drive_env(env, meta, act, keys[tasks], goals[tasks])
    # the same tasks with the policy's own noise: whether the mean alone is what misses them
    sampled = drive_env(env, meta, sampled_policy(folder, f"policies/{run}.npz", jax.random.key(0)), keys[tasks],
                        goals[tasks])  # fmt: skip
    out["sampled_reached"] = int(sum(bool(e["success"]) for e in sampled))
    goal_xy = np.asarray(env.goals)
    for task, episode in zip(tasks, episodes):
        goal = int(episode["goal_index"])
        distance = np.linalg.norm(episode["xy"] - goal_xy[goal], axis=1)
        still = still_from(episode["xy"])
        out["per_task"].append({
            "task": int(task),
            "goal": [float(v) for v in goal_xy[goal]],
            "ended": how_it_ended(per_task, int(task), env.config.max_steps),
            "steps": int(episode["steps"]),
            "closest_m": float(distance.min()),
            "end_m": float(distance[-1]),
            "goal_radius_m": float(env.reach_radius(goal)),
            "still_from_step": still,
            "still_command": None if still is None else [float(v) for v in episode["actions"][-1]],
        })  # fmt: skip
    return out


def missed_tasks(folder: Path) -> dict:
    runs = sorted(p.stem for p in (folder / "evals").glob("run-*.json"))
    return {"sweep": str(folder), "runs": [missed(folder, run) for run in runs]}


HEADER = [
    "| run (seed) | missed of | goal | how it ended | closest to the goal (m) | goal radius (m) | "
    "stands still from step | command it stands on ([duration s,] V_target m/s, steering rad) | "
    "reached by the sampled policy (all its missed tasks) |",
    "|---|---|---|---|---|---|---|---|---|",
]


def markdown(report: dict) -> str:
    title = f"{report['sweep']}: the tasks each final policy does not solve cleanly"
    return "\n".join([title, ""] + HEADER + rows(report["runs"]))


def rows(runs: list, label: str = "") -> list:
    """Table rows of missed tasks grouped by run, goal and ending; `label` (an arm's name) leads each."""
    lines = []
    for run in runs:
        name = f"{label} {run['run']} ({run['seed']})".strip()
        groups = {}
        for t in run["per_task"]:
            groups.setdefault((tuple(t["goal"]), t["ended"]), []).append(t)
        if not groups:
            lines.append(f"| {name} | 0 of {run['tasks']} | | | | | | | |")
        for (goal, ended), tasks in groups.items():
            closest = [t["closest_m"] for t in tasks]
            still = [t["still_from_step"] for t in tasks if t["still_from_step"] is not None]
            commands = [t["still_command"] for t in tasks if t["still_command"] is not None]
            lines.append(
                f"| {name} | {len(tasks)} of {run['tasks']} | ({goal[0]:g}, {goal[1]:g}) | "
                f"{ended} | {min(closest):.3f}-{max(closest):.3f} | {tasks[0]['goal_radius_m']:g} | "
                + (f"{min(still)}-{max(still)}" if still else "--")
                + " | "
                + (", ".join(f"{v:.3f}" for v in np.mean(commands, axis=0)) + " (mean)" if commands else "--")
                + f" | {run['sampled_reached']} of {run['missed']} |"
            )
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="a finished sweep folder (evals/ and policies/)")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here")
    args = parser.parse_args(argv)
    if not (args.sweep / "evals").is_dir():
        parser.error(f"sweep: {args.sweep} has no evals/ folder (a finished sweep folder is needed)")
    report = missed_tasks(args.sweep)
    show_and_save(markdown(report), report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
