"""The paper's sim-to-real workflow end to end, each step the one command the README's "On the
robot" section gives, on the ground-truth robot simulator in place of the Limo:

    python -m experiments.robot.run --out runs/robot [--robot default|shifted|FILE] [--from-bundled]

1. record a joystick-style drive of the robot as a ROS 2 bag (`train dynamics generate`);
2. fit the Transformer dynamics model on it (`train dynamics fit`), or, with --from-bundled, fine-tune
   the bundled model on it (`train dynamics fine-tune`): the path for a robot that differs from the
   one the bundled model knows;
3. train MOSEAC in the env that uses that model (`train train --dynamics <model>`) and export it;
4. drive the robot with the exported policy, 16 drives per goal from starts near the paper's, and
   record the drives as a bag (`train dynamics drive`; with --through-ros the policy node drives
   the robot node over DDS in real time, `experiments.robot.ros_loop`); score the model on them
   (`train dynamics evaluate`);
5. if the round falls short of the targets below, fine-tune the model on every recording so far
   (data aggregation, as Ross and Bagnell's agnostic system identification: each round's model fits
   all the data gathered, warm-started from the last) and go back to 3, for at most --rounds rounds.

A round meets the targets when the robot's clean success is >= 0.95, every goal's >= 0.85, no drive
leaves the map, and the policy is within 3 points of its clean success in its own model's env.

Every step writes into its own new folder under --out and is skipped when its output is already
there, so an interrupted workflow continues with the same command and nothing finished is redone or
overwritten. Each command's printed figures are kept in results.json, with the command and its
wall-clock; results.md tables the steps and the rounds.
"""

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from vtsrl.files import write_json_atomic

BUNDLED_MODEL = "envs/limo/assets/transformer.msgpack"
TARGET_CLEAN, TARGET_GOAL, TARGET_GAP = 0.95, 0.85, 0.03


@dataclass(frozen=True)
class Step:
    name: str
    command: list  # as a user types it, after `python -m <module>`
    done: Optional[Path]  # what the step writes; done once that exists and its figures are recorded
    # (None: a step that writes nothing, done once its figures are recorded)
    module: str = "train"


def flags(**values) -> list:
    """--name value pairs in the order given (underscores as dashes); a list value gives several values."""
    out = []
    for name, value in values.items():
        out += [f"--{name.replace('_', '-')}", *(map(str, value) if isinstance(value, list) else [str(value)])]
    return out


def first_steps(out: Path, a) -> list:
    record = Step(
        "1. record a drive",
        ["dynamics", "generate", *flags(rows=a.rows, seed=a.seed, robot=a.robot, format="ros2", out=out / "drive-1")],
        out / "drive-1",
    )
    if a.from_bundled:
        model = Step(
            "2. fine-tune the bundled model on it",
            ["dynamics", "fine-tune", *flags(init=BUNDLED_MODEL, data=out / "drive-1", out=model_of(out, a, 1),
                                             max_epochs_per_stage=a.fine_tune_epochs, max_minutes=a.fit_minutes)],
            model_of(out, a, 1),
        )  # fmt: skip
    else:
        model = Step(
            "2. fit the dynamics model on it",
            ["dynamics", "fit", *flags(data=out / "drive-1", out=model_of(out, a, 1), max_epochs=a.fit_epochs,
                                       max_minutes=a.fit_minutes)],
            model_of(out, a, 1),
        )  # fmt: skip
    return [record, model]


def model_of(out: Path, a, n: int) -> Path:
    """Model n: the fit (an orbax folder) or the fine-tuned bundled model for n = 1, fine-tunes after."""
    return out / ("model-1" if n == 1 and not a.from_bundled else f"model-{n}.msgpack")


def round_steps(out: Path, a, n: int) -> list:
    """Round n: train on model n into moseac-n, export it, drive the robot into drive-(n + 1), score
    model n on that drive."""
    run_dir, model, drive = out / f"moseac-{n}", model_of(out, a, n), out / f"drive-{n + 1}"
    budget = {"minutes": a.train_minutes} if a.train_minutes > 0 else {}
    if a.train_steps:
        budget["total_steps"] = a.train_steps
    train = ["train", *flags(algo="moseac", seed=a.seed, dynamics=model, run_dir=run_dir, **budget,
                             target_success=a.target_success)]  # fmt: skip
    drive_flags = flags(policy=run_dir / "policy.onnx", robot=a.robot, tasks_per_goal=a.tasks_per_goal,
                        seed=100 * a.seed + n, out=drive)  # fmt: skip
    if a.through_ros:  # the policy node and the robot node over DDS, in real time
        drive_step = Step(f"{n}.4 drive the robot node with the policy node, recorded", drive_flags, drive,
                          module="experiments.robot.ros_loop")  # fmt: skip
    else:
        drive_step = Step(f"{n}.4 drive the robot with it, recorded", ["dynamics", "drive", *drive_flags], drive)
    return [
        Step(f"{n}.3 train MOSEAC in the env of model-{n}", train, run_dir / "policy.npz"),
        Step(f"{n}.3 export it", ["export", *flags(run=run_dir)], run_dir / "policy.onnx"),
        drive_step,
        Step(f"{n}.4 score model-{n} on that drive",
             ["dynamics", "evaluate", *flags(model=model, data=drive, split="all")], None),
    ]  # fmt: skip


def fine_tune_step(out: Path, a, n: int) -> Step:
    """Model n + 1: model n fine-tuned on every recording so far (the first drive and the robot drives)."""
    recordings = [out / f"drive-{k}" for k in range(1, n + 2)]
    return Step(
        f"{n}.5 fine-tune model-{n} on drives 1-{n + 1}",
        ["dynamics", "fine-tune", *flags(init=model_of(out, a, n), data=recordings, out=model_of(out, a, n + 1),
                                         max_epochs_per_stage=a.fine_tune_epochs, max_minutes=a.fine_tune_minutes)],
        model_of(out, a, n + 1),
    )  # fmt: skip


def figures(printed: str) -> dict:
    """The last JSON object a command printed (the dynamics commands print one), or its last lines."""
    for line in reversed(printed.strip().splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                break
    return {"printed": printed.strip().splitlines()[-4:]}


def run_step(step: Step, record: dict, record_file: Path) -> dict:
    """Run `step` unless recorded as done; -> its figures."""
    if step.name in record["steps"] and (step.done is None or step.done.exists()):
        print(f"[robot] {step.name}: done", file=sys.stderr)
        return record["steps"][step.name]["figures"]
    command = step.command
    if "--run-dir" in command and Path(command[command.index("--run-dir") + 1]).exists():
        command = command + ["--resume"]  # an interrupted training run continues from its checkpoint
    elif step.done is not None and step.done.exists():
        raise SystemExit(f"[robot] {step.name}: {step.done} exists but the step did not finish: remove it to redo it")
    shown = " ".join(["python", "-m", step.module, *command])
    print(f"[robot] {step.name}: {shown}", file=sys.stderr, flush=True)
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", step.module, *command], capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode != 0 or (step.done is not None and not step.done.exists()):
        sys.stderr.write(result.stdout[-2000:] + result.stderr[-4000:])
        raise SystemExit(
            f"[robot] {step.name} failed (exit {result.returncode}); run the same command again to continue"
        )
    record["steps"][step.name] = {"command": shown, "seconds": round(seconds, 1), "figures": figures(result.stdout)}
    write_json_atomic(record_file, record)
    return record["steps"][step.name]["figures"]


def env_figures(run_dir: Path) -> dict:
    """The final policy's evaluation in its own model's env (the trainer's eval.json)."""
    e = json.loads((run_dir / "eval.json").read_text())
    return {"clean_success": e["clean_success_rate"], "actions": e["energy_mean"], "env_steps": e["env_steps"]}


def round_summary(n: int, env: dict, drive: dict, score: dict, rows: int) -> dict:
    gap = env["clean_success"] - drive["clean_success_rate"]
    met = (
        drive["clean_success_rate"] >= TARGET_CLEAN
        and min(drive["clean_success_per_goal"].values()) >= TARGET_GOAL
        and drive["left_the_map"] == 0
        and gap <= TARGET_GAP + 1e-9  # 3 points, not a rounding of them
    )
    return {
        "round": n,
        "recorded_rows": rows,
        "model_rmse_on_policy_drives_mm": score["model_rmse_mm"],
        "nominal_rmse_on_policy_drives_mm": score["nominal_rmse_mm"],
        "env_clean_success": env["clean_success"],
        "robot_clean_success": drive["clean_success_rate"],
        "robot_clean_interval": drive["clean_success_interval"],
        "robot_min_goal": min(drive["clean_success_per_goal"].values()),
        "drives": drive["tasks"],
        "left_the_map": drive["left_the_map"],
        "stalled": drive["stops"].get("decision limit", 0),
        "commands_per_drive": drive["commands_per_drive"],
        "targets_met": met,
    }


def run(out: Path, a) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    record_file = out / "results.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {"steps": {}}
    record["arguments"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
    order, rounds, rows = [], [], a.rows
    for step in first_steps(out, a):
        order.append(step.name)
        run_step(step, record, record_file)
    for n in range(1, a.rounds + 1):
        if n > 1:
            step = fine_tune_step(out, a, n - 1)
            order.append(step.name)
            run_step(step, record, record_file)
        train, export, drive, score = round_steps(out, a, n)
        for step in (train, export, drive, score):
            order.append(step.name)
        run_step(train, record, record_file)
        run_step(export, record, record_file)
        drove = run_step(drive, record, record_file)
        scored = run_step(score, record, record_file)
        rows += drove["commands"]
        rounds.append(round_summary(n, env_figures(out / f"moseac-{n}"), drove, scored, rows))
        record["rounds"] = rounds
        write_json_atomic(record_file, record)
        if rounds[-1]["targets_met"]:
            break
    (out / "results.md").write_text(markdown(record, order))
    return record


def rounds_table(rounds: list) -> list:
    lines = [
        "| round | recorded rows | model error on the policy's drives | clean success in the model's env | "
        "robot clean success (95 % interval) | worst goal | left the map | stalled | commands per drive |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rounds:
        lo, hi = r["robot_clean_interval"]
        lines.append(
            f"| {r['round']} | {r['recorded_rows']:,} | {r['model_rmse_on_policy_drives_mm']:.1f} mm "
            f"(nominal {r['nominal_rmse_on_policy_drives_mm']:.1f}) | {r['env_clean_success']:.2f} | "
            f"**{r['robot_clean_success']:.3f}** ({lo:.2f}-{hi:.2f}) of {r['drives']} | {r['robot_min_goal']:.2f} | "
            f"{r['left_the_map']} | {r['stalled']} | {r['commands_per_drive']:.2f} |"
        )
    return lines


def markdown(record: dict, order: list) -> str:
    """The rounds table, then the recorded steps in the workflow's `order`."""
    a = record["arguments"]
    ways = (("from the bundled model", a.get("from_bundled")), ("step 4 through the ROS 2 nodes", a.get("through_ros")))
    how = "".join(f", {way}" for way, on in ways if on)
    lines = [f"# The sim-to-real workflow on the simulated robot `{a['robot']}`{how}", ""]
    lines += rounds_table(record.get("rounds", [])) + [
        "",
        "| step | command | wall-clock | figures |",
        "|---|---|---|---|",
    ]
    total = 0.0
    for name in [n for n in order if n in record["steps"]]:
        step = record["steps"][name]
        total += step["seconds"]
        figures = step["figures"]
        shown = (
            "; ".join(figures["printed"])
            if "printed" in figures
            else ", ".join(
                f"{k} {round(v, 3) if isinstance(v, float) else v}"
                for k, v in figures.items()
                if not isinstance(v, dict)
            )
        )
        lines.append(f"| {name} | `{step['command']}` | {step['seconds']:.0f} s | {shown} |")
    lines += ["", f"Wall-clock of the steps: {total / 60:.1f} min."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="the workflow's folder (a new one, or one to continue)")
    parser.add_argument("--robot", default="default", help="the simulated robot: default, shifted or a robot file")
    parser.add_argument(
        "--from-bundled",
        action="store_true",
        help="step 2 fine-tunes the bundled model on the recording instead of fitting one from scratch",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the recording, the training and the drives")
    parser.add_argument("--rows", type=int, default=20_000, help="commands in the first recording (default: 20000)")
    parser.add_argument("--fit-epochs", type=int, default=40, help="epochs at most of the fit (default: 40)")
    parser.add_argument("--fit-minutes", type=float, default=8.0, help="the fit's wall-clock budget (default: 8)")
    parser.add_argument("--fine-tune-epochs", type=int, default=3, help="epochs per unfreezing stage (default: 3)")
    parser.add_argument("--fine-tune-minutes", type=float, default=3.0, help="each fine-tune's budget (default: 3)")
    parser.add_argument(
        "--train-minutes",
        type=float,
        default=0.0,
        help="each training run's wall-clock budget in minutes; 0: none, the env steps alone, so that what "
        "it learns does not depend on what runs beside it (default: 0)",
    )
    parser.add_argument(
        "--train-steps",
        type=int,
        default=None,
        help="each training run's env-step budget, so that what it learns does not depend on what runs beside "
        "it (default: the config's total_steps, 300,000)",
    )
    parser.add_argument(
        "--target-success",
        type=float,
        default=1.0,
        help="a training run stops once an evaluation reaches it, every goal >= 0.75 (default: 1.0)",
    )
    parser.add_argument("--tasks-per-goal", type=int, default=16, help="robot drives per goal (default: 16)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of steps 3-5 at most (default: 3)")
    parser.add_argument(
        "--through-ros",
        action="store_true",
        help="step 4 through ROS 2: the policy node drives the robot node over DDS in real time (the ros extra)",
    )
    args = parser.parse_args(argv)
    if args.train_minutes < 0:
        parser.error(f"--train-minutes {args.train_minutes}; allowed: 0 (no wall-clock budget) or more")
    if args.train_steps is not None and args.train_steps < 1:
        parser.error(f"--train-steps {args.train_steps}; allowed: 1 or more")
    run(args.out, args)


if __name__ == "__main__":
    main()
