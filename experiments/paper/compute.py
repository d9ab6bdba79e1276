"""Compute per second of driving: how many decisions a policy takes, and what they cost in CPU.

The paper measured onboard CPU use on a Jetson Nano: MOSEAC 11.40 %, SAC at 10 Hz 16.80 %, SAC at
60 Hz 31.41 % (the whole ROS node; the "+-" it gives is unspecified). We have no robot, so we measure
the part that the policy's control rate decides, the policy's inference:

(a) actions per second of driving: total steps over total time (sum of durations) of the solved
    evaluation tasks (the run's seeded task set, the evaluator's own loop in LimoEnv; all tasks
    when none is solved, as vtsrl.evaluation.summarize_evaluation does).
(b) CPU time per second of driving of the exported ONNX policy (onnxruntime, one intra- and one
    inter-op thread, batch 1): a loop replays the decisions of the solved tasks, one after another
    (observations as recorded in the env), and each measurement window holds as many consecutive
    decisions as fill `--window-s` seconds of driving by their own durations. No sleeping: the
    robot would idle between decisions, and idle time costs no CPU, so CPU seconds spent over the
    driving seconds the window covers is the share of one core the policy needs,
    CPU-% = 100 * CPU s / driving s. Fixed-rate rows run the same network `hz` times per driving
    second (a SAC actor of the same hidden sizes differs only in 4 vs 6 outputs). Each row is
    `--windows` windows: mean, SD and SE over them. CPU time is time.process_time (this process,
    all threads).

The figure is "CPU-% of one core of this machine for the policy alone"; the paper's includes the
observation pipeline, ROS and the rest of the node on a much slower CPU, so only the ratios compare.

    python -m experiments.paper.compute runs/moseac-s0 [--sac-hz 10 60] \
        [--out experiments/paper/results/compute.json]
"""

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.paper.fidelity import drive_env, load_policy, show_and_save
from vtsrl.evaluation import task_set
from vtsrl.onnx_export import (
    ONNX_FILE,
    export_run,
    robot_session,  # the robot's session: one intra-op and one inter-op thread
)
from vtsrl.policy import POLICY_FILE

PAPER_CPU_PERCENT = {"moseac": 11.40, "sac_10hz": 16.80, "sac_60hz": 31.41}
PAPER_CPU_PLUS_MINUS = {"moseac": 0.12, "sac_10hz": 0.14, "sac_60hz": 1.47}  # unspecified (SD or SE)


# pure pieces ------------------------------------------------------------------------------------


def actions_per_second(steps, time_s, success) -> dict:
    """Total steps / total driving time over the solved tasks (all tasks if none is solved)."""
    steps, time_s, success = (np.asarray(a, float) for a in (steps, time_s, success))
    if not steps.shape == time_s.shape == success.shape or steps.ndim != 1 or steps.size == 0:
        raise ValueError(
            f"steps, time_s and success must be equal non-empty 1-D arrays, got "
            f"{steps.shape}, {time_s.shape}, {success.shape}"
        )
    solved = success > 0.5
    over = solved if solved.any() else np.ones_like(solved)
    total_time = time_s[over].sum()
    if not total_time > 0:
        raise ValueError("time_s: the tasks counted drove for no time")
    return {
        "actions_per_s": float(steps[over].sum() / total_time),
        "tasks": int(over.sum()),
        "over": "solved tasks" if solved.any() else "all tasks (none solved)",
        "steps": float(steps[over].sum()),
        "time_s": float(total_time),
    }


def windows_of_driving(durations, window_s: float, num_windows: int) -> list:
    """Consecutive decision indices (cycling through `durations`) for each window: a window takes
    decisions until their durations sum to at least window_s; the next window starts where it ended."""
    durations = np.asarray(durations, float)
    if durations.ndim != 1 or durations.size == 0 or np.any(durations <= 0):
        raise ValueError("durations must be a non-empty 1-D array of positive seconds")
    if not window_s > 0 or num_windows < 1:
        raise ValueError(f"window_s must be > 0 and num_windows >= 1, got {window_s} and {num_windows}")
    # enough laps of the schedule for every window, then cut by cumulative driving time
    # (each window overshoots by less than one decision, hence the 2 * max extra)
    laps = int(np.ceil(num_windows * (window_s + 2 * durations.max()) / durations.sum())) + 1
    elapsed = np.r_[0.0, np.cumsum(np.tile(durations, laps))]  # driving time before decision i
    windows, start = [], 0
    for _ in range(num_windows):
        # the first end whose driving since `start` reaches window_s (relative slack: float sums of 1/60)
        end = int(np.searchsorted(elapsed, elapsed[start] + window_s * (1 - 1e-9)))
        windows.append(np.arange(start, end) % durations.size)
        start = end
    return windows


def mean_sd_se(values) -> dict:
    values = np.asarray(values, float)
    sd = float(values.std(ddof=1)) if values.size > 1 else 0.0
    return {"mean": float(values.mean()), "sd": sd, "se": sd / np.sqrt(values.size), "n": int(values.size)}


def measure(infer, observations, durations, windows: list, clock=time.process_time) -> dict:
    """CPU-% per window (100 * clock seconds of the window's inferences / its driving seconds)."""
    feeds = [observations[i : i + 1] for i in range(len(observations))]
    percent, per_call = [], []
    for idx in windows:
        start = clock()
        for i in idx:
            infer(feeds[i])
        spent = clock() - start
        percent.append(100.0 * spent / float(np.sum(durations[idx])))
        per_call.append(spent / len(idx))
    return {
        "cpu_percent": mean_sd_se(percent),
        "cpu_us_per_inference": mean_sd_se(np.asarray(per_call) * 1e6),
        "decisions_per_window": mean_sd_se([len(i) for i in windows]),
    }


# measurement ------------------------------------------------------------------------------------


def onnx_infer(onnx_path):

    session = robot_session(str(onnx_path))
    return lambda obs: session.run(["action"], {"obs": obs})


def recorded_drive(run_dir, policy_file: str = POLICY_FILE, num_tasks=None) -> dict:
    """The policy's own decisions on the evaluation tasks: per-task steps, time and success, and the
    observations and durations of the solved tasks' decisions in order."""

    config, env, meta, act = load_policy(Path(run_dir), policy_file)
    keys, goals = task_set(config.eval_seed, num_tasks or config.eval_tasks, env.num_goals)
    return {"meta": meta, **decisions(drive_env(env, meta, act, keys, goals))}


def decisions(episodes: list) -> dict:
    """Per-task steps, time and success of fidelity.drive_env episodes, and the observations and
    durations of the solved tasks' decisions in order (all tasks' when none is solved)."""
    used = [e for e in episodes if e["success"]] or episodes
    return {
        "steps": [e["steps"] for e in episodes],
        "time_s": [float(e["time"][-1]) for e in episodes],
        "success": [e["success"] for e in episodes],
        "obs": np.concatenate([e["obs"] for e in used]).astype(np.float32),
        "durations": np.concatenate([np.diff(e["time"]) for e in used]),
    }


def exported_onnx(run_dir, onnx_path, workdir, policy_file: str = POLICY_FILE) -> Path:
    """The given ONNX file, else RUN/policy.onnx, else a fresh verified export into workdir (run folders
    stay untouched)."""

    if onnx_path is not None:
        if not Path(onnx_path).exists():
            raise FileNotFoundError(f"--onnx {onnx_path} does not exist")
        return Path(onnx_path)
    if policy_file == POLICY_FILE and (Path(run_dir) / ONNX_FILE).exists():
        return Path(run_dir) / ONNX_FILE
    out = Path(workdir) / ONNX_FILE
    export_run(run_dir, out, latency_calls=0, log=lambda *_: None, policy_file=policy_file)
    return out


def run_compute(
    run_dir,
    sac_hz=(10.0, 60.0),
    window_s: float = 60.0,
    num_windows: int = 30,
    onnx_path=None,
    num_tasks=None,
    warmup_calls: int = 200,
    policy_file: str = POLICY_FILE,
) -> dict:
    run_dir = Path(run_dir)
    drive = recorded_drive(run_dir, policy_file, num_tasks=num_tasks)
    meta = drive["meta"]
    rate = actions_per_second(drive["steps"], drive["time_s"], drive["success"])
    with tempfile.TemporaryDirectory() as workdir:
        onnx_file = exported_onnx(run_dir, onnx_path, workdir, policy_file)
        infer = onnx_infer(onnx_file)
        obs = drive["obs"]
        for i in range(warmup_calls):
            infer(obs[i % len(obs) : i % len(obs) + 1])
        schedules = [(f"{meta['algo']} (own durations)", drive["durations"], None)]
        schedules += [(f"fixed {hz:g} Hz, same network", np.full(len(obs), 1.0 / hz), hz) for hz in sac_hz]
        rows = []
        for name, durations, hz in schedules:
            windows = windows_of_driving(durations, window_s, num_windows)
            result = measure(infer, obs, durations, windows)
            rows.append(
                {
                    "name": name,
                    "hz": hz,
                    "decisions_per_driving_s": rate["actions_per_s"] if hz is None else float(hz),
                    **result,
                }
            )
    return {
        "run": str(run_dir),
        "algorithm": meta["algo"],
        "hidden_sizes": meta["hidden_sizes"],
        "onnx": "exported to a temporary file"
        if onnx_path is None and not (run_dir / "policy.onnx").exists()
        else str(onnx_file),
        "window_driving_s": window_s,
        "windows": num_windows,
        "clock": "time.process_time",
        "onnxruntime_threads": 1,
        "machine": {"processor": platform.processor() or platform.machine(), "python": platform.python_version()},
        "actions_per_second": rate,
        "rows": rows,
        "paper_jetson_nano_cpu_percent": PAPER_CPU_PERCENT,
        "paper_plus_minus": PAPER_CPU_PLUS_MINUS,
    }


def markdown(report: dict) -> str:
    r = report["actions_per_second"]
    lines = [
        (
            f"{report['algorithm']} ({report['run']}): {r['actions_per_s']:.3f} actions per second of driving "
            f"({r['steps']:.0f} steps in {r['time_s']:.2f} s over {r['tasks']} {r['over']})"
        ),
        "",
        (
            f"CPU per second of driving, ONNX policy {report['hidden_sizes']} at batch 1, one thread; "
            f"{report['windows']} windows of {report['window_driving_s']:g} s of driving: mean +- SD (SE)"
        ),
        "",
        "| schedule | decisions / s | CPU-% of one core | CPU us / inference | paper CPU-% (Jetson Nano, whole node) |",
        "|---|---|---|---|---|",
    ]
    paper = {
        None: PAPER_CPU_PERCENT["moseac"] if report["algorithm"] == "moseac" else None,
        10.0: PAPER_CPU_PERCENT["sac_10hz"],
        60.0: PAPER_CPU_PERCENT["sac_60hz"],
    }
    for row in report["rows"]:
        c, u = row["cpu_percent"], row["cpu_us_per_inference"]
        ref = paper.get(row["hz"])
        lines.append(
            f"| {row['name']} | {row['decisions_per_driving_s']:.2f} | {c['mean']:.5f} +- {c['sd']:.5f} "
            f"({c['se']:.5f}) | {u['mean']:.1f} +- {u['sd']:.1f} | {'' if ref is None else ref} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.paper.compute",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("run", type=Path, help="run folder (config.json, policy.npz)")
    parser.add_argument(
        "--sac-hz", type=float, nargs="*", default=[10.0, 60.0], help="fixed rates to run the same network at"
    )
    parser.add_argument("--window-s", type=float, default=60.0, help="seconds of driving per measurement window")
    parser.add_argument("--windows", type=int, default=30, help="measurement windows per schedule")
    parser.add_argument("--tasks", type=int, default=None, help="evaluation tasks (default: the run's eval_tasks)")
    parser.add_argument(
        "--onnx", type=Path, default=None, help="exported policy (default: RUN/policy.onnx, else a temporary export)"
    )
    parser.add_argument("--policy", default=POLICY_FILE, help="policy file in the run folder")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here")
    args = parser.parse_args(argv)
    if any(hz <= 0 for hz in args.sac_hz):
        parser.error("--sac-hz rates must be > 0")
    if args.window_s <= 0 or args.windows < 2:
        parser.error("--window-s must be > 0 and --windows >= 2 (an SD needs two)")
    report = run_compute(
        args.run, tuple(args.sac_hz), args.window_s, args.windows, args.onnx, args.tasks, policy_file=args.policy
    )
    show_and_save(markdown(report), report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
