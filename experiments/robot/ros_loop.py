"""Step 4 of the workflow through ROS 2: the exported policy drives the simulated robot over DDS, the
policy node (`train/ros_node.py`) and the robot node (`train/robot_node.py`) each in a process of
its own, in real time, one drive per start.

    python -m experiments.robot.ros_loop --policy runs/<run>/policy.onnx --out runs/drive-2 \\
        [--robot default|shifted|FILE] [--tasks-per-goal 1] [--seed 0]

What `python -m train dynamics drive` prints, from the nodes: clean success (judged on the robot
node's true path, as that command judges its own drives), where the drives stopped, commands and
time; and what only a real loop shows: how long each command was held at the robot against the D
the policy asked for, and the decision latency from the pose the policy acted on to the command.
The drives, as the policy node recorded them (`record:=`), are joined into one bag at --out, which
`make finetune DATA=` reads as it is. Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and ROS_LOCALHOST_ONLY=1 (traffic on this machine) and a ROS_DOMAIN_ID of its own run.
"""

import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from envs.dynamics_pipeline import bags, policy_drives, recording, robot_sim
from envs.limo.arena import resolve_arena
from train.ros_common import LOCALHOST_ENV


def ros_env(domain: int) -> dict:
    return {**os.environ, **LOCALHOST_ENV, "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1"}


def node_command(module: str, **parameters) -> list:
    args = [sys.executable, "-m", module, "--ros-args"]
    for name, value in parameters.items():
        args += ["-p", f"{name}:={value}"]
    return args


def _lines(path: Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def _wait_for(predicate, timeout: float, what: str, process=None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"{what}: the process ended first (exit {process.returncode})")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout} s")
        time.sleep(0.05)


def drive_through_nodes(policy: str, goal, start, robot: str, workdir: Path, domain: int, arena_name: str = "paper",
                        timeout: float = 90.0) -> dict:  # fmt: skip
    """One drive: the robot node at `start` (x, y, heading), the policy node toward `goal`; -> the
    drive (policy_drives.Drive), its holds and latencies, the processes' ids and environments."""
    workdir.mkdir(parents=True, exist_ok=True)
    robot_log, decisions, bag = workdir / "robot.jsonl", workdir / "decisions.jsonl", workdir / "bag"
    env = ros_env(domain)
    robot_proc = subprocess.Popen(
        node_command("train.robot_node", robot=robot, map=arena_name, start_x=start[0], start_y=start[1],
                     start_heading=start[2], log=robot_log),
        env=env, stdout=subprocess.DEVNULL, stderr=open(workdir / "robot.err", "w"),
    )  # fmt: skip
    processes = {}
    try:
        _wait_for(lambda: robot_log.exists() and robot_log.stat().st_size > 0, 30.0, "the robot node's first pose",
                  robot_proc)  # fmt: skip
        policy_proc = subprocess.Popen(
            node_command("train.ros_node", policy=policy, goal_x=float(goal[0]), goal_y=float(goal[1]),
                         log=decisions, record=bag, map=arena_name),
            env=env, stdout=subprocess.DEVNULL, stderr=open(workdir / "policy.err", "w"),
        )  # fmt: skip
        processes = {"robot": robot_proc.pid, "policy": policy_proc.pid}
        environments = {name: _environment(pid) for name, pid in processes.items()}
        try:
            policy_proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            policy_proc.terminate()
            policy_proc.wait(10)
    finally:
        robot_proc.terminate()
        robot_proc.wait(10)
    return {**judged(goal, _lines(robot_log), _lines(decisions), bag, resolve_arena(arena_name)),
            "environments": environments, "processes": processes}  # fmt: skip


def _environment(pid: int, timeout: float = 10.0) -> dict:
    """The ROS variables a running process holds (read from /proc, where there is one), once it
    runs the node (its command line has --ros-args): between fork and exec /proc shows the
    parent's environment."""
    deadline = time.monotonic() + timeout
    try:
        while b"--ros-args" not in Path(f"/proc/{pid}/cmdline").read_bytes() and time.monotonic() < deadline:
            time.sleep(0.01)
        raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return {}
    pairs = dict(item.decode().split("=", 1) for item in raw if b"=" in item)
    return {k: v for k, v in pairs.items() if k.startswith("ROS_")}


def judged(goal, robot_log: list, decisions: list, bag: Path, arena) -> dict:
    """The drive from the two nodes' logs: its path (the robot's true poses from the first command to
    the stop's arrival) judged as `dynamics drive` judges one, each hold at the robot against the
    D asked for, and the decision latencies."""
    arrivals = [(r["t"], r["command"]) for r in robot_log if "command" in r]
    poses = [(r["t"], r["pose"]) for r in robot_log if "pose" in r]
    asked = [d for d in decisions if "hold" in d]
    stop = next((d["stop"] for d in decisions if "stop" in d), "no stop logged")
    begin = arrivals[0][0] if arrivals else math.inf
    end = arrivals[-1][0] if arrivals else -math.inf
    path = [(p["x"], p["y"]) for t, p in poses if begin <= t <= end] or [(p["x"], p["y"]) for _, p in poses[:1]]
    touched = any(policy_drives._touches_a_line(a, b, arena) for a, b in zip(path[:-1], path[1:]))
    held = np.diff([t for t, _ in arrivals])  # each command's hold at the robot, to the next arrival
    # the last decision's hold ends early where the robot stopped on a pose (goal reached, off the map)
    full = min(len(asked) - 1, len(held)) if stop in ("goal reached", "left the map") else min(len(asked), len(held))
    hold_errors = [float(held[k] - asked[k]["hold"]) for k in range(full)]
    recorded = bags.read_recording(bag) if bag.exists() else recording.Recording(np.zeros((0, 5)), np.zeros((0, 3)))
    drive = policy_drives.Drive(
        goal=tuple(map(float, goal)), reason=stop, clean=stop == "goal reached" and not touched, decisions=len(asked),
        seconds=float(end - begin) if arrivals else 0.0, poses=[tuple(p) for p in recorded.poses],
        commands=[tuple(c) for c in recorded.commands], path=path,
    )  # fmt: skip
    return {"drive": drive, "hold_errors_s": hold_errors, "latencies_s": [d["pose_to_command_s"] for d in asked]}


def starts(arena, count: int, seed: int) -> list:
    """`count` starts at the map's start with its noise, as `dynamics drive` draws them."""
    rng = np.random.default_rng(seed)
    noise, h = arena.start_noise, robot_sim.START_HEADING_NOISE
    return [(*(np.asarray(arena.start) + rng.uniform(-noise, noise, 2)).tolist(), float(rng.uniform(-h, h)))
            for _ in range(count)]  # fmt: skip


def run(policy: str, robot: str, tasks_per_goal: int, seed: int, out=None, arena_name: str = "paper") -> dict:
    arena = resolve_arena(arena_name)
    goals = [g for g in arena.goals for _ in range(tasks_per_goal)]
    domain = random.Random(os.getpid()).randint(1, 100)
    results = []
    with tempfile.TemporaryDirectory(prefix="vtsrl-ros-") as tmp:
        for k, (goal, begin) in enumerate(zip(goals, starts(arena, len(goals), seed))):
            results.append(
                drive_through_nodes(policy, goal, begin, robot, Path(tmp) / f"drive-{k}", domain, arena_name)
            )
        drives = [r["drive"] for r in results]
        if out is not None:
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            bags.write_recording(out, policy_drives.recording_of(drives))
    return {"drives": drives, **figures(results)}


def figures(results: list) -> dict:
    errors = np.abs(np.concatenate([r["hold_errors_s"] for r in results] or [[]]))
    latencies = np.concatenate([r["latencies_s"] for r in results] or [[]])
    return {
        **policy_drives.summary([r["drive"] for r in results]),
        "hold_error_median_s": float(np.median(errors)) if errors.size else math.nan,
        "hold_error_worst_s": float(errors.max()) if errors.size else math.nan,
        "holds": int(errors.size),
        "latency_median_s": float(np.median(latencies)) if latencies.size else math.nan,
        "latency_worst_s": float(latencies.max()) if latencies.size else math.nan,
        "environments": [r["environments"] for r in results],
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.robot.ros_loop",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--policy", required=True, help="the exported policy (policy.onnx)")
    parser.add_argument("--out", default=None, help="the bag of the drives: a new ROS 2 bag folder")
    parser.add_argument("--robot", default="default", help="default, shifted or a robot file (docs/robot.md)")
    parser.add_argument("--tasks-per-goal", type=int, default=1, help="drives to each goal (default: 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starts (default: 0)")
    parser.add_argument("--map", default="paper", help="the arena (default: paper)")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.out is not None and Path(args.out).exists():
        print(f"error: --out {args.out} already exists: name a new one (nothing was written)", file=sys.stderr)
        return 2
    result = run(args.policy, args.robot, args.tasks_per_goal, args.seed, args.out, args.map)
    shown = {k: v for k, v in result.items() if k not in ("drives", "environments")}
    print(json.dumps({**shown, "robot": args.robot, "bag": args.out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
