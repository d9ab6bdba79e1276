"""Sim-to-"real" fidelity in the MOSEAC paper's metrics (ATE, DTW, control-output MAE and MSE).

The paper ran its MOSEAC policy on the real Limo and in simulation and reported ATE 0.036 m (all
trajectories combined into one), DTW 0.531, control-output MAE 0.002 and MSE 4.49e-5. We have no
robot: the "real robot" is the ground-truth simulator `envs/dynamics_pipeline/robot_sim.py` (floor friction
patches, a lagging motor with dead time, tracking noise), and the "sim" is the training env
(LimoEnv with the run's dynamics model, the bundled Transformer by default).

Both worlds drive the run's deterministic policy closed loop on the same tasks (the run's seeded
evaluation task set: same start pose, same goal):
- sim: LimoEnv's own step, through the evaluator's loop body (vtsrl.evaluation.advance_tasks);
- robot: the loop every robot figure uses (`envs.dynamics_pipeline.policy_drives.drive_one`): the
  robot's controller builds the observation from the tracked poses, the robot moves continuously,
  and a task is a success when it reaches the goal cleanly, judged on the driven path; it ends
  when the controller stops (goal reached, off the map) or at the env's step limit.

Definitions (the paper specifies none of them beyond the metric names):
- ATE: at every sim step time after the start (t_k, k >= 1) inside the overlap of the two episodes'
  durations, the robot's path is linearly interpolated between its recorded poses at t_k; ATE is the
  RMS of the Euclidean position differences over all tasks' matched points pooled into one set,
  as the paper combines all trajectories into one. The shared start point (difference 0 by
  construction) is left out.
- DTW: classic dynamic time warping of the two (x, y) point sequences (start and every step's end
  pose), Euclidean cost, steps (1,1), (1,0), (0,1). "total" is the summed cost along the optimal
  warping path; "per_pair" is that total over the path's length (mean distance per matched pair).
  The paper's 0.531 does not say which (nor its units), so both are reported, each for all tasks'
  sequences concatenated into one (the paper's way) and as the mean over tasks.
- Control output: the policy's outputs in robot units (duration s, V_target m/s, steering rad; fixed-
  rate SAC has no duration output), compared step k against step k over the common prefix of the
  two episodes of each task, all tasks and components pooled: MAE = mean |a_sim - a_robot|,
  MSE = mean (a_sim - a_robot)^2; per-component figures too.

    python -m experiments.paper.fidelity runs/moseac-s0 [--tasks 100] \
        [--out experiments/paper/results/fidelity.json]

The report goes to RUN/fidelity.json unless --out says where; an existing RUN/fidelity.json is
kept (the command stops and says so) unless --out names it.
"""

import argparse
import functools
from pathlib import Path

import jax
import numpy as np

from envs.dynamics_pipeline.policy_drives import drive_one
from envs.dynamics_pipeline.robot_sim import DEFAULT_ROBOT
from vtsrl.checkpoint import write_json_atomic
from vtsrl.evaluation import advance_tasks, start_tasks, task_set
from vtsrl.networks import deterministic_action
from vtsrl.onnx_evaluation import run_config, run_eval_env
from vtsrl.onnx_export import load_run
from vtsrl.policy import POLICY_FILE, actor_of, decode_action, unflatten

PAPER = {"ate_m": 0.036, "dtw": 0.531, "control_mae": 0.002, "control_mse": 4.49e-5}


# metrics (numpy, pure) ----------------------------------------------------------------------------


def _check_path(name, time, xy):
    time, xy = np.asarray(time, float), np.asarray(xy, float)
    if time.ndim != 1 or time.size < 1:
        raise ValueError(f"{name}_time must be a non-empty 1-D array, got shape {time.shape}")
    if xy.shape != (time.size, 2):
        raise ValueError(f"{name}_xy must have shape ({time.size}, 2) to match {name}_time, got {xy.shape}")
    if np.any(np.diff(time) <= 0):
        raise ValueError(f"{name}_time must be strictly increasing (every step has a positive duration)")
    return time, xy


def time_matched_differences(sim_time, sim_xy, real_time, real_xy) -> np.ndarray:
    """(k, 2) sim position minus the real path interpolated at the same time, at every sim step time
    after the first inside [real_time[0], min(sim end, real end)]."""
    sim_time, sim_xy = _check_path("sim", sim_time, sim_xy)
    real_time, real_xy = _check_path("real", real_time, real_xy)
    end = min(sim_time[-1], real_time[-1])
    at = (sim_time > sim_time[0]) & (sim_time >= real_time[0]) & (sim_time <= end)
    t = sim_time[at]
    real_at_t = np.stack([np.interp(t, real_time, real_xy[:, 0]), np.interp(t, real_time, real_xy[:, 1])], 1)
    return sim_xy[at] - real_at_t


def absolute_trajectory_error(differences) -> float:
    """RMS of the Euclidean norms of position differences, all tasks' (k_i, 2) arrays pooled."""
    pooled = np.concatenate([np.asarray(d, float).reshape(-1, 2) for d in differences])
    if pooled.size == 0:
        raise ValueError("differences: no matched points (the episodes do not overlap in time)")
    return float(np.sqrt(np.mean(np.sum(pooled**2, axis=1))))


def dtw(a, b) -> tuple[float, int]:
    """(total cost, warping-path length) of classic DTW between point sequences a (n, d), b (m, d)
    with Euclidean cost. Anti-diagonal sweep: every cell of diagonal i + j = k depends only on the
    two diagonals before it, so each is one vectorised step and memory stays O(n + m). Ties prefer
    the diagonal move, then (i-1, j), then (i, j-1)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    for name, s in (("a", a), ("b", b)):
        if s.ndim != 2 or s.shape[0] < 1:
            raise ValueError(f"dtw: {name} must be a non-empty (n, d) array, got shape {s.shape}")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"dtw: a and b must have the same point size, got {a.shape[1]} and {b.shape[1]}")
    n, m = len(a), len(b)
    inf = np.full(n, np.inf)
    cost_prev2, cost_prev = inf.copy(), inf.copy()  # diagonals k-2 and k-1, indexed by i
    len_prev2, len_prev = np.zeros(n, np.int64), np.zeros(n, np.int64)
    for k in range(n + m - 1):
        i = np.arange(max(0, k - m + 1), min(n - 1, k) + 1)
        local = np.linalg.norm(a[i] - b[k - i], axis=1)
        cost, length = inf.copy(), np.zeros(n, np.int64)
        if k == 0:
            cost[0], length[0] = local[0], 1
        else:
            has_up = i >= 1
            im1 = np.maximum(i - 1, 0)
            candidates = np.stack(
                [
                    np.where(has_up, cost_prev2[im1], np.inf),  # (i-1, j-1)
                    np.where(has_up, cost_prev[im1], np.inf),  # (i-1, j)
                    cost_prev[i],
                ]
            )  # (i, j-1); inf where j = 0 (not on diagonal k-1)
            lengths = np.stack([len_prev2[im1], len_prev[im1], len_prev[i]])
            best = np.argmin(candidates, axis=0)
            cols = np.arange(i.size)
            cost[i] = local + candidates[best, cols]
            length[i] = lengths[best, cols] + 1
        cost_prev2, cost_prev, len_prev2, len_prev = cost_prev, cost, len_prev, length
    return float(cost_prev[n - 1]), int(len_prev[n - 1])


def control_errors(sim_actions, real_actions) -> dict:
    """MAE and MSE of the policy's outputs, task by task over the common prefix of steps, pooled
    over tasks, steps and components (and per component). Each argument: list over tasks of (T_i, c)."""
    if len(sim_actions) != len(real_actions):
        raise ValueError(f"sim_actions has {len(sim_actions)} tasks, real_actions {len(real_actions)}")
    diffs = []
    for task, (s, r) in enumerate(zip(sim_actions, real_actions)):
        s, r = np.asarray(s, float), np.asarray(r, float)
        if s.ndim != 2 or r.ndim != 2 or s.shape[1] != r.shape[1]:
            raise ValueError(f"actions of task {task}: sim {s.shape} and real {r.shape} must be (T, c) with one c")
        steps = min(len(s), len(r))
        diffs.append(s[:steps] - r[:steps])
    pooled = np.concatenate(diffs)
    if pooled.size == 0:
        raise ValueError("actions: no common steps to compare")
    return {
        "mae": float(np.mean(np.abs(pooled))),
        "mse": float(np.mean(pooled**2)),
        "mae_per_component": np.mean(np.abs(pooled), axis=0).tolist(),
        "mse_per_component": np.mean(pooled**2, axis=0).tolist(),
        "steps": len(pooled),
    }


# rollouts ---------------------------------------------------------------------------------------


def load_policy(run_dir: Path, policy_file: str = POLICY_FILE):
    """-> (run config, evaluation env, meta, act) where act(obs (N, 49)) is the deterministic action
    in the env's [-1, 1] units, jitted."""

    config = run_config(run_dir)
    flat, meta = load_run(run_dir, policy_file)
    actor, params = actor_of(meta), unflatten(flat)
    act = jax.jit(lambda obs: deterministic_action(actor.apply(params, obs)[0]))
    return config, run_eval_env(config), meta, act


def robot_units(action, meta: dict) -> np.ndarray:
    """(N, c) env action in [-1, 1] -> the policy's outputs in robot units, clipped as the env clips."""

    return np.asarray(decode_action(np.clip(np.nan_to_num(np.asarray(action, np.float32)), -1.0, 1.0), meta))


def _durations(outputs, meta) -> np.ndarray:
    return (
        np.full(len(outputs), float(meta["fixed_duration"]))
        if meta["fixed_duration"] is not None
        else outputs[:, 0].astype(float)
    )


def _episodes(x, y, time, outputs, obs, steps, success, goals) -> list:
    """Per-task dicts from per-step (T, N) arrays recorded after each step; x, y, time include the
    start as row 0, outputs and obs are the ones each step acted on."""
    out = []
    for task in range(len(steps)):
        n = int(steps[task])
        out.append(
            {
                "time": time[: n + 1, task].astype(float),
                "xy": np.stack([x[: n + 1, task], y[: n + 1, task]], 1),
                "actions": outputs[:n, task],
                "obs": obs[:n, task],
                "steps": n,
                "success": bool(success[task]),
                "goal_index": int(goals[task]),
            }
        )
    return out


@functools.lru_cache(maxsize=8)
def _env_loop(env):
    """The evaluator's start and loop body, jitted once per env (drives of one env share them)."""

    return jax.jit(functools.partial(start_tasks, env)), jax.jit(functools.partial(advance_tasks, env))


def drive_env(env, meta, act, keys, goals) -> list:
    """The policy closed loop in the env (the evaluator's own loop body), per-task episodes."""
    start, step = _env_loop(env)
    tasks = start(keys, goals)
    pose = tasks.state.pipeline_state.pose
    xs, ys, ts, outs, observations = [np.asarray(pose.x)], [np.asarray(pose.y)], [np.zeros(len(goals))], [], []
    for _ in range(env.config.max_steps):
        if bool(np.all(np.asarray(tasks.ended))):
            break
        obs = tasks.state.obs
        action = act(obs)
        observations.append(np.asarray(obs))
        outs.append(robot_units(action, meta))
        tasks = step(tasks, action)
        pose = tasks.state.pipeline_state.pose
        xs.append(np.asarray(pose.x))
        ys.append(np.asarray(pose.y))
        ts.append(np.asarray(tasks.time, float))
    return _episodes(
        np.array(xs),
        np.array(ys),
        np.array(ts),
        np.array(outs),
        np.array(observations),
        np.asarray(tasks.steps),
        np.asarray(tasks.success) > 0.5,
        np.asarray(goals),
    )


class _RobotUnits:
    """An env-unit policy (obs -> action in [-1, 1]) with the interface the robot's controller
    drives: robot-unit actions and the run's timing."""

    def __init__(self, act, meta: dict):
        self._act, self.meta = act, meta
        self.d_min, self.d_max, self.fixed_duration = meta["d_min"], meta["d_max"], meta["fixed_duration"]

    def act(self, obs):
        return robot_units(self._act(obs), self.meta)


def drive_robot(env, meta, act, keys, goals, robot=None, seed: int = 0) -> list:
    """The policy on the ground-truth robot simulator from the env's start poses, driven by the
    one loop every robot figure uses (`policy_drives.drive_one`: the robot's controller, its
    continuous motion, the judge of the driven path), as per-task episodes: `success` is clean
    success on the driven path, positions and times are the tracked ones at each decision."""
    robot = DEFAULT_ROBOT if robot is None else robot
    rng = np.random.default_rng(seed)
    start = jax.vmap(env.reset_to_goal)(keys, goals).pipeline_state.pose  # same start noise as the env run
    policy, goal_xy = _RobotUnits(act, meta), np.asarray(env.goals, np.float64)
    episodes = []
    for i, goal in enumerate(np.asarray(goals)):
        begin = (float(start.x[i]), float(start.y[i]), float(start.theta[i]))
        drive = drive_one(policy, goal_xy[goal], rng, robot, env.arena, env.config.max_steps, start=begin)
        tracked = {round(p[0], 9): p for p in drive.poses}
        at = [tracked[round(c[0], 9)] for c in drive.commands]  # the pose each decision (and the stop) saw
        actions = np.asarray(drive.actions, np.float64).reshape(-1, 3)
        episodes.append({
            "time": np.asarray([p[0] for p in at]),
            "xy": np.asarray([p[1:3] for p in at]),
            "actions": actions[:, 1:] if meta["fixed_duration"] is not None else actions,
            "obs": np.asarray(drive.observations, np.float32).reshape(-1, env.observation_size),
            "steps": drive.decisions,
            "success": drive.clean,
            "goal_index": int(goal),
        })  # fmt: skip
    return episodes


# report -----------------------------------------------------------------------------------------


def fidelity_metrics(sim: list, real: list) -> dict:
    """The paper's four metrics (and their variants, see the module docstring) of paired episodes."""
    if len(sim) != len(real) or not sim:
        raise ValueError(f"sim and real must hold the same non-zero number of episodes, got {len(sim)} and {len(real)}")
    differences = [time_matched_differences(s["time"], s["xy"], r["time"], r["xy"]) for s, r in zip(sim, real)]
    combined_total, combined_len = dtw(np.concatenate([s["xy"] for s in sim]), np.concatenate([r["xy"] for r in real]))
    per_task = [dtw(s["xy"], r["xy"]) for s, r in zip(sim, real)]
    control = control_errors([s["actions"] for s in sim], [r["actions"] for r in real])
    return {
        "ate_m": absolute_trajectory_error(differences),
        "ate_matched_points": int(sum(len(d) for d in differences)),
        "dtw_combined_total_m": combined_total,
        "dtw_combined_per_pair_m": combined_total / combined_len,
        "dtw_task_mean_total_m": float(np.mean([t for t, _ in per_task])),
        "dtw_task_mean_per_pair_m": float(np.mean([t / n for t, n in per_task])),
        "control_mae": control["mae"],
        "control_mse": control["mse"],
        "control_mae_per_component": control["mae_per_component"],
        "control_mse_per_component": control["mse_per_component"],
        "control_steps": control["steps"],
    }


def _summary(episodes: list) -> dict:
    solved = [e for e in episodes if e["success"]]
    return {
        "tasks": len(episodes),
        "success_rate": len(solved) / len(episodes),
        "steps_mean": float(np.mean([e["steps"] for e in episodes])),
        "time_mean_s": float(np.mean([e["time"][-1] for e in episodes])),
    }


def run_fidelity(run_dir, num_tasks=None, policy_file: str = POLICY_FILE, seed: int = 0, robot=None) -> dict:
    run_dir = Path(run_dir)
    config, env, meta, act = load_policy(run_dir, policy_file)
    num_tasks = num_tasks or config.eval_tasks
    keys, goals = task_set(config.eval_seed, num_tasks, env.num_goals)
    sim = drive_env(env, meta, act, keys, goals)
    real = drive_robot(env, meta, act, keys, goals, robot, seed)
    components = (
        ["V_target", "steering"] if meta["fixed_duration"] is not None else ["duration", "V_target", "steering"]
    )
    return {
        "run": str(run_dir),
        "algorithm": meta["algo"],
        "policy_file": policy_file,
        "dynamics": config.dynamics,
        "eval_seed": config.eval_seed,
        "tasks": num_tasks,
        "noise_seed": seed,
        "control_components": components,
        "sim": _summary(sim),
        "robot": _summary(real),
        "metrics": fidelity_metrics(sim, real),
        "paper": PAPER,
    }


def markdown(report: dict) -> str:
    m, p = report["metrics"], report["paper"]
    rows = [
        ("ATE (m), all tasks pooled", f"{m['ate_m']:.4f}", f"{p['ate_m']}"),
        ("DTW, concatenated, total (m)", f"{m['dtw_combined_total_m']:.3f}", f"{p['dtw']} (unspecified)"),
        ("DTW, concatenated, per matched pair (m)", f"{m['dtw_combined_per_pair_m']:.4f}", f"{p['dtw']} (unspecified)"),
        ("DTW, mean over tasks, total (m)", f"{m['dtw_task_mean_total_m']:.3f}", ""),
        ("control output MAE", f"{m['control_mae']:.4g}", f"{p['control_mae']}"),
        ("control output MSE", f"{m['control_mse']:.4g}", f"{p['control_mse']:.3g}"),
    ]
    s, r = report["sim"], report["robot"]
    lines = [
        (
            f"{report['algorithm']} ({report['run']}), {report['tasks']} tasks: sim success {s['success_rate']:.0%} "
            f"({s['steps_mean']:.2f} steps, {s['time_mean_s']:.3f} s per task), robot success "
            f"{r['success_rate']:.0%} ({r['steps_mean']:.2f} steps, {r['time_mean_s']:.3f} s)"
        ),
        "",
        "| metric | ours (env vs robot_sim) | paper (sim vs real Limo) |",
        "|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    per = ", ".join(f"{n} {v:.4g}" for n, v in zip(report["control_components"], m["control_mae_per_component"]))
    lines += ["", f"control MAE per output ({m['control_steps']} matched steps): {per}"]
    return "\n".join(lines)


def show_and_save(text: str, report: dict, out) -> None:
    """How the paper CLIs end: the table on stdout, the report as JSON at `out` if given (atomically)."""

    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out, report)
        print(f"wrote {out}")


DEFAULT_OUT = "fidelity.json"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.paper.fidelity",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("run", type=Path, help="run folder (config.json, policy.npz)")
    parser.add_argument("--tasks", type=int, default=None, help="evaluation tasks (default: the run's eval_tasks)")
    parser.add_argument("--policy", default=POLICY_FILE, help="policy file in the run folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the robot's tracking noise")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"write the report as JSON here (default: RUN/{DEFAULT_OUT}, if not there yet)",
    )
    args = parser.parse_args(argv)
    if args.tasks is not None and args.tasks < 1:
        parser.error("--tasks must be >= 1")
    if args.out is None:
        args.out = args.run / DEFAULT_OUT
        if args.out.exists():
            parser.error(
                f"{args.out} exists (an earlier report); give --out PATH for a new file, "
                f"or --out {args.out} to replace it"
            )
    report = run_fidelity(args.run, args.tasks, args.policy, args.seed)
    show_and_save(markdown(report), report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
