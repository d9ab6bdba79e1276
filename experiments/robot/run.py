"""The paper's sim-to-real workflow end to end, each step the one command the README's "On the
robot" section gives, on the ground-truth robot simulator in place of the Limo:

    python -m experiments.robot.run --out runs/robot      # then: results.md, results.json in --out

1. record a joystick-style drive as a ROS 2 bag (`train dynamics generate --format ros2`);
2. fit the Transformer dynamics model on the bag (`train dynamics fit --data <bag>`);
3. train MOSEAC in the env that uses that model (`train train --dynamics <model>`), export it;
4. drive the robot with the exported policy through the ROS node's controller and record the
   drive as a bag (`train dynamics drive`);
5. fine-tune the model on that recording (`train dynamics fine-tune`), train again on the
   fine-tuned model, export, and drive the robot again.

Every step writes into its own new folder under --out and is skipped when its output is already
there, so an interrupted workflow continues with the same command and nothing finished is redone or
overwritten. Each command's printed figures are kept in results.json and tabled in results.md,
with the command and its wall-clock.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from vtsrl.files import write_json_atomic


def steps(out: Path, a) -> list:
    """(name, command, output that marks it done) in order; commands as a user types them."""
    py = ["python", "-m", "train"]
    train = ["train", "--algo", "moseac", "--minutes", str(a.train_minutes), "--total-steps", "5000000"]
    target = ["--target-success", "0.9"]  # and every goal >= 0.75

    def policy_round(train_name, export_name, drive_name, model, n):
        """Train on `model` into moseac-<n>, export it, drive the robot with it into drive-<n + 1>."""
        run_dir = f"{out}/moseac-{n}"
        return [
            (train_name, py + train + ["--dynamics", model, "--run-dir", run_dir] + target,
             Path(run_dir) / "policy.npz"),
            (export_name, py + ["export", "--run", run_dir], Path(run_dir) / "policy.onnx"),
            (drive_name, py + ["dynamics", "drive", "--policy", f"{run_dir}/policy.onnx",
                               "--tasks-per-goal", str(a.tasks_per_goal), "--out", f"{out}/drive-{n + 1}"],
             out / f"drive-{n + 1}"),
        ]  # fmt: skip

    return [
        ("1. record a drive", py + ["dynamics", "generate", "--rows", str(a.rows), "--seed", "0",
                                    "--format", "ros2", "--out", f"{out}/drive-1"], out / "drive-1"),
        ("2. fit the dynamics model on it", py + ["dynamics", "fit", "--data", f"{out}/drive-1",
                                                  "--out", f"{out}/model-1", "--max-epochs", str(a.fit_epochs),
                                                  "--max-minutes", str(a.fit_minutes)], out / "model-1"),
        *policy_round("3. train MOSEAC in the env that uses it", "3. export it", "4. drive the robot with it, recorded",
                      f"{out}/model-1", 1),
        ("5. fine-tune the model on that recording", py + ["dynamics", "fine-tune", "--init", f"{out}/model-1",
                                                           "--data", f"{out}/drive-2",
                                                           "--out", f"{out}/model-2.msgpack",
                                                           "--max-epochs-per-stage", str(a.fine_tune_epochs)],
         out / "model-2.msgpack"),
        *policy_round("5. train again on the fine-tuned model", "5. export it", "5. drive the robot with it, recorded",
                      f"{out}/model-2.msgpack", 2),
    ]  # fmt: skip


def figures(printed: str) -> dict:
    """The last JSON object a command printed (the dynamics commands print one), or its last lines."""
    for line in reversed(printed.strip().splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                break
    return {"printed": printed.strip().splitlines()[-4:]}


def run(out: Path, a) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    record_file = out / "results.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {"steps": {}}
    for name, command, done in steps(out, a):
        if name in record["steps"] and done.exists():
            print(f"[robot] {name}: done ({done})", file=sys.stderr)
            continue
        if "--run-dir" in command and Path(command[command.index("--run-dir") + 1]).exists():
            command = command + ["--resume"]  # an interrupted training run continues from its checkpoint
        elif done.exists():
            raise SystemExit(f"[robot] {name}: {done} exists but the step did not finish: remove it to redo the step")
        print(f"[robot] {name}: {' '.join(command)}", file=sys.stderr, flush=True)
        start = time.perf_counter()
        result = subprocess.run([sys.executable] + command[1:], capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if result.returncode != 0 or not done.exists():
            sys.stderr.write(result.stdout[-2000:] + result.stderr[-4000:])
            raise SystemExit(
                f"[robot] {name} failed (exit {result.returncode}); run the same command again to continue"
            )
        record["steps"][name] = {"command": " ".join(command), "seconds": round(seconds, 1),
                                 "figures": figures(result.stdout)}  # fmt: skip
        write_json_atomic(record_file, record)
    (out / "results.md").write_text(markdown(record, [name for name, _, _ in steps(out, a)]))
    return record


def markdown(record: dict, order: list) -> str:
    """The table of the recorded steps, in the workflow's `order` (results.json keeps its keys sorted)."""
    lines = ["# The sim-to-real workflow on the simulated robot", "", "| step | command | wall-clock | figures |",
             "|---|---|---|---|"]  # fmt: skip
    for name in [n for n in order if n in record["steps"]]:
        step = record["steps"][name]
        figures = step["figures"]
        shown = (
            "; ".join(figures["printed"])
            if "printed" in figures
            else ", ".join(f"{k} {round(v, 3) if isinstance(v, float) else v}" for k, v in figures.items())
        )
        lines.append(f"| {name} | `{step['command']}` | {step['seconds']:.0f} s | {shown} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="the workflow's folder (a new one, or one to continue)")
    parser.add_argument("--rows", type=int, default=20_000, help="commands in the first recording (default: 20000)")
    parser.add_argument("--fit-epochs", type=int, default=30, help="epochs at most of the fit (default: 30)")
    parser.add_argument("--fit-minutes", type=float, default=10.0, help="the fit's wall-clock budget (default: 10)")
    parser.add_argument("--fine-tune-epochs", type=int, default=5, help="epochs per unfreezing stage (default: 5)")
    parser.add_argument("--train-minutes", type=float, default=15.0, help="each training run's budget (default: 15)")
    parser.add_argument("--tasks-per-goal", type=int, default=4, help="robot drives per goal (default: 4)")
    args = parser.parse_args(argv)
    run(args.out, args)


if __name__ == "__main__":
    main()
